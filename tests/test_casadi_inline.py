""":func:`mpcil.native.casadi_c.inline_math`: CasADi's ``fmax``/``fmin`` helpers written out inline
give the C library's result for every pair of inputs, so every compiled CasADi function (the
plants' steps, the model's Jacobians) computes the same numbers as before."""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools

import casadi as ca
import numpy as np
import pytest

from mpcil.native.casadi_c import BatchFunction, inline_math

SPECIAL = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    1.5,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1.7976931348623157e308,
    -1.7976931348623157e308,
    np.inf,
    -np.inf,
    np.nan,
    -np.nan,
]


def _libm() -> ctypes.CDLL:
    name = ctypes.util.find_library("m")
    if name is None:
        pytest.skip("no C math library to compare with")
    lib = ctypes.CDLL(name)
    for f in (lib.fmax, lib.fmin):
        f.restype = ctypes.c_double
        f.argtypes = [ctypes.c_double, ctypes.c_double]
    return lib


def _pairs() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    pairs = list(itertools.product(SPECIAL, repeat=2))
    equal = rng.normal(size=50)
    pairs += [(a, a) for a in equal] + list(zip(rng.normal(size=200), rng.normal(size=200)))
    x, y = (np.array(v, dtype=float) for v in zip(*pairs))
    return x, y


def test_inline_helpers_are_static_and_call_no_libm() -> None:
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fn = ca.Function("mm", [x, y], [ca.vertcat(ca.fmax(x, y), ca.fmin(x, y), x**2)])
    gen = ca.CodeGenerator("mm.c", {"with_header": False, "casadi_real": "double"})
    gen.add(fn)
    source = gen.dump()
    assert "return fmax(x, y);" in source  # what inline_math rewrites (CasADi's codegen)
    out = inline_math(source)
    assert "return fmax(x, y);" not in out and "return fmin(x, y);" not in out
    assert "mpcil_fmax(x, y)" in out and "mpcil_fmin(x, y)" in out
    assert out.startswith('#include "casadi_math.h"')
    assert "static casadi_real casadi_fmax(" in out
    assert "static casadi_real casadi_fmin(" in out


def test_inlined_fmax_fmin_equal_the_c_library_bit_for_bit() -> None:
    libm = _libm()
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    fn = ca.Function("mpcil_test_fmax_fmin", [a, b], [ca.vertcat(ca.fmax(a, b), ca.fmin(a, b))])
    batch = BatchFunction(fn)
    if not batch.compiled():
        pytest.skip("no C compiler")
    x, y = _pairs()
    (out,) = batch(x, y)
    want_max = np.array([libm.fmax(p, q) for p, q in zip(x, y)])
    want_min = np.array([libm.fmin(p, q) for p, q in zip(x, y)])
    for got, want in ((out[:, 0], want_max), (out[:, 1], want_min)):
        nan = np.isnan(want)
        assert np.array_equal(np.isnan(got), nan)  # a NaN only where the library gives one
        assert np.array_equal(got[~nan].view(np.int64), want[~nan].view(np.int64))
