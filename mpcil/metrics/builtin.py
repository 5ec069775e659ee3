"""mpcil's built-in metrics: the columns of the paper's Table 1 (paper sec. 4.4).

Each metric pools all rollouts of the context (one lap for a policy, the recorded laps for the
Human row). Definitions, units and filters: docs/metrics.md.
"""

from __future__ import annotations

import numpy as np

from mpcil.metrics.context import MetricContext
from mpcil.metrics.registry import register
from mpcil.metrics.signals import lateral_jerk_signal, steering_reversals

# Settings of the paper's metrics (sec. 4.4) and of mpcil's jerk definition (docs/metrics.md).
SRR_GAP_DEG = 5.0
SRR_CUTOFF_HZ = 0.6
JERK_CUTOFF_HZ = 0.5
JERK_ORDER = 4


def _mean_std(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=float)
    return {"mean": float(np.mean(x)), "std": float(np.std(x))}


@register("ol_error")
def ol_error(ctx: MetricContext) -> dict[str, float]:
    """Open-loop error: mean and std of |pi(s*_t) - a*_t| on the validation batch (rad or rad/s).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        ``{"mean", "std"}``; NaN for both without an OL batch (paper sec. 4.4).

    Raises:
        ValueError: an empty OL batch.
    """
    if ctx.ol is None:
        return {"mean": float("nan"), "std": float("nan")}
    pred, target = ctx.ol
    if pred.size == 0:
        raise ValueError("the open-loop batch is empty")
    return _mean_std(np.abs(pred - target))


@register("cl_likelihood")
def cl_likelihood(ctx: MetricContext) -> float:
    """Closed-loop likelihood: mean Gaussian density of the rollouts' d under the human GP (1/m).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        The mean density (1/m) of the rollouts' d under the human GP (paper sec. 4.4).
    """
    return ctx.human_model.cl_likelihood(ctx.rollouts)


@register("off_road")
def off_road(ctx: MetricContext) -> float:
    """Off-road: number of closed-loop steps with |d| > w/2 (non-finite d counts as off road).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        The count of steps off the lane, summed over the rollouts.
    """
    count = 0
    for traj in ctx.rollouts:
        d = np.asarray(traj.d, dtype=float)
        count += int(np.sum(~(np.abs(d) <= traj.lane_width / 2.0)))
    return float(count)


@register("lateral_jerk")
def lateral_jerk(ctx: MetricContext) -> dict[str, float]:
    """Lateral jerk: mean and std of |d a_y/dt|, a_y low-passed 4th-order 0.5 Hz fwd-bwd (m/s^3).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        ``{"mean", "std"}`` of ``|j_y|`` pooled over the rollouts (m/s^3, paper sec. 4.4;
        the filter is mpcil's, docs/metrics.md).
    """
    jerks = [
        np.abs(lateral_jerk_signal(t.a_y, t.dt, JERK_CUTOFF_HZ, JERK_ORDER)) for t in ctx.rollouts
    ]
    return _mean_std(np.concatenate(jerks))


@register("lateral_deviation")
def lateral_deviation(ctx: MetricContext) -> dict[str, float]:
    """Lateral deviation: mean and std of d over the rollouts (m).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        ``{"mean", "std"}`` of d pooled over the rollouts (m).
    """
    return _mean_std(np.concatenate([np.asarray(t.d, dtype=float) for t in ctx.rollouts]))


@register("srr")
def srr(ctx: MetricContext) -> float:
    """Steering reversal rate: wheel reversals > 5 deg per minute, 0.6 Hz filter (1/min).

    Args:
        ctx: the rollouts, demonstrations and OL batch (:class:`MetricContext`).

    Returns:
        Reversals of all rollouts over their total duration, per minute (paper sec. 4.4).
    """
    reversals = 0
    duration = 0.0
    for t in ctx.rollouts:
        reversals += steering_reversals(t.wheel_angle, t.dt, SRR_GAP_DEG, SRR_CUTOFF_HZ)
        duration += (len(t) - 1) * t.dt
    return 60.0 * reversals / duration
