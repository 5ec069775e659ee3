"""mpcil.native.casadi_simd: the lane-parallel C written from CasADi's instruction list.

With scalar libm per lane it equals CasADi's own C (:class:`BatchFunction`) bit for bit, on
every operation it covers (special values included) and on the commonroad substep; with libmvec
a sample's numbers do not depend on the batch size, its position or the thread split, and stay
within rounding of the scalar path.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcil.native.casadi_c import BatchFunction
from mpcil.native.casadi_simd import (
    SimdBatchFunction,
    batch_function,
    host_flags,
    host_lanes,
    libmvec_available,
    simd_source,
)

if host_lanes() is None:
    pytest.skip("no AVX2 on this host: the SIMD build is not used", allow_module_level=True)

LANES = [4, 8] if "avx512f" in host_flags() else [4]
SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 1e-300, -1e300, np.inf, -np.inf, np.nan, 3.0]


def _every_op() -> ca.Function:
    """One SX function with every operation simd_source writes."""
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y")
    a, b, c = ca.vertsplit(x)
    outs = [
        a + b,
        a - y,
        a * b,
        a / b,
        -a,
        a * a,  # OP_SQ
        2 * a,  # OP_TWICE
        a < b,
        a <= b,
        a == b,
        a != b,
        ca.logic_not(a),
        ca.logic_and(a, b),
        ca.logic_or(a, c),
        ca.if_else(a > b, c, 0),  # OP_IF_ELSE_ZERO
        ca.if_else(a < 0, b, c),
        ca.fabs(a),
        ca.sign(a),
        ca.fmax(a, b),
        ca.fmin(a, b),
        ca.sqrt(c),
        ca.sin(a),
        ca.cos(a),
        ca.tan(a),
        ca.atan(a),
        ca.asin(c),
        ca.acos(c),
        ca.exp(a),
        ca.log(c),
        ca.tanh(a),
        ca.sinh(a),
        ca.cosh(a),
        ca.floor(a),
        ca.ceil(a),
        a**b,
        ca.atan2(a, b),
        a + 0.1,  # a constant with an inexact decimal
        ca.SX(-0.0) + 0 * a,
    ]
    return ca.Function("every_op", [x, y], [ca.densify(ca.vertcat(*outs))])


def _special_inputs(rng: np.random.Generator, b: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.choice(SPECIAL, size=(b, 3))
    x[: b // 2] = rng.normal(size=(b // 2, 3))
    return x, rng.normal(size=(b, 1))


@pytest.mark.parametrize("lanes", LANES)
def test_scalar_libm_lanes_equal_casadis_c_on_every_op(lanes):
    fn = _every_op()
    ref, simd = BatchFunction(fn), SimdBatchFunction(fn, lanes=lanes, vector_math=False)
    if not (ref.compiled() and simd.compiled()):
        pytest.skip("no C compiler")
    rng = np.random.default_rng(1)
    for b in (1, 3, lanes, 2 * lanes + 1, 37):
        x, y = _special_inputs(rng, b)
        with np.errstate(all="ignore"):
            expected, got = ref(x, y)[0], simd(x, y)[0]
        # equal bits, nan included (assert_array_equal treats nan == nan; compare bits too)
        np.testing.assert_array_equal(got.view(np.int64), expected.view(np.int64))


@pytest.mark.skipif(not libmvec_available(), reason="no libmvec (glibc >= 2.35, x86-64)")
def test_libmvec_lanes_are_close_to_casadis_c_on_every_op():
    fn = _every_op()
    ref, simd = BatchFunction(fn), SimdBatchFunction(fn, vector_math=True)
    if not (ref.compiled() and simd.compiled()):
        pytest.skip("no C compiler")
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-0.9, 0.9, size=(50, 3)), rng.normal(size=(50, 1))
    with np.errstate(all="ignore"):
        expected, got = ref(x, y)[0], simd(x, y)[0]
    finite = np.isfinite(expected)
    np.testing.assert_array_equal(np.isfinite(got), finite)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-15, atol=1e-300)


pytest.importorskip("vehiclemodels")
from mpcil.core.track import Track  # noqa: E402
from mpcil.plants.commonroad import CommonRoadPlant  # noqa: E402


@pytest.fixture(scope="module")
def plant() -> CommonRoadPlant:
    return CommonRoadPlant(Track.paper(), threads=1)


def _states(plant: CommonRoadPlant, b: int, rng: np.random.Generator) -> np.ndarray:
    s0 = np.zeros((b, 6))
    s0[:, 1] = rng.normal(0.0, 0.05, b)
    s0[:, 2] = rng.uniform(0.0, plant.track.length, b)
    s0[:, 3] = rng.uniform(-0.5, 0.5, b)
    s0[:, 5] = rng.normal(0.0, 0.01, b)
    return plant.initial_state(s0)


def _substep(plant: CommonRoadPlant) -> ca.Function:
    plant._substep_function("delta", 20)
    return plant._symbolic["delta"]


def test_scalar_libm_lanes_equal_casadis_c_on_the_commonroad_substep(plant):
    fn = _substep(plant)
    ref = BatchFunction(fn, iterate=20)
    simd = SimdBatchFunction(fn, iterate=20, vector_math=False)
    if not (ref.compiled() and simd.compiled()):
        pytest.skip("no C compiler")
    rng = np.random.default_rng(3)
    for b in (1, 5, 10):
        x, u = _states(plant, b, rng), rng.normal(0.0, 0.02, b)
        np.testing.assert_array_equal(simd(x, u, 0.005)[0], ref(x, u, 0.005)[0])


@pytest.mark.skipif(not libmvec_available(), reason="no libmvec (glibc >= 2.35, x86-64)")
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_libmvec_sample_does_not_depend_on_batch_or_threads(plant, threads):
    """Each row of a batch of 10 (3 blocks of 4, the last padded) equals the same sample
    stepped alone and in another position, bit for bit, whatever the thread split."""
    fn = _substep(plant)
    simd = SimdBatchFunction(fn, iterate=20, threads=threads)
    ref = BatchFunction(fn, iterate=20)
    if not simd.compiled():
        pytest.skip("no C compiler")
    rng = np.random.default_rng(4)
    x, u = _states(plant, 10, rng), rng.normal(0.0, 0.02, 10)
    batch = simd(x, u, 0.005)[0]
    perm = rng.permutation(10)
    np.testing.assert_array_equal(simd(x[perm], u[perm], 0.005)[0], batch[perm])
    for i in (0, 4, 9):
        np.testing.assert_array_equal(simd(x[i : i + 1], u[i : i + 1], 0.005)[0], batch[i : i + 1])
    scalar = ref(x, u, 0.005)[0]  # libmvec is within a few ulp per call: rounding only
    scale = np.maximum(1.0, np.abs(scalar).max(axis=0))
    assert np.max(np.abs(batch - scalar) / scale) < 1e-12
    assert not np.array_equal(batch, scalar)  # the vector functions are really in use


def test_plant_uses_the_simd_step_and_can_opt_out(plant):
    if not libmvec_available():
        pytest.skip("no libmvec")
    assert isinstance(plant._substep_function("delta", 20), SimdBatchFunction)
    scalar = CommonRoadPlant(plant.track, threads=1, simd=False)
    assert type(scalar._substep_function("delta", 20)) is BatchFunction
    assert plant.describe() == scalar.describe()
    x = plant.initial_state(np.array([[0.0, 0.01, 30.0, 0.2, 0.0, 0.01]]))
    np.testing.assert_allclose(
        plant.step(x, [0.01], "delta"), scalar.step(x, [0.01], "delta"), rtol=1e-12, atol=1e-12
    )


def test_batch_function_falls_back_to_casadis_c_when_asked():
    fn = _every_op()
    assert type(batch_function(fn, simd=False)) is BatchFunction
    assert isinstance(batch_function(fn), SimdBatchFunction) == libmvec_available()


def test_a_failed_simd_build_falls_back_to_casadis_c(monkeypatch):
    import mpcil.native.casadi_simd as simd_mod

    monkeypatch.setitem(simd_mod.ISA_FLAGS, 4, ("-mno-such-option-mpcil",))
    fn = _every_op()
    simd = SimdBatchFunction(fn, lanes=4)
    with pytest.warns(RuntimeWarning, match="scalar C is used"):
        compiled = simd.compiled()
    ref = BatchFunction(fn)
    if not (compiled and ref.compiled()):
        pytest.skip("no C compiler")
    x, y = _special_inputs(np.random.default_rng(5), 9)
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(simd(x, y)[0].view(np.int64), ref(x, y)[0].view(np.int64))


def test_unsupported_operations_and_bad_options_are_rejected():
    x = ca.SX.sym("x")
    with pytest.raises(ValueError, match="OP_ERF"):
        simd_source(ca.Function("f", [x], [ca.erf(x)]), 4, False)
    mx = ca.MX.sym("x")
    with pytest.raises(ValueError, match="SX function"):
        simd_source(ca.Function("g", [mx], [2 * mx]), 4, False)
    with pytest.raises(ValueError, match="lanes"):
        SimdBatchFunction(ca.Function("h", [x], [x]), lanes=3)
