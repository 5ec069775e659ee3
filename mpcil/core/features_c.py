"""The NN-MPC and NN policies' features chi evaluated in C: the closed loop's path of record.

A recorded closed-loop rollout (:func:`mpcil.sim.rollout.numpy_step`) computes chi
(:mod:`mpcil.core.features`, paper sec. 4.5) once per time step on a small batch: in numpy that is
about ten array operations and one torch sum, some 15 us at batch 10. :class:`CompiledFeatures`
computes it in one call of ``mpcil/native/csrc/features.c``, IEEE operations in a fixed order (torch's
operations in torch's order, the sum over the curvature knots in the order of torch's CPU sum
kernel for a row of doubles), so its bits do not depend on the CPU. Wherever the library
builds the rollout uses it; :func:`mpcil.core.features.features_numpy` is the fallback without a C
compiler or with ``MPCIL_CASADI_C=0``. :meth:`CompiledFeatures.agrees_with_torch` checks the
build against torch to rounding; :meth:`CompiledFeatures.matches_torch` reports whether the
two are also equal bit for bit (they are on the AMD and Intel hosts measured).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np
import torch

from mpcil.core.features import LOOKAHEAD_M, N_FEATURES, _constants, features
from mpcil.core.track import Track
from mpcil.native.lazy_library import ShippedLibrary

CFLAGS = (
    "-O2",
    "-fPIC",
    "-shared",
    "-std=c99",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-Wall",
    "-Wextra",
)
"""No contraction and no reassociation: each operation rounds as torch's does, on any CPU."""

AGREEMENT_TOL = 1e-12
"""How far chi (and its VJP) may be from torch's, relative to the largest magnitude, in
:meth:`CompiledFeatures.agrees_with_torch`: a check of the build, not of the bits."""

MAX_OFFSETS = 16
"""``MPCIL_FEATURES_MAX_OFFSETS`` of ``mpcil/native/csrc/features.h``."""
MAX_KNOTS = 255
"""``MPCIL_FEATURES_MAX_KNOTS``: the C sum is torch's for rows of fewer than 256 values."""


class FeatureSpec(ctypes.Structure):
    """``mpcil_features`` of ``mpcil/native/csrc/features.h``: sizes and the road's tables."""

    _fields_ = [
        ("nx", ctypes.c_int),
        ("n_offsets", ctypes.c_int),
        ("n_knots", ctypes.c_int),
        ("offsets", ctypes.c_void_p),
        ("knots", ctypes.c_void_p),
        ("jumps", ctypes.c_void_p),
        ("inv_scale", ctypes.c_void_p),
    ]


C_LIBRARY = ShippedLibrary(
    stem="features",
    spec=FeatureSpec,
    layout_symbol="mpcil_features_layout",
    functions={
        "mpcil_features_eval": (
            ctypes.c_int,
            [ctypes.c_void_p, ctypes.c_int] + [ctypes.c_void_p] * 3,
        ),
        "mpcil_features_vjp": (
            ctypes.c_int,
            [ctypes.c_void_p, ctypes.c_int] + [ctypes.c_void_p] * 4,
        ),
    },
    cflags=CFLAGS,
    what="the features",
    fallback="numpy computes the features (equal to rounding)",
    per_cpu=False,
)
"""``mpcil/native/csrc/features.c``: build (``C_LIBRARY.build``), load (``C_LIBRARY.open``)."""
library = C_LIBRARY.library
"""The loaded library, built on first use; None without a compiler or with
``MPCIL_CASADI_C=0``."""


class CompiledFeatures:
    """chi (B, 9) of float64 states (B, nx) on ``track``, normalised, as numpy arrays: the
    numbers of :func:`mpcil.core.features.features` (checked by :meth:`agrees_with_torch`).

    Args:
        track: the road (its curvature knots; at most :data:`MAX_KNOTS`).
        nx: columns of a state (5 or 6).

    Raises:
        ValueError: too many knots or offsets for the C code, or ``nx < 5``.
    """

    def __init__(self, track: Track, nx: int) -> None:
        c = _constants(track, torch.zeros(1, nx, dtype=torch.float64))
        offsets, knots, jumps, inv_scales = (np.ascontiguousarray(a) for a in c.arrays())
        if nx < 5 or len(knots) > MAX_KNOTS or len(LOOKAHEAD_M) > MAX_OFFSETS:
            raise ValueError(
                f"CompiledFeatures takes nx >= 5, at most {MAX_KNOTS} knots and "
                f"{MAX_OFFSETS} offsets; got nx={nx}, {len(knots)}, {len(LOOKAHEAD_M)}"
            )
        self.track, self.nx = track, int(nx)
        self._tables = (offsets, knots, jumps, inv_scales)  # alive while spec holds addresses
        self.spec = FeatureSpec()
        self.spec.nx, self.spec.n_offsets, self.spec.n_knots = nx, len(offsets), len(knots)
        self.spec.offsets, self.spec.knots = offsets.ctypes.data, knots.ctypes.data
        self.spec.jumps, self.spec.inv_scale = jumps.ctypes.data, inv_scales.ctypes.data
        self._terms = np.empty(len(knots) + len(offsets) + 1)
        self._checked: dict[int, bool] = {}
        self._agrees: dict[int, bool] = {}
        self._bufs: dict[int, tuple[np.ndarray, np.ndarray, tuple[int, ...]]] = {}

    def _buffers(self, batch: int) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """Input and output arrays for ``batch`` samples and the call's arguments, built once
        per batch size (reading an array's address from Python costs microseconds)."""
        bufs = self._bufs.get(batch)
        if bufs is None:
            s, chi = np.zeros((batch, self.nx)), np.zeros((batch, N_FEATURES))
            bufs = self._bufs[batch] = (s, chi, self._eval_args(s, chi))
        return bufs

    def _eval_args(self, s: np.ndarray, chi: np.ndarray) -> tuple[int, ...]:
        """``mpcil_features_eval``'s arguments for the arrays ``s`` (B, nx) and ``chi`` (B, 9)."""
        return (
            ctypes.addressof(self.spec),
            s.shape[0],
            s.ctypes.data,
            chi.ctypes.data,
            self._terms.ctypes.data,
        )

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """chi of ``s`` (B, nx) float64; requires :func:`library`.
        The result is a buffer reused by the next call with the same batch size."""
        lib = library()
        if s.ndim != 2 or s.shape[1] != self.nx:
            raise ValueError(
                f"CompiledFeatures input must have shape (B, {self.nx}), got {s.shape}"
            )
        s_buf, chi, args = self._buffers(s.shape[0])
        np.copyto(s_buf, s)
        if lib.mpcil_features_eval(*args) != 0:
            raise RuntimeError("mpcil_features_eval failed")
        return chi

    def prepared(self, batch: int, out: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """chi for a loop that computes it on ``batch`` states many times, written straight
        into ``out`` (for example the input buffer of :meth:`mpcil.policies.mlp_c.CompiledMLP.prepared`):
        the same numbers as calling this object, without its per-call checks.

        Args:
            batch: states per call.
            out: C-contiguous float64 (batch, 9) array that receives chi at every call.

        Returns:
            ``run(s)`` for float64 states ``s`` (batch, nx); it returns ``out``.

        Raises:
            ValueError: ``out`` of another shape, type or layout.
            RuntimeError: no library.
        """
        lib = library()
        if lib is None:
            raise RuntimeError("CompiledFeatures.prepared needs the compiled library")
        if (
            out.shape != (batch, N_FEATURES)
            or out.dtype != np.float64
            or not out.flags.c_contiguous
        ):
            raise ValueError(f"out must be a C-contiguous float64 ({batch}, {N_FEATURES}) array")
        s_buf = np.zeros((batch, self.nx))
        args = self._eval_args(s_buf, out)
        evaluate, copyto = lib.mpcil_features_eval, np.copyto

        def run(s: np.ndarray) -> np.ndarray:
            copyto(s_buf, s)
            if evaluate(*args) != 0:
                raise RuntimeError("mpcil_features_eval failed")
            return out

        return run

    def vjp(self, s: np.ndarray, g_chi: np.ndarray) -> np.ndarray:
        """Vector-Jacobian product of the features, in C: ``d/d(sigma, d, phi) sum(g_chi * chi(s))``.

        As torch's autograd computes it through :func:`mpcil.core.features.features` (checked by
        :meth:`vjp_agrees_with_torch`); the other columns of ``s`` get no gradient from chi. Autograd
        returns each column plus ``+0.0`` (it sums the zero-filled gradients of the two slices of
        ``s``, which turns a ``-0.0`` into ``0.0``); this is the value before that sum.

        Args:
            s: states (B, nx), float64.
            g_chi: cotangents of chi (B, 9), float64.

        Returns:
            The gradient (B, 3) with respect to ``(sigma, d, phi)``.

        Raises:
            ValueError: wrong shapes.
            RuntimeError: the C call failed.
        """
        lib = library()
        if s.ndim != 2 or s.shape[1] != self.nx or g_chi.shape != (s.shape[0], N_FEATURES):
            raise ValueError(
                f"CompiledFeatures.vjp takes s (B, {self.nx}) and g_chi (B, {N_FEATURES}), "
                f"got {s.shape} and {g_chi.shape}"
            )
        s = np.ascontiguousarray(s, dtype=np.float64)
        g_chi = np.ascontiguousarray(g_chi, dtype=np.float64)
        out = np.empty((s.shape[0], 3))
        rc = lib.mpcil_features_vjp(
            ctypes.addressof(self.spec),
            s.shape[0],
            s.ctypes.data,
            g_chi.ctypes.data,
            out.ctypes.data,
            self._terms.ctypes.data,
        )
        if rc != 0:
            raise RuntimeError("mpcil_features_vjp failed")
        return out

    def torch_vjp(self, s: np.ndarray, g_chi: np.ndarray) -> np.ndarray:
        """The same by torch's autograd (the reference of :meth:`vjp_agrees_with_torch`).

        Args:
            s: states (B, nx), float64.
            g_chi: cotangents of chi (B, 9), float64.

        Returns:
            The gradient (B, 3) with respect to ``(sigma, d, phi)``.
        """
        st = torch.from_numpy(np.ascontiguousarray(s, dtype=np.float64)).requires_grad_(True)
        with torch.enable_grad():
            chi = features(st, self.track)
            (g,) = torch.autograd.grad(chi, st, torch.from_numpy(g_chi))
        return g.numpy()[:, 2:5]

    def _vjp_trials(self, batch: int, trials: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Random states and cotangents for the VJP's comparisons with torch (fixed seed)."""
        rng = np.random.default_rng(11)
        knots = np.asarray(self.track.knots_sigma, dtype=float)
        out = []
        for i in range(trials):
            s = rng.normal(size=(batch, self.nx))
            s[:, 2] = rng.uniform(knots[0] - 40.0, knots[-1] + 10.0, batch)
            s[: batch // 4, 2] = rng.choice(knots, batch // 4)  # on a knot: relu'(0) = 0
            g = rng.normal(size=(batch, N_FEATURES)) * 10.0 ** (i - 1)
            g[: batch // 8] *= -0.0  # signed zeros in the cotangent
            out.append((s, g))
        return out

    def vjp_agrees_with_torch(self, batch: int = 1000, trials: int = 3) -> bool:
        """Does :meth:`vjp` equal :meth:`torch_vjp` to rounding (within :data:`AGREEMENT_TOL`
        of the largest magnitude; random states and cotangents, checked once)?

        Args:
            batch: states per trial.
            trials: random sets to compare.

        Returns:
            True where the C VJP may stand in for autograd's; False without the library.
        """
        if not hasattr(self, "_vjp_agrees"):
            ok = library() is not None
            for s, g in self._vjp_trials(batch, trials) if ok else []:
                got, want = self.vjp(s, g), self.torch_vjp(s, g)
                scale = max(float(np.abs(want).max()), np.finfo(float).tiny)
                if not np.abs(got - want).max() <= AGREEMENT_TOL * scale:
                    ok = False
                    break
            self._vjp_agrees = ok
        return self._vjp_agrees

    def vjp_matches_torch(self, batch: int = 1000, trials: int = 3) -> bool:
        """Is :meth:`vjp` bit-identical to :meth:`torch_vjp` (random states and cotangents,
        checked once)? Reported by the tests; the rollout does not depend on it.

        Args:
            batch: states per trial.
            trials: random sets to compare.

        Returns:
            True where autograd rounds as the C does; False without the library.
        """
        if not hasattr(self, "_vjp_checked"):
            ok = library() is not None
            for s, g in self._vjp_trials(batch, trials) if ok else []:
                got = self.vjp(s, g) + 0.0  # the slices' zeros, see vjp
                if not np.array_equal(got.view(np.int64), self.torch_vjp(s, g).view(np.int64)):
                    ok = False
                    break
            self._vjp_checked = ok
        return self._vjp_checked

    def _trial_states(self, batch: int, trials: int) -> list[np.ndarray]:
        """Random states along the whole road, before and after each knot (fixed seeds)."""
        rng = np.random.default_rng(batch)
        knots = np.asarray(self.track.knots_sigma, dtype=float)
        out = []
        for i in range(trials):
            s = rng.normal(size=(batch, self.nx)) * 10.0 ** (i - 2)
            s[:, 2] = rng.uniform(knots[0] - 40.0, knots[-1] + 10.0, batch)
            if i == 0:  # exactly on knots, and on knots minus an offset
                on = rng.choice(knots, batch) - rng.choice(np.asarray(LOOKAHEAD_M), batch)
                s[:, 2] = on
            out.append(s)
        return out

    def agrees_with_torch(self, batch: int, trials: int = 4) -> bool:
        """Does the C result equal :func:`mpcil.core.features.features` to rounding for batches of
        ``batch`` states (within :data:`AGREEMENT_TOL` of the largest magnitude, checked once
        per batch size)? A check of the build, not of the bits.

        Args:
            batch: states per call (at least 1).
            trials: random state sets to compare.

        Returns:
            True where the compiled features may stand in for torch's; False without the
            library.
        """
        if batch not in self._agrees:
            ok = library() is not None and batch >= 1
            for s in self._trial_states(batch, trials) if ok else []:
                want = features(torch.from_numpy(s), self.track).numpy()
                scale = max(float(np.abs(want).max()), np.finfo(float).tiny)
                if not np.abs(self(s) - want).max() <= AGREEMENT_TOL * scale:
                    ok = False
                    break
            self._agrees[batch] = ok
        return self._agrees[batch]

    def matches_torch(self, batch: int, trials: int = 4) -> bool:
        """Is the C result bit-identical to :func:`mpcil.core.features.features` for batches of
        ``batch`` states (random states along the whole road, before and after each knot,
        checked once per batch size)? Reported by the tests; the rollout does not depend on it.

        Args:
            batch: states per call (at least 1).
            trials: random state sets to compare.

        Returns:
            True where torch rounds as the C does; False without the library.
        """
        if batch not in self._checked:
            ok = library() is not None and batch >= 1
            for s in self._trial_states(batch, trials) if ok else []:
                want = features(torch.from_numpy(s), self.track).numpy()
                if not np.array_equal(self(s).view(np.int64), want.view(np.int64)):
                    ok = False
                    break
            self._checked[batch] = ok
        return self._checked[batch]
