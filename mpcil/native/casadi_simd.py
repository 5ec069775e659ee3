"""A CasADi function compiled to C that evaluates several samples per SIMD instruction.

:class:`mpcil.native.casadi_c.BatchFunction` compiles the C CasADi generates, which is scalar: one
sample per call, one value per operation. :class:`SimdBatchFunction` instead writes C from the
function's SX instruction list (``Function.instruction_id``, ``instruction_input``,
``instruction_output``, ``instruction_constant``), in CasADi's order, with every work variable
a GCC vector of ``W`` lanes (``W`` samples of the batch): each ``+ - * /`` is one vector
instruction for ``W`` samples. The elementary functions are either

- ``vector_math=False``: the scalar libm function called once per active lane. Then every
  operation rounds as in CasADi's own C (vector ``+ - * /`` are IEEE operations like the scalar
  ones, the library is built with ``-ffp-contract=off``, the comparisons, selects, ``fabs`` and
  ``sign`` are exact bit operations), so the results equal :class:`BatchFunction`'s bit for bit
  (tests/test_casadi_simd.py); or
- ``vector_math=True`` (the default on x86-64 glibc >= 2.35): glibc's vector math library
  ``libmvec`` (``_ZGVdN4v_atan`` etc., the x86-64 vector function ABI), ``W`` lanes per call.
  libmvec's functions are accurate to 4 ulp (glibc's manual) where the scalar ones are within
  1 ulp, so results differ from the scalar path in the last bits (measured in docs/plants.md).

Either way a lane's result depends only on its own sample (libmvec's functions are
element-wise; padding lanes repeat the block's last sample), so a sample's numbers do not depend
on the batch size, its position in the batch or the thread split (``threads``: each thread gets
whole blocks of ``W`` rows). ``W`` is 4 (AVX2) by default, 8 (AVX-512F) as an option; the ISA
flag is part of the build flags, hence of the library's cache key. A host without AVX2 uses
:class:`BatchFunction` (:func:`batch_function`).
glibc's ``<bits/math-vector.h>`` declares the SIMD variants only under ``__FAST_MATH__`` (and
``-fopenmp-simd``), which mpcil does not use (it would reorder arithmetic); the generated code
declares the libmvec entry points itself. Without a C compiler CasADi's virtual machine runs,
as for :class:`BatchFunction`.
"""

from __future__ import annotations

import platform
from collections.abc import Iterator
from functools import lru_cache
from importlib import resources
from typing import Any

import casadi as ca

from mpcil.native.casadi_c import CFLAGS, BatchFunction

ISA_FLAGS = {8: ("-mavx512f",), 4: ("-mavx2",)}
"""Compiler flags per vector width."""
MVEC_ISA = {8: "e", 4: "d"}
"""The x86-64 vector function ABI's ISA letter per width (AVX-512, AVX2)."""

_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
_COMPARE = {ca.OP_LT: "<", ca.OP_LE: "<=", ca.OP_EQ: "==", ca.OP_NE: "!="}
_LIBM_1 = {
    ca.OP_SIN: "sin",
    ca.OP_COS: "cos",
    ca.OP_TAN: "tan",
    ca.OP_ATAN: "atan",
    ca.OP_ASIN: "asin",
    ca.OP_ACOS: "acos",
    ca.OP_EXP: "exp",
    ca.OP_LOG: "log",
    ca.OP_TANH: "tanh",
    ca.OP_SINH: "sinh",
    ca.OP_COSH: "cosh",
    ca.OP_SQRT: "sqrt",
    ca.OP_FLOOR: "floor",
    ca.OP_CEIL: "ceil",
}
_LIBM_2 = {ca.OP_FMAX: "fmax", ca.OP_FMIN: "fmin", ca.OP_POW: "pow", ca.OP_ATAN2: "atan2"}
_MVEC = {"sin", "cos", "tan", "atan", "asin", "acos", "exp", "log", "tanh", "sinh", "cosh"}
"""Functions taken from libmvec when ``vector_math`` (glibc >= 2.35 has all of them);
``sqrt``, ``floor``, ``ceil``, ``fmax``, ``fmin`` are exact and stay per lane."""

_DRIVER: str | None = None


def _driver_source() -> str:
    global _DRIVER
    if _DRIVER is None:
        _DRIVER = resources.files("mpcil.native").joinpath("csrc/casadi_simd.c").read_text()
    return _DRIVER


@lru_cache(maxsize=1)
def host_flags() -> frozenset[str]:
    """The CPU's feature flags (``/proc/cpuinfo``).

    Returns:
        The flags; empty where there is no such file.
    """
    try:
        with open("/proc/cpuinfo") as fh:
            line = next((line for line in fh if line.startswith("flags")), "")
    except OSError:
        return frozenset()
    return frozenset(line.partition(":")[2].split())


def host_lanes() -> int | None:
    """Default vector width on this host. 8 lanes (AVX-512) is an option, not the default: on
    mpcil's commonroad substep a block of 8 costs 1.45 x a block of 4, so a batch of 1 pays more
    (docs/plants.md).

    Returns:
        4 (AVX2), else None (no SIMD build: the scalar :class:`BatchFunction`).
    """
    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    return 4 if "avx2" in host_flags() else None


@lru_cache(maxsize=1)
def libmvec_available() -> bool:
    """Whether the C library has the vector math the SIMD code calls: glibc >= 2.35 on x86-64
    (the release whose libmvec has ``atan``, ``tan``, ...).

    Returns:
        True when available.
    """
    if platform.machine() not in ("x86_64", "AMD64"):
        return False
    name, version = platform.libc_ver()
    if name != "glibc":
        return False
    try:
        major, minor = (int(x) for x in version.split(".")[:2])
    except ValueError:
        return False
    return (major, minor) >= (2, 35)


def _literal(value: float) -> str:
    """A C double literal with exactly ``value``'s bits (hex float; inf and nan by macro)."""
    if value != value:
        return "NAN"
    if value in (float("inf"), float("-inf")):
        return "INFINITY" if value > 0 else "-INFINITY"
    return value.hex()


def simd_source(fn: ca.Function, lanes: int, vector_math: bool) -> str:
    """C source of ``fn`` over ``lanes`` samples per vector, with the batch driver.

    Args:
        fn: a CasADi SX Function.
        lanes: samples per vector (4 or 8).
        vector_math: call libmvec's vector ``sin``, ``atan``, ... (else scalar calls per lane).

    Returns:
        The C translation unit.

    Raises:
        ValueError: ``fn`` is not an SX function, or uses an operation not covered here.
    """
    if not fn.is_a("SXFunction"):
        raise ValueError(f"{fn.name()}: SIMD code needs an SX function")
    n_in = [fn.nnz_in(j) for j in range(fn.n_in())]
    n_out = [fn.nnz_out(j) for j in range(fn.n_out())]
    for j in range(fn.n_out()):
        if not fn.sparsity_out(j).is_dense():
            raise ValueError(f"{fn.name()}: output {j} must be dense (use ca.densify)")
    for j in range(fn.n_in()):
        if not fn.sparsity_in(j).is_dense():
            raise ValueError(f"{fn.name()}: input {j} must be dense")
    in_off = [sum(n_in[:j]) for j in range(len(n_in))]
    out_off = [sum(n_out[:j]) for j in range(len(n_out))]
    isa = MVEC_ISA[lanes]
    used: set[str] = set()
    body: list[str] = []

    def lane_call(name: str, o: int, args: list[int]) -> None:
        if vector_math and name in _MVEC:
            used.add(name)
            body.append(f"  w{o} = _ZGV{isa}N{lanes}v_{name}(w{args[0]});")
            return
        operands = ", ".join(f"w{a}[l]" for a in args)
        if len(args) == 1:  # an exact function (or the scalar path): per active lane
            body.append(f"  for (l = 0; l < nact; ++l) w{o}[l] = {name}({operands});")
        else:  # two arguments: a temporary, since o may be one of them
            body.append(f"  for (l = 0; l < nact; ++l) t[l] = {name}({operands});\n  w{o} = t;")

    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        ins = [int(i) for i in fn.instruction_input(k)]
        outs = [int(i) for i in fn.instruction_output(k)]
        if op == ca.OP_INPUT:
            body.append(f"  w{outs[0]} = x[{in_off[ins[0]] + ins[1]}];")
        elif op == ca.OP_OUTPUT:
            body.append(f"  y[{out_off[outs[0]] + outs[1]}] = w{ins[0]};")
        elif op == ca.OP_CONST:
            c = _literal(float(fn.instruction_constant(k)))
            body.append(f"  w{outs[0]} = (mv){{{', '.join([c] * lanes)}}};")
        elif op in _BINARY:
            body.append(f"  w{outs[0]} = w{ins[0]} {_BINARY[op]} w{ins[1]};")
        elif op == ca.OP_NEG:
            body.append(f"  w{outs[0]} = -w{ins[0]};")
        elif op == ca.OP_SQ:
            body.append(f"  w{outs[0]} = w{ins[0]} * w{ins[0]};")
        elif op == ca.OP_TWICE:  # CasADi: 2.*x
            body.append(f"  w{outs[0]} = TWO * w{ins[0]};")
        elif op == ca.OP_ASSIGN:
            body.append(f"  w{outs[0]} = w{ins[0]};")
        elif op in _COMPARE:  # C: (x < y) is 1.0 or 0.0
            body.append(f"  w{outs[0]} = MV_BOOL(w{ins[0]} {_COMPARE[op]} w{ins[1]});")
        elif op == ca.OP_NOT:
            body.append(f"  w{outs[0]} = MV_BOOL(w{ins[0]} == ZERO);")
        elif op == ca.OP_AND:
            body.append(f"  w{outs[0]} = MV_BOOL((w{ins[0]} != ZERO) & (w{ins[1]} != ZERO));")
        elif op == ca.OP_OR:
            body.append(f"  w{outs[0]} = MV_BOOL((w{ins[0]} != ZERO) | (w{ins[1]} != ZERO));")
        elif op == ca.OP_IF_ELSE_ZERO:  # CasADi: (c ? x : 0), +0 when c == 0
            body.append(f"  w{outs[0]} = (mv)((w{ins[0]} != ZERO) & (mvi)w{ins[1]});")
        elif op == ca.OP_FABS:
            body.append(f"  w{outs[0]} = (mv)((mvi)w{ins[0]} & ABS_MASK);")
        elif op == ca.OP_SIGN:  # CasADi: x < 0 ? -1 : x > 0 ? 1 : x
            body.append(f"  w{outs[0]} = mv_sign(w{ins[0]});")
        elif op in _LIBM_1:
            lane_call(_LIBM_1[op], outs[0], ins[:1])
        elif op in _LIBM_2:
            lane_call(_LIBM_2[op], outs[0], ins[:2])
        else:
            names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
            raise ValueError(f"{fn.name()}: operation {names.get(op, op)} has no SIMD code")
    n_work = max(fn.sz_w(), 1)
    decls = [
        f"  mv {', '.join(f'w{i}' for i in range(s, min(s + 16, n_work)))};"
        for s in range(0, n_work, 16)
    ]
    prelude = [
        f"#define MPCIL_W {lanes}",
        f"#define MPCIL_N_IN {len(n_in)}",
        f"#define MPCIL_N_OUT {len(n_out)}",
        f"#define MPCIL_IN_TOTAL {max(sum(n_in), 1)}",
        f"#define MPCIL_OUT_TOTAL {max(sum(n_out), 1)}",
        f"static const int mpcil_in_size[{len(n_in)}] = {{{', '.join(map(str, n_in))}}};",
        f"static const int mpcil_out_size[{len(n_out)}] = {{{', '.join(map(str, n_out))}}};",
        f"#define MPCIL_LANES_OF(c) {{{', '.join(['c'] * lanes)}}}",
    ]
    kernel = [
        f"/* {fn.name()}: {fn.n_instructions()} SX instructions, {lanes} lanes, "
        f"{'libmvec' if vector_math else 'scalar libm'} */",
        *(f"mv _ZGV{isa}N{lanes}v_{name}(mv);" for name in sorted(used)),
        "MPCIL_KERNEL {",
        *decls,
        "  mv t = ZERO;",
        "  int l;",
        "  (void)t; (void)l; (void)nact;",
        *body,
        "}",
    ]
    return "\n".join(prelude) + "\n" + _driver_source() + "\n" + "\n".join(kernel) + "\n"


def batch_function(
    fn: ca.Function, iterate: int = 1, threads: int = 1, simd: bool = True
) -> BatchFunction:
    """The fastest batch evaluator of ``fn`` this host has.

    Args:
        fn: a CasADi SX Function.
        iterate: applications per sample.
        threads: threads the batch is split over.
        simd: allow the SIMD build.

    Returns:
        :class:`SimdBatchFunction` where the host has AVX2 and libmvec (and ``simd``), else the
        scalar :class:`BatchFunction`.
    """
    if simd and host_lanes() is not None and libmvec_available():
        return SimdBatchFunction(fn, iterate=iterate, threads=threads)
    return BatchFunction(fn, iterate=iterate, threads=threads)


class SimdBatchFunction(BatchFunction):
    """:class:`BatchFunction` evaluated ``lanes`` samples per vector instruction.

    Args:
        fn: a CasADi SX ``Function`` with dense inputs and outputs.
        iterate: ``fn`` applied that many times per sample, output 0 feeding input 0.
        threads: threads the batch's blocks of ``lanes`` rows are split over.
        lanes: samples per vector (4: AVX2, 8: AVX-512F); ``None``: :func:`host_lanes`.
        vector_math: libmvec for the elementary functions (``None``: where available), else
            scalar libm per lane (bit-identical to :class:`BatchFunction`).
    """

    def __init__(
        self,
        fn: ca.Function,
        iterate: int = 1,
        threads: int = 1,
        lanes: int | None = None,
        vector_math: bool | None = None,
    ) -> None:
        super().__init__(fn, iterate=iterate, threads=threads)
        chosen = host_lanes() if lanes is None else lanes
        if chosen is None:
            raise ValueError("this host has no AVX2: use BatchFunction (see simd_available)")
        if isinstance(chosen, bool) or chosen not in ISA_FLAGS:
            raise ValueError(f"lanes must be one of {sorted(ISA_FLAGS)}, got {lanes!r}")
        isa = "avx512f" if chosen == 8 else "avx2"
        if host_flags() and isa not in host_flags():
            raise ValueError(f"{chosen} lanes need {isa}, which this CPU does not have")
        self.lanes = int(chosen)
        if vector_math and not libmvec_available():
            raise ValueError("vector_math needs glibc >= 2.35 on x86-64 (libmvec)")
        self.vector_math = libmvec_available() if vector_math is None else bool(vector_math)
        self.row_block = self.lanes

    def _library_builds(self) -> Iterator[tuple[str, str, tuple[str, ...], dict[str, Any]]]:
        """The SIMD library first; where it does not build, CasADi's scalar C (and failing that
        too, its virtual machine)."""
        source = simd_source(self.fn, self.lanes, self.vector_math)
        options: dict[str, Any] = {
            "what": f"CasADi function {self.fn.name()} ({self.lanes} lanes)",
            "fallback": "CasADi's scalar C is used (the same numbers to rounding)",
            "libs": ("-lmvec",) if self.vector_math else (),
        }
        yield source, "casadi_simd", (*CFLAGS, *ISA_FLAGS[self.lanes]), options
        yield from super()._library_builds()
