"""Human lateral-deviation model d*(sigma) ~ N(mu(sigma), var(sigma)) and the CL likelihood.

Paper sec. 4.4: the human lateral deviation over the recorded laps is modelled as a Gaussian
process over the arc length sigma; the closed-loop imitation score of a policy is the mean
Gaussian density of its own d_t at its sigma_t.

Fit (robust, < 1 s for 10 laps; docs/metrics.md):

1. Bin all laps' samples by sigma (``bin_width`` m, at most ``max_bins`` bins) and take the mean
   of d per bin.
2. Mean: a scikit-learn ``GaussianProcessRegressor`` with ``ConstantKernel * RBF + WhiteKernel``
   on the bin means (``normalize_y``, hyper-parameters by maximum marginal likelihood);
   ``mu(sigma)`` is its posterior mean.
3. Variance (heteroscedastic): the squared residuals ``(d - mu(sigma))^2`` of every sample are
   averaged per bin, and a second GP of the same form is fitted to those bin averages;
   ``var(sigma)`` is its posterior mean, floored at ``var_floor_ratio`` x the overall mean
   squared residual (and at ``1e-8`` m^2) so that the density stays finite.

``var`` is therefore the mean squared deviation of the laps from ``mu`` at ``sigma`` (no
lap-count correction), so a driver whose laps scatter with standard deviation ``s`` around its
profile scores ``1 / (2 s sqrt(pi))`` on its own laps (1.227 1/m for s = 0.23 m).
Outside the sigma range of the laps the model is evaluated at the nearest end (clamped).
"""

from __future__ import annotations

import hashlib
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory

__all__ = ["HumanLateralModel", "gaussian_density"]


def gaussian_density(x: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Normal density ``exp(-(x-mean)^2 / (2 var)) / sqrt(2 pi var)`` elementwise.

    Args:
        x: values.
        mean: means (broadcast with ``x``).
        var: variances > 0.

    Returns:
        The densities.
    """
    x, mean, var = (np.asarray(a, dtype=float) for a in (x, mean, var))
    return np.exp(-0.5 * (x - mean) ** 2 / var) / np.sqrt(2.0 * np.pi * var)


def _as_trajectories(trajs: Any, what: str) -> list:
    if hasattr(trajs, "sigma") and hasattr(trajs, "d"):
        return [trajs]
    if (
        isinstance(trajs, Sequence)
        and len(trajs) > 0
        and all(hasattr(t, "sigma") and hasattr(t, "d") for t in trajs)
    ):
        return list(trajs)
    raise ValueError(
        f"{what} must be a Trajectory or a non-empty list of Trajectory (objects with .sigma "
        f"and .d arrays), got {type(trajs).__name__}"
    )


def _sigma_d(trajs: list, what: str) -> tuple[np.ndarray, np.ndarray]:
    sig = np.concatenate([np.asarray(t.sigma, dtype=float).reshape(-1) for t in trajs])
    d = np.concatenate([np.asarray(t.d, dtype=float).reshape(-1) for t in trajs])
    if sig.shape != d.shape:
        raise ValueError(f"{what}: sigma and d have different lengths ({sig.size} vs {d.size})")
    return sig, d


def _fit_gp(x: np.ndarray, y: np.ndarray, length_scale: float, bounds: tuple[float, float]):
    """GP with ``C * RBF + White`` on normalised targets, hyper-parameters by max. likelihood."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    length_scale = float(np.clip(length_scale, *bounds))
    kernel = ConstantKernel(1.0, (1e-4, 1e3)) * RBF(length_scale, bounds) + WhiteKernel(
        0.1, (1e-6, 1e1)
    )
    gp = GaussianProcessRegressor(
        kernel=kernel, normalize_y=True, n_restarts_optimizer=0, random_state=0
    )
    with warnings.catch_warnings():
        # a hyper-parameter at its bound (e.g. a constant variance) is an expected outcome
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp.fit(x.reshape(-1, 1), y)
    return gp


class HumanLateralModel:
    """Gaussian-process model of the human lateral deviation over arc length (paper sec. 4.4).

    Args:
        laps: the human laps (``mpcil.core.trajectory.Trajectory``, or any objects with ``sigma`` and
            ``d`` arrays in metres).
        bin_width: sigma bin width (m) of the data the GPs are fitted on.
        max_bins: upper bound on the number of bins (the bin width grows for long data).
        mean_length_scale: initial RBF length scale (m) of the mean GP (bounded below by
            the bin width).
        var_length_scale: initial RBF length scale (m) of the variance GP.
        min_var_length_scale: lower bound (m) of the variance GP's length scale. The spread of
            10 laps at one sigma is itself noisy (relative std ~ 50 %) and correlated along the
            road, so without this bound the variance GP follows that sampling noise; 50 m keeps
            it to changes over the length of a curve.
        var_floor_ratio: lower bound of ``var`` as a fraction of the overall mean squared
            residual.
    """

    #: :meth:`shared`'s fits in this process, newest last, at most ``_SHARED_SIZE``.
    _shared: ClassVar[OrderedDict[str, "HumanLateralModel"]] = OrderedDict()
    _SHARED_SIZE: ClassVar[int] = 8

    def __init__(
        self,
        laps: Sequence[Trajectory],
        bin_width: float = 5.0,
        max_bins: int = 400,
        mean_length_scale: float = 20.0,
        var_length_scale: float = 100.0,
        min_var_length_scale: float = 50.0,
        var_floor_ratio: float = 0.05,
    ) -> None:
        laps = _as_trajectories(laps, "laps")
        sigma, d = _sigma_d(laps, "laps")
        ok = np.isfinite(sigma) & np.isfinite(d)
        if not ok.all():
            raise ValueError(
                f"laps contain {int((~ok).sum())} non-finite sigma/d samples; the human model "
                "needs finite data"
            )
        if bin_width <= 0 or max_bins < 3:
            raise ValueError(
                f"bin_width must be > 0 and max_bins >= 3, got {bin_width}, {max_bins}"
            )
        lo, hi = float(sigma.min()), float(sigma.max())
        if not hi > lo:
            raise ValueError("laps must cover a range of sigma (all samples are at one sigma)")
        n_bins = int(min(max_bins, max(3, np.ceil((hi - lo) / bin_width))))
        edges = np.linspace(lo, hi, n_bins + 1)
        idx = np.clip(np.searchsorted(edges, sigma, side="right") - 1, 0, n_bins - 1)
        counts = np.bincount(idx, minlength=n_bins)
        used = counts > 0
        centres = np.bincount(idx, weights=sigma, minlength=n_bins)[used] / counts[used]
        d_bin = np.bincount(idx, weights=d, minlength=n_bins)[used] / counts[used]
        if centres.size < 3:
            raise ValueError("laps must cover at least 3 sigma bins; lower bin_width")

        self.sigma_range = (lo, hi)
        self.bin_width = (hi - lo) / n_bins
        self.n_laps = len(laps)
        self.n_samples = int(d.size)
        self._mean_gp = _fit_gp(
            centres, d_bin, mean_length_scale, (self.bin_width, 10.0 * (hi - lo))
        )
        resid2 = (d - self._predict(self._mean_gp, sigma)) ** 2
        r2_bin = np.bincount(idx, weights=resid2, minlength=n_bins)[used] / counts[used]
        self._var_gp = _fit_gp(
            centres,
            r2_bin,
            var_length_scale,
            (
                max(2.0 * self.bin_width, min_var_length_scale),
                max(10.0 * (hi - lo), 2.0 * min_var_length_scale),
            ),
        )
        self.var_floor = max(1e-8, var_floor_ratio * float(resid2.mean()))
        self.residual_std = float(np.sqrt(resid2.mean()))

    @classmethod
    def shared(cls, laps: Sequence[Trajectory], **options: Any) -> "HumanLateralModel":
        """The model of ``laps``, fitted once per process and reused (same laps, same options).

        The fit is deterministic and the model is never changed after it, so a run that reuses
        another run's fit (a sweep's jobs in one launcher worker share the demonstrations of
        their ``demos.seed``) scores exactly what a fresh fit would. The key is a digest of every
        sample's sigma and d and of the options; the last ``_SHARED_SIZE`` fits are kept.

        Args:
            laps: as for the constructor.
            **options: the constructor's keyword arguments.

        Returns:
            The fitted model (the same object for equal laps and options).
        """
        sigma, d = _sigma_d(_as_trajectories(laps, "laps"), "laps")
        digest = hashlib.sha256()
        for part in (sigma, d):
            digest.update(np.ascontiguousarray(part, dtype=float).tobytes())
            digest.update(b"|")
        digest.update(repr(sorted(options.items())).encode())
        key = digest.hexdigest()
        model = cls._shared.get(key)
        if model is None:
            model = cls(laps, **options)
            cls._shared[key] = model
            while len(cls._shared) > cls._SHARED_SIZE:
                cls._shared.popitem(last=False)
        else:
            cls._shared.move_to_end(key)
        return model

    @staticmethod
    def _predict(gp: Any, sigma: np.ndarray) -> np.ndarray:
        return gp.predict(np.asarray(sigma, dtype=float).reshape(-1, 1)).reshape(-1)

    def _clamp(self, sigma: np.ndarray) -> np.ndarray:
        s = np.asarray(sigma, dtype=float)
        if not np.all(np.isfinite(s)):
            raise ValueError("sigma must be finite")
        return np.clip(s, *self.sigma_range)

    def mean(self, sigma: np.ndarray) -> np.ndarray:
        """Posterior mean mu(sigma) of the human d (m), same shape as ``sigma``.

        Args:
            sigma: arc lengths (m), clamped to the laps' range.

        Returns:
            The mean d (m).
        """
        s = self._clamp(sigma)
        return self._predict(self._mean_gp, s.reshape(-1)).reshape(s.shape)

    def var(self, sigma: np.ndarray) -> np.ndarray:
        """Lap-to-lap variance Var(sigma) of the human d (m^2), same shape as ``sigma``.

        Args:
            sigma: arc lengths (m), clamped to the laps' range.

        Returns:
            The variance (m^2), at least ``var_floor``.
        """
        s = self._clamp(sigma)
        v = self._predict(self._var_gp, s.reshape(-1)).reshape(s.shape)
        return np.maximum(v, self.var_floor)

    def density(self, sigma: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Gaussian density (1/m) of ``d`` under N(mu(sigma), Var(sigma)), elementwise.

        Non-finite ``d`` (a diverged rollout) has density 0.

        Args:
            sigma: arc lengths (m).
            d: lateral deviations (m), same shape.

        Returns:
            The densities (1/m).

        Raises:
            ValueError: shapes that differ.
        """
        s = np.asarray(sigma, dtype=float)
        dd = np.asarray(d, dtype=float)
        if s.shape != dd.shape:
            raise ValueError(f"sigma and d must have the same shape, got {s.shape} and {dd.shape}")
        out = np.zeros(s.shape)
        ok = np.isfinite(s) & np.isfinite(dd)
        if ok.any():
            out[ok] = gaussian_density(dd[ok], self.mean(s[ok]), self.var(s[ok]))
        return out

    def cl_likelihood(self, traj: Trajectory | Sequence[Trajectory]) -> float:
        """Mean density of the trajectory's d_t at its sigma_t (paper sec. 4.4), in 1/m.

        ``traj`` is one Trajectory or a list of them (their samples are pooled).

        Args:
            traj: a :class:`mpcil.core.trajectory.Trajectory` or a list of them.

        Returns:
            The CL likelihood (1/m).

        Raises:
            ValueError: no samples.
        """
        trajs = _as_trajectories(traj, "traj")
        sigma, d = _sigma_d(trajs, "traj")
        if sigma.size == 0:
            raise ValueError("traj has no samples")
        return float(self.density(sigma, d).mean())

    def __repr__(self) -> str:
        lo, hi = self.sigma_range
        return (
            f"HumanLateralModel(n_laps={self.n_laps}, sigma=[{lo:.1f}, {hi:.1f}] m, "
            f"bin_width={self.bin_width:.2f} m, residual_std={self.residual_std:.3f} m)"
        )
