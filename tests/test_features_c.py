"""The features in C (mpcil.core.features_c) give mpcil.core.features.features' numbers bit for bit, and
the recorded rollout uses them where they do."""

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import mpcil.sim.rollout as rollout
from mpcil.config.factories import make_policy
from mpcil.core import features_c
from mpcil.core.features import features
from mpcil.core.track import Track
from mpcil.native.cbuild import find_compiler
from mpcil.policies.fast_step import compiled_features

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


@needs_cc
def test_features_c_builds_warning_free_under_werror(tmp_path: Path) -> None:
    assert {"-Wall", "-Wextra", "-ffp-contract=off"} <= set(features_c.CFLAGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a compile failure is a RuntimeWarning
        lib = features_c.C_LIBRARY.build(features_c.CFLAGS + ("-Werror",), directory=tmp_path)
    assert lib is not None
    features_c.C_LIBRARY.open(lib)  # checks the struct layout against ctypes'


@needs_cc
@pytest.mark.parametrize("nx", [5, 6])
def test_compiled_features_equal_torch_bit_for_bit(track: Track, nx: int) -> None:
    """Bit for bit on the AMD and Intel hosts measured (IEEE operations in torch's order); the
    rollout needs only :meth:`agrees_with_torch`, but a change of the C that moved a bit is
    caught here."""
    compiled = features_c.CompiledFeatures(track, nx)
    assert compiled.agrees_with_torch(10) and compiled.matches_torch(10)
    rng = np.random.default_rng(7)
    knots = np.asarray(track.knots_sigma)
    for batch in (1, 3, 10, 2000):
        s = rng.normal(size=(batch, nx)) * rng.choice([1e-3, 1.0, 30.0], size=(batch, 1))
        s[:, 2] = rng.uniform(-50.0, track.length + 50.0, batch)  # past both ends too
        s[: batch // 2, 2] = rng.choice(knots, batch // 2)  # exactly on a knot
        want = features(torch.from_numpy(s), track).numpy()
        got = compiled(s)
        assert np.array_equal(got.view(np.int64), want.view(np.int64))  # -0.0 and 0.0 apart
    s = np.zeros((4, nx))
    s[0, 2], s[1, 3], s[2, 4] = np.nan, np.inf, -np.inf
    want = features(torch.from_numpy(s), track).numpy()
    np.testing.assert_array_equal(compiled(s), want)  # NaN where torch has NaN
    with pytest.raises(ValueError, match="shape"):
        compiled(np.zeros((3, nx + 1)))


@needs_cc
def test_prepared_features_write_the_same_chi_into_the_given_buffer(track: Track) -> None:
    compiled = features_c.CompiledFeatures(track, 6)
    out = np.full((10, features_c.N_FEATURES), np.nan)
    run = compiled.prepared(10, out)
    rng = np.random.default_rng(8)
    for _ in range(3):  # the buffers are reused
        s = rng.normal(size=(10, 6))
        s[:, 2] = rng.uniform(0.0, track.length, 10)
        assert run(s) is out
        assert np.array_equal(out.view(np.int64), compiled(s).view(np.int64))
    for bad in (np.zeros((9, 9)), np.zeros((10, 9), np.float32), np.zeros((9, 10)).T):
        with pytest.raises(ValueError, match="C-contiguous float64"):
            compiled.prepared(10, bad)


def test_compiled_features_refuse_what_the_c_code_does_not_take(track: Track) -> None:
    with pytest.raises(ValueError, match="nx >= 5"):
        features_c.CompiledFeatures(track, 4)


@needs_cc
def test_the_recorded_step_uses_the_c_features(track: Track) -> None:
    policy = make_policy("nnmpc", track, action="delta_rate", d_la=9.72, backend="qp")
    step = rollout.numpy_step(policy, 10, rollout.RecordedMPC(policy.mpc))
    compiled = compiled_features(track, policy.nx)
    assert isinstance(compiled, features_c.CompiledFeatures)
    assert step.features is compiled  # whatever torch's sum order: the C is the path
