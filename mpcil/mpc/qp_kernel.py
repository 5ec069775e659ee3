"""Compiled engine of the ``qp`` backend: build, load and call ``csrc/mpcil_qp.c``.

The kernel (C, in ``mpcil/mpc/csrc``) does the linearisation, the condensing, the interior point
method and the KKT adjoint (through the condensing and the linearisation point), 8 samples at
once in SIMD lanes; the batch is split over threads by :class:`mpcil.mpc.qp_backend.QPBackend`.
It exploits the structure that batched torch cannot: the output rows at step ``k`` depend on
``u_0..u_{k-1}`` only (lower-triangular condensed matrix), the ``u`` rows are the identity, each
sample stops at its own convergence, and the working set stays in cache. ``u0`` is a scalar per
sample, so the adjoint runs once with a unit seed at the end of the forward and stores
``d u0 / d (x0, theta)``; the backward scales it.

The interface is two structs declared in ``csrc/mpcil_qp.h`` and mirrored here as
:class:`ctypes.Structure` (:class:`QPConfig`: sizes, options and tables of a problem;
:class:`QPIO`: the per-call arrays); :func:`load` checks their layout against the library's
``mpcil_qp_layout``. The library is compiled once per CPU with the machine's C compiler and
cached in ``$MPCIL_CACHE`` (default ``~/.cache/mpcil``) ``/qp`` (:mod:`mpcil.native.cbuild`).
"""

from __future__ import annotations

import ctypes
from importlib import resources
from pathlib import Path

import numpy as np

from mpcil.native.cbuild import build_shared_library, cpu_signature, find_compiler
from mpcil.native.cbuild import cache_dir as _cache_dir

SOURCE_FILE = "mpcil_qp.c"
HEADER_FILE = "mpcil_qp.h"

CFLAGS = (
    "-O3",
    "-march=native",
    "-ffp-contract=fast",
    "-fopenmp-simd",
    "-fPIC",
    "-shared",
    "-std=c99",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-fassociative-math",
    "-fno-signed-zeros",
    "-Wall",
    "-Wextra",
)
"""Build flags (the cache key includes them; a test builds with ``-Werror`` as well)."""

LANES = 8  # the SIMD build; a one-lane build serves remainders of 1-2 samples

_i32, _f64, _ptr = ctypes.c_int32, ctypes.c_double, ctypes.c_void_p


class QPConfig(ctypes.Structure):
    """``mpcil_qp_config`` of ``csrc/mpcil_qp.h``: one problem's sizes, options and tables
    (pointer fields hold addresses of arrays the caller keeps alive)."""

    _fields_ = (
        [
            (n, _i32)
            for n in (
                "horizon",
                "nx",
                "n_channels",
                "max_iter",
                "n_theta",
                "need_grad",
                "n_grid",
                "n_knots",
                "delta_col",
                "n_groups",
                "cost",
                "reserved",
            )
        ]
        + [
            (n, _f64)
            for n in (
                "rho1",
                "rho2",
                "tol",
                "tol_gap",
                "eta",
                "lam_slack0",
                "s_min",
                "ds",
                "v_x",
                "step",
                "gain",
            )
        ]
        + [
            (n, _ptr)
            for n in ("chan", "tab_vals", "tab_slopes", "knots", "kappa", "kslope", "bound")
        ]
    )


class QPIO(ctypes.Structure):
    """``mpcil_qp_io`` of ``csrc/mpcil_qp.h``: addresses of the per-call arrays (batch-first,
    C-contiguous)."""

    _fields_ = [
        (n, _ptr)
        for n in (
            "x0",
            "theta",
            "u",
            "s",
            "t",
            "lam",
            "iters",
            "status",
            "jac_x0",
            "jac_theta",
            "grad_ok",
        )
    ]


def python_layout() -> list[int]:
    """``sizeof`` and field offsets of :class:`QPConfig` then :class:`QPIO` as ctypes lays them
    out.

    Returns:
        ``[sizeof, offsets..., sizeof, offsets...]`` (bytes), in the order of the C function
        ``mpcil_qp_layout``.
    """
    out: list[int] = []
    for struct in (QPConfig, QPIO):
        out += [ctypes.sizeof(struct)] + [getattr(struct, n).offset for n, *_ in struct._fields_]
    return out


def c_layout(dll: ctypes.CDLL) -> list[int]:
    """The same numbers as the C compiler laid them out (``mpcil_qp_layout``).

    Args:
        dll: the loaded kernel.

    Returns:
        The sizes and offsets (bytes); equal to :func:`python_layout` for a usable kernel.
    """
    buf = (ctypes.c_size_t * 64)()
    n = dll.mpcil_qp_layout(buf, 64)
    return list(buf[:n])


def sources() -> dict[str, str]:
    """The kernel's C files (package data in ``mpcil/mpc/csrc``).

    Returns:
        ``{file name: source text}`` of the kernel and its header.
    """
    root = resources.files("mpcil.mpc") / "csrc"
    return {name: (root / name).read_text() for name in (SOURCE_FILE, HEADER_FILE)}


def cache_dir() -> Path:
    """Where the compiled kernels are cached.

    Returns:
        ``$MPCIL_CACHE`` or ``~/.cache/mpcil``, plus ``qp``.
    """
    return _cache_dir("qp")


def build(
    lanes: int = LANES, cflags: tuple[str, ...] = CFLAGS, directory: Path | None = None
) -> Path | None:
    """Compile the kernel with ``lanes`` samples per block (cached by content).

    Args:
        lanes: samples solved side by side in one block (SIMD lanes).
        cflags: compiler flags.
        directory: the cache directory (default :func:`cache_dir`).

    Returns:
        The library's path, or None (with a warning) when no C compiler works.
    """
    files = sources()
    flags = tuple(cflags) if lanes == LANES else tuple(cflags) + (f"-DLB={int(lanes)}",)
    return build_shared_library(
        files[SOURCE_FILE],
        "mpcil_qp",
        flags,
        extra_key=(cpu_signature(),),
        directory=directory if directory is not None else cache_dir(),
        compiler=find_compiler(),
        what="the qp kernel",
        fallback="the qp backend needs it (engine='torch' is the slow reference implementation)",
        stacklevel=4,
        includes={HEADER_FILE: files[HEADER_FILE]},
    )


def open_library(path: Path, lanes: int) -> ctypes.CDLL:
    """Load a built kernel, declare its entry points and check its lanes and struct layout.

    Args:
        path: the shared library.
        lanes: the lanes it was built with.

    Returns:
        The loaded library.

    Raises:
        RuntimeError: other lanes, or a struct layout that differs from :class:`QPConfig` /
            :class:`QPIO`.
    """
    dll = ctypes.CDLL(str(path))
    dll.mpcil_qp_solve_blocks.argtypes = [
        ctypes.c_int,
        ctypes.c_int,
        ctypes.POINTER(QPConfig),
        ctypes.POINTER(QPIO),
    ]
    dll.mpcil_qp_solve_blocks.restype = None
    dll.mpcil_qp_layout.argtypes = [ctypes.POINTER(ctypes.c_size_t), ctypes.c_int]
    dll.mpcil_qp_layout.restype = ctypes.c_int
    if dll.mpcil_qp_lanes() != lanes:
        raise RuntimeError(f"qp kernel {path} has {dll.mpcil_qp_lanes()} lanes, expected {lanes}")
    if c_layout(dll) != python_layout():
        raise RuntimeError(
            f"qp kernel {path}: struct layout {c_layout(dll)} differs from "
            f"qp_kernel.QPConfig/QPIO {python_layout()}"
        )
    return dll


_LIBS: dict[int, ctypes.CDLL | None] = {}


def load(lanes: int = LANES) -> ctypes.CDLL | None:
    """The compiled kernel with ``lanes`` samples per block, built on first use and kept for the
    process.

    Args:
        lanes: 8 (:data:`LANES`), or 1 for small remainders.

    Returns:
        The library, or None (with a warning) when no compiler works.
    """
    if lanes not in _LIBS:
        path = build(lanes)
        _LIBS[lanes] = open_library(path, lanes) if path is not None else None
    return _LIBS[lanes]


def addr(a: np.ndarray) -> int:
    """Address of a C-contiguous float64 / int32 buffer (cheaper than ``a.ctypes.data``).

    Args:
        a: the array handed to the kernel.

    Returns:
        Its data pointer as an int.

    Raises:
        TypeError: a buffer that is not C-contiguous float64 or int32 (an internal error).
    """
    if not a.flags.c_contiguous or a.dtype not in (np.float64, np.int32):
        raise TypeError(
            f"internal error: kernel buffers must be C-contiguous float64/int32, "
            f"got {a.dtype} {a.shape}"
        )
    return a.__array_interface__["data"][0]


__all__ = [
    "CFLAGS",
    "LANES",
    "QPConfig",
    "QPIO",
    "addr",
    "build",
    "c_layout",
    "load",
    "open_library",
    "python_layout",
    "sources",
]
