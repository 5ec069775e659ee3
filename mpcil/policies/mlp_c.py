"""The policies' dense ReLU network evaluated in C: the closed loop's path of record.

A closed-loop rollout evaluates the network of ``policy=nn`` and ``policy=nnmpc`` (paper sec.
4.5) once per time step on a small batch, where each torch operation costs more in dispatch
than in arithmetic. :class:`CompiledMLP` runs the whole network, and the fixed output scale, in
one call of ``mpcil/native/csrc/mlp_forward.c``, reading the parameters in place (an optimiser step
is seen at the next call). Every output is the fused multiply-add chain over the inputs in
order, then plus the bias: IEEE operations in a fixed order, so the result is the same bits on
every x86-64 CPU, whatever BLAS torch was built with. Wherever the library builds, the rollout
uses it (:func:`available`); torch's ``F.linear`` is the fallback without a C compiler or with
``MPCIL_CASADI_C=0``. The two agree to rounding (:meth:`CompiledMLP.agrees_with_torch`, a
check of the build, not of the bits); they are equal bit for bit only where the BLAS happens to
round as the chain does (:meth:`CompiledMLP.matches_torch`: MKL's dgemm on Intel AVX-512 hosts
for batches above one; not on AMD EPYC, and never for a one-output layer).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from mpcil.native.lazy_library import ShippedLibrary

CFLAGS = (
    "-O3",
    "-march=native",
    "-fPIC",
    "-shared",
    "-std=c99",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-Wall",
    "-Wextra",
)
"""No contraction but the explicit ``fma``, no reassociation: the bits do not depend on the CPU;
``-march=native`` makes ``fma`` one instruction (the cache key includes the CPU)."""

AGREEMENT_TOL = 1e-12
"""How far the C network may be from torch's (relative to the outputs' largest magnitude) in
:meth:`CompiledMLP.agrees_with_torch`: rounding differences of a few ulps are ~1e-15; a wrong
build or layout is off by far more."""

MAX_LAYERS = 8
"""``MPCIL_MLP_MAX_LAYERS`` of ``mpcil/native/csrc/mlp_forward.h``."""


class MLPSpec(ctypes.Structure):
    """``mpcil_mlp`` of ``mpcil/native/csrc/mlp_forward.h``: sizes and parameter addresses."""

    _fields_ = [
        ("n_layers", ctypes.c_int),
        ("sizes", ctypes.c_int * (MAX_LAYERS + 1)),
        ("weight", ctypes.c_void_p * MAX_LAYERS),
        ("bias", ctypes.c_void_p * MAX_LAYERS),
        ("out_scale", ctypes.c_void_p),
    ]


C_LIBRARY = ShippedLibrary(
    stem="mlp_forward",
    spec=MLPSpec,
    layout_symbol="mpcil_mlp_layout",
    functions={
        "mpcil_mlp_forward": (
            ctypes.c_int,
            [ctypes.c_void_p, ctypes.c_int] + [ctypes.c_void_p] * 3,
        ),
    },
    cflags=CFLAGS,
    what="the network forward",
    fallback="torch evaluates the network (equal to rounding)",
    per_cpu=True,
)
"""``mpcil/native/csrc/mlp_forward.c``: build (``C_LIBRARY.build``), load (``C_LIBRARY.open``)."""
library = C_LIBRARY.library
"""The loaded library, built on first use; None without a compiler or with
``MPCIL_CASADI_C=0``."""


def available() -> bool:
    """Is the C network there (built or cached, loaded)? Then it is the rollout's path.

    Returns:
        False without a C compiler or with ``MPCIL_CASADI_C=0``.
    """
    return library() is not None


class CompiledMLP:
    """``out_scale * net(x)`` for an :class:`mpcil.policies.nn.MLP` (float64, CPU, contiguous
    parameters), on numpy arrays (B, n_in) -> (B, n_out).

    Args:
        net: the network; its parameters are read in place at every call.
        out_scale: the fixed factors of the outputs (a float or one per output).
    """

    def __init__(self, net: Any, out_scale: npt.ArrayLike) -> None:
        layers = list(net.layers)
        if not 1 <= len(layers) <= MAX_LAYERS:
            raise ValueError(f"CompiledMLP takes 1 to {MAX_LAYERS} layers, got {len(layers)}")
        self.net = net
        self.params = [t for layer in layers for t in (layer.weight, layer.bias)]
        for t in self.params:
            if t.dtype != torch.float64 or t.device.type != "cpu" or not t.is_contiguous():
                raise ValueError("CompiledMLP needs float64, contiguous CPU parameters")
        self.n_in, self.n_out = layers[0].in_features, layers[-1].out_features
        self.scale = np.array(
            np.broadcast_to(np.asarray(out_scale, dtype=np.float64), (self.n_out,))
        )
        widest = max([self.n_in] + [layer.out_features for layer in layers])
        n_weights = sum(layer.in_features * layer.out_features for layer in layers)
        self._work = np.empty(n_weights + 2 * widest)  # transposed weights, two activations
        self.spec = MLPSpec()
        self.spec.n_layers = len(layers)
        self.spec.sizes[0] = self.n_in
        for i, layer in enumerate(layers):
            self.spec.sizes[i + 1] = layer.out_features
        self.spec.out_scale = self.scale.ctypes.data
        self._checked: dict[int, bool] = {}
        self._agrees: dict[int, bool] = {}
        self._bufs: dict[int, tuple[np.ndarray, np.ndarray, tuple[int, ...]]] = {}

    def bound_to(self, net: Any) -> bool:
        """Whether this is the evaluator of ``net`` as it is now (same layers and parameter
        tensors, still float64, contiguous, on the CPU).

        Args:
            net: the policy's network (its ``layers``).

        Returns:
            True when the compiled evaluator still reads ``net``'s parameters in place.
        """
        current = [t for layer in net.layers for t in (layer.weight, layer.bias)]
        return (
            net is self.net
            and len(current) == len(self.params)
            and all(a is b for a, b in zip(current, self.params))
            and all(
                t.dtype == torch.float64 and t.device.type == "cpu" and t.is_contiguous()
                for t in current
            )
        )

    def _bind(self) -> None:
        """Parameter addresses (an optimiser updates in place; a reassignment changes them)."""
        for i in range(self.spec.n_layers):
            self.spec.weight[i] = self.params[2 * i].data_ptr()
            self.spec.bias[i] = self.params[2 * i + 1].data_ptr()

    def _buffers(self, batch: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """Input and output arrays for ``batch`` samples and the call's arguments, built once
        per batch size (reading an array's address from Python costs microseconds)."""
        bufs = self._bufs.get(batch)
        if bufs is None:
            x, y = np.zeros((batch, self.n_in)), np.zeros((batch, self.n_out))
            args = (
                ctypes.addressof(self.spec),
                batch,
                x.ctypes.data,
                y.ctypes.data,
                self._work.ctypes.data,
            )
            bufs = self._bufs[batch] = (x, y, args)
        return bufs

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``out_scale * net(x)``; requires :func:`library` (see :func:`available`)."""
        lib = library()
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValueError(f"CompiledMLP input must have shape (B, {self.n_in}), got {x.shape}")
        x_buf, y, args = self._buffers(x.shape[0])
        np.copyto(x_buf, x)
        self._bind()
        rc = lib.mpcil_mlp_forward(*args)
        if rc != 0:
            raise RuntimeError(f"mpcil_mlp_forward failed (code {rc})")
        return y.copy()

    def prepared(self, batch: int) -> tuple[np.ndarray, Callable[[], np.ndarray]]:
        """The network for a loop that evaluates it on ``batch`` samples many times with
        parameters that stay where they are (a rollout's forward): the parameters are bound
        now, and the input and output are buffers reused by every call.

        Args:
            batch: samples per call.

        Returns:
            ``(x, run)``: write the inputs into ``x`` (batch, n_in), then ``run()`` returns
            ``out_scale * net(x)`` in the output buffer (batch, n_out), which the next call
            overwrites.

        Raises:
            RuntimeError: no library (see :func:`available`).
        """
        lib = library()
        if lib is None:
            raise RuntimeError("CompiledMLP.prepared needs the compiled library")
        x, y, args = self._buffers(batch)
        self._bind()
        forward = lib.mpcil_mlp_forward

        def run() -> np.ndarray:
            rc = forward(*args)
            if rc != 0:
                raise RuntimeError(f"mpcil_mlp_forward failed (code {rc})")
            return y

        return x, run

    def torch_forward(self, x: np.ndarray) -> np.ndarray:
        """The same in torch (``net(x) * out_scale``): the fallback where there is no library, and
        the reference of :meth:`agrees_with_torch`.

        Args:
            x: inputs (B, n_in), float64.

        Returns:
            Outputs (B, n_out), float64.
        """
        with torch.no_grad():
            out = self.net(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64)))
            return (out * torch.from_numpy(self.scale)).numpy()

    def _trial_inputs(self, batch: int, trials: int) -> list[np.ndarray]:
        """Random inputs of several scales for the comparisons with torch (fixed seeds)."""
        rng = np.random.default_rng(batch)
        return [rng.normal(size=(batch, self.n_in)) * 10.0 ** (i - 1) for i in range(trials)]

    def agrees_with_torch(self, batch: int, trials: int = 4) -> bool:
        """Does the C result equal torch's to rounding for batches of ``batch`` samples (every
        output within :data:`AGREEMENT_TOL` of the largest, on random inputs of several
        scales, checked once per batch size)? A check that the library is the network, not
        that it rounds as the BLAS does. False without the library.

        Args:
            batch: samples per call (at least 1).
            trials: random input sets to compare.

        Returns:
            True where the compiled network may stand in for torch's.
        """
        if batch not in self._agrees:
            ok = library() is not None and batch >= 1
            for x in self._trial_inputs(batch, trials) if ok else []:
                got, want = self(x), self.torch_forward(x)
                scale = max(float(np.abs(want).max()), np.finfo(float).tiny)
                if not np.abs(got - want).max() <= AGREEMENT_TOL * scale:
                    ok = False
                    break
            self._agrees[batch] = ok
        return self._agrees[batch]

    def matches_torch(self, batch: int, trials: int = 4) -> bool:
        """Is the C result bit-identical to torch's for batches of ``batch`` samples (random
        inputs of several scales, checked once per batch size)? A property of torch's BLAS on
        this CPU (docs/development.md, "Reproducibility"), reported by the bench and the tests;
        the rollout does not depend on it. False without the library.

        Args:
            batch: samples per call (at least 1).
            trials: random input sets to compare.

        Returns:
            True where torch's BLAS rounds as the fma chain does.
        """
        if batch not in self._checked:
            ok = library() is not None and batch >= 1
            for x in self._trial_inputs(batch, trials) if ok else []:
                if not np.array_equal(self(x), self.torch_forward(x)):
                    ok = False
                    break
            self._checked[batch] = ok
        return self._checked[batch]
