"""The feature vector chi of the NN and NN-MPC policies (paper sec. 4.5).

    chi_t = (d_t, phi_t, kappa(sigma_t), kappa(sigma_t + 5), ..., kappa(sigma_t + 30))

9 features computed from the canonical state ``s`` (``mpcil.core.model.state_names``: sigma is
column 2, d column 3, phi column 4) with the track's differentiable ``Track.kappa_torch``, so
that state cloning can backpropagate through chi into the state. Each feature is divided by a
fixed scale (below) so that the network sees numbers of order one on the paper's road.
"""

from __future__ import annotations

import numpy as np
import torch

from mpcil.core.track import Track

LOOKAHEAD_M: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
"""Arc-length offsets (m) at which the curvature is sampled ahead of the car."""

D_SCALE: float = 1.75
"""Scale of d (m): half the paper's 3.5 m lane."""

PHI_SCALE: float = 0.05
"""Scale of phi (rad): about 3 degrees, a large heading error when lane keeping."""

KAPPA_SCALE: float = 1.0 / 300.0
"""Scale of kappa (1/m): a 300 m radius, slightly tighter than the paper road's tightest curve."""

FEATURE_NAMES: tuple[str, ...] = ("d", "phi") + tuple(f"kappa_{int(o)}" for o in LOOKAHEAD_M)
N_FEATURES: int = len(FEATURE_NAMES)

SIGMA, D, PHI = 2, 3, 4  # columns of the canonical state


def feature_scales(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The fixed divisors of the 9 features, in ``FEATURE_NAMES`` order (paper sec. 4.5).

    Args:
        dtype: the tensor's dtype.

    Returns:
        ``(D_SCALE, PHI_SCALE, KAPPA_SCALE x 7)`` as a (9,) tensor (m, rad, 1/m).
    """
    return torch.tensor([D_SCALE, PHI_SCALE] + [KAPPA_SCALE] * len(LOOKAHEAD_M), dtype=dtype)


class _Constants:
    """Tensors reused at every call for one (track, dtype, device): rollouts call ``features``
    once per time step, so building them each time would dominate the cost."""

    def __init__(self, track: Track, dtype: torch.dtype, device: torch.device) -> None:
        with torch.inference_mode(False):  # usable by autograd even if first built in a rollout
            self._build(track, dtype, device)

    def _build(self, track: Track, dtype: torch.dtype, device: torch.device) -> None:
        self.track = track
        self.offsets = torch.as_tensor(LOOKAHEAD_M, dtype=dtype, device=device)
        self.inv_scales = 1.0 / feature_scales(dtype).to(device)
        # Track.kappa_torch's tensors, built once: kappa = sum_j jump_j relu(sigma - knot_j)
        self.knots = torch.as_tensor(track.knots_sigma, dtype=dtype, device=device)
        self.jumps = torch.as_tensor(track._jumps, dtype=dtype, device=device)
        self._arrays: tuple[np.ndarray, ...] | None = None

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``offsets, knots, jumps, inv_scales`` as numpy arrays (CPU tensors only)."""
        if self._arrays is None:
            self._arrays = tuple(
                t.numpy() for t in (self.offsets, self.knots, self.jumps, self.inv_scales)
            )
        return self._arrays


_CACHE: dict[tuple[int, torch.dtype, torch.device], _Constants] = {}


def _constants(track: Track, s: torch.Tensor) -> _Constants:
    key = (id(track), s.dtype, s.device)
    c = _CACHE.get(key)
    if c is None or c.track is not track:
        if len(_CACHE) > 64:
            _CACHE.clear()
        c = _CACHE[key] = _Constants(track, s.dtype, s.device)
    return c


def features(s: torch.Tensor, track: Track, normalise: bool = True) -> torch.Tensor:
    """The feature vector chi of states ``s`` (paper sec. 4.5), differentiable in ``s``.

    ``chi = (d, phi, kappa(sigma), kappa(sigma + 5), ..., kappa(sigma + 30))``, each divided by
    its scale unless ``normalise`` is False (then in m, rad and 1/m).

    Args:
        s: canonical states (B, nx) with nx >= 5 (columns beta, yaw_rate, sigma, d, phi[, delta]).
        track: the road whose curvature is looked ahead.
        normalise: divide by :func:`feature_scales`.

    Returns:
        chi (B, 9), the dtype and device of ``s``.

    Raises:
        ValueError: ``s`` is not (B, nx >= 5).
    """
    if s.dim() != 2 or s.shape[1] < 5:
        raise ValueError(
            f"features need states of shape (B, nx>=5) with columns "
            f"(beta, yaw_rate, sigma, d, phi[, delta]), got {tuple(s.shape)}"
        )
    c = _constants(track, s)
    # Track.kappa_torch with the cached knots (the same operations)
    sigma = s[:, SIGMA : SIGMA + 1] + c.offsets  # (B, 7)
    kappa = (torch.relu(sigma.unsqueeze(-1) - c.knots) * c.jumps).sum(-1)
    chi = torch.cat([s[:, D : PHI + 1], kappa], dim=1)
    return chi * c.inv_scales if normalise else chi


def features_numpy(s: np.ndarray, track: Track) -> np.ndarray:
    """:func:`features` (normalised) of float64 states ``s`` as a numpy array, the same numbers
    bit for bit and a few times faster on a small batch (a rollout's step).

    The element-wise operations are the same IEEE operations in numpy, in the same order; the
    sum over the knots, whose order of additions is torch's own, is done by torch on the same
    contiguous (B, 7, n_knots) array.

    Args:
        s: canonical states (B, nx >= 5), float64.
        track: the road.

    Returns:
        chi (B, 9), float64.

    Raises:
        ValueError: ``s`` is not (B, nx >= 5).
    """
    if s.ndim != 2 or s.shape[1] < 5:
        raise ValueError(
            f"features need states of shape (B, nx>=5) with columns "
            f"(beta, yaw_rate, sigma, d, phi[, delta]), got {tuple(s.shape)}"
        )
    offsets, knots, jumps, inv_scales = _constants(track, torch.from_numpy(s[:1])).arrays()
    sigma = s[:, SIGMA : SIGMA + 1] + offsets  # (B, 7)
    terms = np.maximum(sigma[:, :, None] - knots, 0.0) * jumps  # relu: no -0.0 reaches it
    chi = np.empty((s.shape[0], N_FEATURES))
    chi[:, :2] = s[:, D : PHI + 1]
    chi[:, 2:] = torch.from_numpy(terms).sum(-1).numpy()
    return chi * inv_scales
