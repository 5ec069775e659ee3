"""CasADi functions compiled to C and evaluated over a batch in one call.

The plants and the model's batched numbers (:mod:`mpcil.plants.pacejka`, :mod:`mpcil.core.model`)
are CasADi ``SX`` functions. Called through ``Function.map`` they run in CasADi's virtual machine;
:class:`BatchFunction` instead compiles the code CasADi generates for the same function, with
the batch driver ``mpcil/native/csrc/casadi_batch.c``, and calls it with ctypes on row-major numpy
arrays. The operations are CasADi's, in its order, built without floating-point contraction
(``-ffp-contract=off``), so the results equal the virtual machine's bit for bit (tested in
tests/test_plants.py and tests/test_model.py). Libraries are cached like the MPC kernels
(:func:`mpcil.native.cbuild.build_shared_library`, keyed by the source, compiler and flags).
Without a C compiler the virtual machine is used, with the same results.

``threads=k`` splits a batch into ``k`` contiguous row ranges evaluated concurrently, each by its
own thread with its own work arrays: ctypes releases the GIL while a ``CDLL`` function runs, and
the ``k - 1`` helper threads are persistent, woken by a lock pair (about 9 us a call; a
``ThreadPoolExecutor``'s futures cost 16 us and more). A sample's arithmetic does not depend on
its range, so the results equal ``threads=1`` bit for bit (tests/test_casadi_threads.py).
"""

from __future__ import annotations

import ctypes
import os
import threading
import weakref
from collections.abc import Callable, Iterator, Mapping
from importlib import resources
from typing import Any

import casadi as ca
import numpy as np

CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-math-errno")
"""No ``-ffast-math``, no FMA contraction: the C code rounds exactly as CasADi's VM does
(``-fno-math-errno`` only drops the ``errno`` side effect of the math functions)."""

_INLINE_CALLS = {
    "return fmax(x, y);": "return mpcil_fmax(x, y);",
    "return fmin(x, y);": "return mpcil_fmin(x, y);",
}


def inline_math(source: str) -> str:
    """CasADi's generated source with its helpers ``casadi_fmax``/``casadi_fmin``/``casadi_sq``
    made ``static`` and the first two calling ``mpcil/native/csrc/casadi_math.h``'s inline versions of
    ``fmax``/``fmin`` (the C library's result for every pair of inputs,
    tests/test_casadi_inline.py), so that the compiler inlines them.

    As generated they are exported functions that call ``fmax``/``fmin`` through the PLT: under
    ``-fPIC`` an exported function may be interposed and is not inlined. The curvature
    ``kappa(sigma) = sum_j jump_j max(0, sigma - sigma_j)`` of the paper's road makes 30 such
    calls per evaluation of the plant's ODE (132 ``fmax`` and 4 ``fmin`` per RK4 substep of the
    ``pacejka`` plant, a fifth of its time, docs/benchmarks.md "Third round"). With glibc on
    x86-64 the header's versions are written out, elsewhere they call the library. A generated
    source without these helpers is returned unchanged but for the include.

    Args:
        source: the C that ``casadi.CodeGenerator`` dumps.

    Returns:
        The source to compile beside ``casadi_math.h``.
    """
    for call, inline in _INLINE_CALLS.items():
        source = source.replace(call, inline)
    source = source.replace("\ncasadi_real casadi_", "\nstatic casadi_real casadi_")
    return '#include "casadi_math.h"\n' + source


def _math_header() -> str:
    return resources.files("mpcil.native").joinpath("csrc/casadi_math.h").read_text()


_DRIVER: str | None = None
_LIBS: dict[str, Any] = {}
_DPTR = ctypes.POINTER(ctypes.c_double)
MIN_ROWS_PER_THREAD = 1
"""Row blocks a thread gets at least: ``B`` rows in blocks of ``row_block`` (1; the SIMD width
in :class:`mpcil.native.casadi_simd.SimdBatchFunction`) run on ``min(threads, blocks //
MIN_ROWS_PER_THREAD)`` threads (at least one). Waking a helper costs about 10 us and a
commonroad sample 65 us a step in scalar C, so one row already pays; a function much cheaper
per row should keep ``threads=1``."""


def _driver_source() -> str:
    global _DRIVER
    if _DRIVER is None:
        _DRIVER = resources.files("mpcil.native").joinpath("csrc/casadi_batch.c").read_text()
    return _DRIVER


def compiled_enabled() -> bool:
    """Whether CasADi functions are compiled to C (``MPCIL_CASADI_C=0`` turns it off: the VM is
    used; results are the same).

    Returns:
        False only when the variable is ``0``.
    """
    return os.environ.get("MPCIL_CASADI_C", "1") != "0"


def check_threads(threads: object, who: str = "") -> int:
    """``threads`` as the thread count of a batch split (:class:`BatchFunction`), or
    ``ValueError`` naming ``who`` (e.g. ``"pacejka "``) and what is accepted.

    Args:
        threads: the option's value.
        who: prefix of the message.

    Returns:
        The count, an int >= 1.
    """
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(
            f"{who}threads must be an integer >= 1 (1: the caller's thread only), got {threads!r}"
        )
    return int(threads)


class _Helper:
    """A persistent daemon thread that runs ``fn(*args)`` once per :meth:`start`, :meth:`wait`
    returning its result (two locks: cheaper than futures, which build a condition each)."""

    def __init__(self, fn: Any) -> None:
        self._fn = fn
        self._go, self._done = threading.Lock(), threading.Lock()
        self._go.acquire()
        self._done.acquire()
        self._args: tuple[Any, ...] | None = ()
        self._result: Any = 0
        self._error: BaseException | None = None
        threading.Thread(target=self._loop, name="mpcil-casadi", daemon=True).start()

    def _loop(self) -> None:
        while True:
            self._go.acquire()
            if self._args is None:
                return
            try:
                self._result = self._fn(*self._args)
            except BaseException as err:  # noqa: BLE001 - handed to the waiting caller
                self._error = err
            self._done.release()

    def start(self, args: tuple[Any, ...]) -> None:
        """Run ``fn(*args)`` on the helper thread."""
        self._args = args
        self._go.release()

    def wait(self) -> Any:
        """The result of the call :meth:`start` began (its exception re-raised here)."""
        self._done.acquire()
        if self._error is not None:
            err, self._error = self._error, None
            raise err
        return self._result

    def stop(self) -> None:
        """End the thread (it holds no reference to the function's owner)."""
        self._args = None
        self._go.release()


class BatchFunction:
    """``fn`` (a CasADi ``Function`` with dense vector inputs and outputs) over a batch.

    Call with one array per input, each (B, n_in) row by row or a scalar broadcast to every
    sample; returns one (B, n_out) array per output. ``iterate=k`` applies ``fn`` ``k`` times
    per sample, output 0 feeding input 0 (the substeps of a plant step). ``threads=t`` splits
    the batch's rows into ``min(t, B // MIN_ROWS_PER_THREAD)`` contiguous ranges evaluated
    concurrently by the caller and ``t - 1`` persistent helper threads (the same results as
    ``threads=1``).
    """

    def __init__(self, fn: ca.Function, iterate: int = 1, threads: int = 1) -> None:
        """Wrap ``fn``; its C library is built on first use.

        Args:
            fn: a CasADi Function with dense vector inputs and outputs.
            iterate: applications per sample, output 0 feeding input 0.
            threads: threads the batch is split over.

        Raises:
            ValueError: ``threads`` not an integer >= 1.
        """
        self.threads = check_threads(threads)
        self.fn = fn
        self.iterate = int(iterate)
        self.n_in = [fn.size1_in(j) * fn.size2_in(j) for j in range(fn.n_in())]
        self.n_out = [fn.size1_out(j) * fn.size2_out(j) for j in range(fn.n_out())]
        for j in range(fn.n_out()):
            if not fn.sparsity_out(j).is_dense():
                raise ValueError(f"{fn.name()}: output {j} must be dense (use ca.densify)")
        if self.iterate > 1 and self.n_in[0] != self.n_out[0]:
            raise ValueError("iterate > 1 needs input 0 and output 0 of the same size")
        self.row_block = 1
        self._lib: Any = None
        self._tried = False
        self._maps: dict[int, ca.Function] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_lib"], state["_tried"], state["_maps"] = None, False, {}
        for key in ("_ready", "_bufs", "_work", "_helpers", "_helpers_pid", "_eval"):
            state.pop(key, None)  # addresses of this process's arrays, its threads
        return state

    # ------------------------------------------------------------------ build
    def _load(self) -> Any:
        """The library of the first of :meth:`_library_builds` that builds (cached per process
        under its source and flags), or None: compilation off, no compiler (the VM is used)."""
        if self._tried:
            return self._lib
        self._tried = True
        if not compiled_enabled():
            return None
        from mpcil.native.cbuild import build_shared_library

        for source, name, flags, options in self._library_builds():
            key = "\n".join([source, *flags])
            if key not in _LIBS:
                path = build_shared_library(source, name, flags, stacklevel=4, **options)
                if path is None:
                    continue
                _LIBS[key] = self._bind(path)
            self._lib = _LIBS[key]
            return self._lib
        return None

    def _library_builds(self) -> Iterator[tuple[str, str, tuple[str, ...], dict[str, Any]]]:
        """The libraries to try in turn, each ``(source, name, flags, options)``: the arguments
        of :func:`mpcil.native.cbuild.build_shared_library`, made when reached (a subclass yields
        its own first)."""
        name = self.fn.name()
        gen = ca.CodeGenerator(
            f"{name}.c",
            {"with_header": False, "casadi_real": "double", "casadi_int": "long long int"},
        )
        gen.add(self.fn)
        source = inline_math(gen.dump()) + "\n#define MPCIL_FN " + name + "\n" + _driver_source()
        options: dict[str, Any] = {
            "what": f"CasADi function {name}",
            "fallback": "CasADi's virtual machine is used (same results)",
            "includes": {"casadi_math.h": _math_header()},
        }
        yield source, "casadi_batch", CFLAGS, options

    @staticmethod
    def _bind(path: Any) -> Any:
        """Load the library at ``path`` and declare its ``mpcil_batch_eval_rows``."""
        lib = ctypes.CDLL(str(path))
        fn = lib.mpcil_batch_eval_rows
        fn.restype = ctypes.c_int
        fn.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
        ]
        return lib

    def _setup(self, lib: Any) -> None:
        f = self.fn
        self._work = [  # iw, w, tmp: one set per thread
            (
                np.zeros(max(f.sz_iw(), 1), dtype=np.int64),
                np.zeros(max(f.sz_w(), 1)),
                np.zeros(max(self.n_in[0], 1)),
            )
            for _ in range(self.threads)
        ]
        self._bufs: dict[int, tuple[Any, ...]] = {}
        self._eval = lib.mpcil_batch_eval_rows
        self._helpers: list[_Helper] = []
        self._helpers_pid = -1
        self._ready = True

    def _helper_threads(self) -> list[_Helper]:
        """The ``threads - 1`` helper threads, started on first use and again in a forked child
        (whose copies have no threads); they end when this object is collected."""
        if not self._helpers or self._helpers_pid != os.getpid():
            self._helpers = [_Helper(self._eval) for _ in range(self.threads - 1)]
            self._helpers_pid = os.getpid()
            for h in self._helpers:
                weakref.finalize(self, h.stop)
        return self._helpers

    def _buffers(self, batch: int) -> tuple[Any, ...]:
        """Input and output arrays for ``batch`` samples with the driver's pointer tables and one
        argument list per row range (its own work arrays), built once per batch size (an array's
        address costs microseconds to read from Python, more than copying a small batch into a
        buffer whose address is known)."""
        bufs = self._bufs.get(batch)
        if bufs is None:
            ins = [np.zeros((batch, n)) for n in self.n_in]
            outs = [np.zeros((batch, n)) for n in self.n_out]
            in_ptr = np.array([a.ctypes.data for a in ins], dtype=np.uintp)
            in_stride = np.array(self.n_in, dtype=np.int32)
            out_ptr = np.array([o.ctypes.data for o in outs], dtype=np.uintp)
            out_stride = np.array(self.n_out, dtype=np.int32)
            edges = self._row_edges(batch)
            parts = len(edges) - 1
            args = [
                (
                    edges[k],
                    edges[k + 1],
                    self.iterate,
                    self.n_in[0],
                    in_ptr.ctypes.data,
                    in_stride.ctypes.data,
                    out_ptr.ctypes.data,
                    out_stride.ctypes.data,
                    len(ins),
                    len(outs),
                    *(a.ctypes.data for a in self._work[k]),
                )
                for k in range(parts)
            ]
            keep = (in_ptr, out_ptr, out_stride)  # alive as long as args holds their addresses
            bufs = self._bufs[batch] = (ins, outs, in_stride, keep, args)
        return bufs

    def _row_edges(self, batch: int) -> list[int]:
        """Boundaries of the threads' contiguous row ranges, in whole blocks of ``row_block``
        rows (1 here; a block of SIMD lanes in :class:`mpcil.native.casadi_simd.SimdBatchFunction`)."""
        block = self.row_block
        blocks = -(-batch // block)
        parts = max(1, min(self.threads, blocks // MIN_ROWS_PER_THREAD))
        return [min(batch, block * (blocks * k // parts)) for k in range(parts + 1)]

    # ------------------------------------------------------------------ evaluate
    def compiled(self) -> bool:
        """Whether the C library is available (else :meth:`__call__` runs CasADi's VM).

        Returns:
            True when compiled and loaded.
        """
        return self._load() is not None

    def __call__(self, *inputs: Any) -> list[np.ndarray]:
        if len(inputs) != len(self.n_in):
            raise ValueError(f"{self.fn.name()} takes {len(self.n_in)} inputs, got {len(inputs)}")
        arrays: list[np.ndarray] = []
        batch: int | None = None
        for j, x in enumerate(inputs):
            a = np.asarray(x, dtype=np.float64)
            if a.size == 1 and self.n_in[j] == 1 and a.ndim < 2:
                arrays.append(a.reshape(1))
                continue
            a = a.reshape(-1, self.n_in[j])
            if batch is not None and a.shape[0] != batch:
                raise ValueError(f"{self.fn.name()}: inputs have different batch sizes")
            batch = a.shape[0]
            arrays.append(a)
        batch = 1 if batch is None else batch
        lib = self._load()
        if lib is None:
            return self._vm([np.ascontiguousarray(a) for a in arrays], batch)
        if not getattr(self, "_ready", False):
            self._setup(lib)
        ins, outs, in_stride, _, args = self._buffers(batch)
        for j, a in enumerate(arrays):
            if a.ndim == 1:  # one value for every sample
                ins[j][0, 0] = a[0]
                in_stride[j] = 0
            else:
                np.copyto(ins[j], a)
                in_stride[j] = self.n_in[j]
        self._evaluate(args)
        return [o.copy() for o in outs]

    def _evaluate(self, args: list[tuple[Any, ...]]) -> None:
        """Run the driver on every row range of ``args`` (:meth:`_buffers`), the first on this
        thread and the others on the helper threads, concurrently."""
        if len(args) == 1:
            rc = self._eval(*args[0])
        else:
            helpers = self._helper_threads()[: len(args) - 1]
            for h, a in zip(helpers, args[1:]):
                h.start(a)
            try:
                rc = self._eval(*args[0])
            finally:  # every helper is waited for, whatever happens here
                rcs = [h.wait() for h in helpers]
            rc = next((r for r in (rc, *rcs) if r != 0), 0)
        if rc != 0:
            raise RuntimeError(f"{self.fn.name()}: evaluation failed (code {rc})")

    def for_batch(self, batch: int, fixed: Mapping[int, float]) -> Callable[..., np.ndarray] | None:
        """``fn`` over ``batch`` samples as a function of its per-sample inputs only: the inputs
        ``fixed`` (index -> value) are broadcast to every sample, the others are passed in
        order as float64 arrays of ``batch`` rows ((batch,) for a one-value input). The same
        evaluation as calling this object (bit for bit), with the argument handling of
        :meth:`__call__` done once; for loops that call it every step (a rollout's plant).

        Args:
            batch: samples per call.
            fixed: input index -> the value every sample gets.

        Returns:
            ``call(*per_sample) -> output 0`` (a fresh (batch, n_out) array), or None without
            the compiled library (call this object instead).
        """
        lib = self._load()
        if lib is None:
            return None
        if not getattr(self, "_ready", False):
            self._setup(lib)
        ins, outs, in_stride, _, args = self._buffers(batch)
        strides = [0 if j in fixed else n for j, n in enumerate(self.n_in)]
        consts = [(ins[j], float(v)) for j, v in fixed.items()]
        targets = [
            ins[j].reshape(batch) if n == 1 else ins[j]
            for j, n in enumerate(self.n_in)
            if j not in fixed
        ]
        out, evaluate, copyto = outs[0], self._evaluate, np.copyto

        def call(*arrays: np.ndarray) -> np.ndarray:
            in_stride[:] = strides  # the buffers are shared with __call__, which may broadcast
            for buf, value in consts:
                buf[0, 0] = value
            for buf, a in zip(targets, arrays):
                copyto(buf, a)
            evaluate(args)
            return out.copy()

        return call

    def _vm(self, arrays: list[np.ndarray], batch: int) -> list[np.ndarray]:
        """The same function in CasADi's virtual machine (``Function.map``)."""
        if batch not in self._maps:
            self._maps[batch] = self.fn.map(batch)
        args = [a.reshape(1, 1) if a.ndim == 1 else a.T for a in arrays]
        x = args[0]
        for _ in range(self.iterate):
            res = self._maps[batch](x, *args[1:])
            res = res if isinstance(res, (list, tuple)) else [res]
            x = res[0]
        out = []
        for j, r in enumerate(res):  # (rows, cols * batch) -> per sample, column-major
            rows, cols = self.fn.size1_out(j), self.fn.size2_out(j)
            m = np.asarray(r).reshape(rows, batch, cols).transpose(1, 2, 0)
            out.append(np.ascontiguousarray(m.reshape(batch, rows * cols)))
        return out
