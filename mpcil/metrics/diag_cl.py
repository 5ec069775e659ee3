"""Closed-loop diagnostics against the human (paper sec. 4.4): how the CL likelihood compares
with the human's own, and a human-likeness score that does not reward being more average.

The CL likelihood is a mean Gaussian density, so a car driving exactly on the human mean
profile ``mu(sigma)`` scores the peak ``1 / (s sqrt(2 pi))``, above the human's own laps'
``1 / (2 s sqrt(pi))`` (``s``: the lap-to-lap spread): a CL above the human's means "more
average", not "more human". These metrics make that visible:

- ``diag/cl_gap``: the rollouts' CL minus the CL of the human's own laps under the same model.
- ``diag/d_spread_ratio``: the RMS of the rollouts' ``d - mu(sigma)`` over the RMS of the human
  laps' ``d - mu(sigma)``: 1 = as spread as the human, 0 = exactly on the mean, < 1 too average,
  > 1 too erratic or offset.
- ``diag/d_wasserstein``: the 1-D Wasserstein distance (m) between the rollouts' d and the
  human laps' d, each pooled over sigma: 0 for the same distribution of lateral positions; a
  mean-profile driver is penalised for the missing spread.

Every closed loop has them (the Human row scores 0, 1 and 0: its rollouts are its laps). Samples
with non-finite d (a diverged rollout, counted by ``off_road``) are left out of the last two.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import wasserstein_distance

from mpcil.metrics.context import MetricContext
from mpcil.metrics.likelihood import HumanLateralModel
from mpcil.metrics.registry import register

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory

__all__ = ["residuals", "spread_ratio", "d_distance"]

NAN = float("nan")


def _pooled(trajs: Sequence[Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    sigma = np.concatenate([np.asarray(t.sigma, dtype=float).reshape(-1) for t in trajs])
    d = np.concatenate([np.asarray(t.d, dtype=float).reshape(-1) for t in trajs])
    ok = np.isfinite(sigma) & np.isfinite(d)
    return sigma[ok], d[ok]


def residuals(model: HumanLateralModel, trajs: Sequence[Trajectory]) -> np.ndarray:
    """``d_t - mu(sigma_t)`` of the finite samples of ``trajs`` under the human model.

    Args:
        model: the human lateral model (its mean profile ``mu(sigma)``, paper sec. 4.4).
        trajs: the laps, pooled.

    Returns:
        The residuals (m), one per finite sample.
    """
    sigma, d = _pooled(trajs)
    return d - model.mean(sigma) if d.size else d


def spread_ratio(
    model: HumanLateralModel, trajs: Sequence[Trajectory], laps: Sequence[Trajectory]
) -> float:
    """RMS of ``d - mu(sigma)`` of ``trajs`` over that of the human ``laps``.

    Args:
        model: the human lateral model.
        trajs: the laps judged (closed-loop rollouts).
        laps: the human's laps.

    Returns:
        The ratio: 1 as spread as the human, < 1 closer to the mean profile; NaN if either has no
        finite sample or the laps have no spread.
    """
    num, den = residuals(model, trajs), residuals(model, laps)
    if num.size == 0 or den.size == 0:
        return NAN
    den_rms = float(np.sqrt(np.mean(den**2)))
    return float(np.sqrt(np.mean(num**2))) / den_rms if den_rms > 0 else NAN


def d_distance(trajs: Sequence[Trajectory], laps: Sequence[Trajectory]) -> float:
    """1-D Wasserstein distance between the pooled finite d of ``trajs`` and of ``laps``.

    Args:
        trajs: the laps judged.
        laps: the human's laps.

    Returns:
        The distance (m); NaN if either has no finite sample.
    """
    _, d = _pooled(trajs)
    _, d_human = _pooled(laps)
    if d.size == 0 or d_human.size == 0:
        return NAN
    return float(wasserstein_distance(d, d_human))


@register("diag/cl_gap")
def cl_gap(ctx: MetricContext) -> float:
    """CL likelihood minus the human laps' own CL (1/m); > 0: more average than the human.

    Not a gain in human-likeness: the CL density peaks on the human mean (paper sec. 4.4).

    Args:
        ctx: the row's rollouts and demonstrations.

    Returns:
        The difference (1/m).
    """
    model = ctx.human_model
    return model.cl_likelihood(ctx.rollouts) - model.cl_likelihood(ctx.demos.laps)


@register("diag/d_spread_ratio")
def d_spread_ratio(ctx: MetricContext) -> float:
    """RMS of d about the human mean profile over the human's own: 1 as human, < 1 too average.

    See :func:`spread_ratio`.

    Args:
        ctx: the row's rollouts and demonstrations.

    Returns:
        1 as human, < 1 too average; NaN without finite samples.
    """
    return spread_ratio(ctx.human_model, ctx.rollouts, ctx.demos.laps)


@register("diag/d_wasserstein")
def d_wasserstein(ctx: MetricContext) -> float:
    """1-D Wasserstein distance (m) between the rollouts' d and the human laps' d, pooled.

    See :func:`d_distance`.

    Args:
        ctx: the row's rollouts and demonstrations.

    Returns:
        The distance (m).
    """
    return d_distance(ctx.rollouts, ctx.demos.laps)
