"""Time to lane crossing (TLC) of closed-loop rollouts: an example mpcil metric plugin.

Registered through the entry point ``ttlc = "mpcil_ttlc:ttlc"`` in the group
``mpcil.metrics`` (see this package's pyproject.toml and mpcil's docs/plugins.md).
First-order TLC (Godthelp et al. 1984; van Winsum et al. 2000): the time until the vehicle's
edge reaches a lane line at the current lateral velocity.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ttlc", "time_to_lane_crossing", "VEHICLE_HALF_WIDTH", "TLC_MAX"]

VEHICLE_HALF_WIDTH = 0.9  # m, half of a 1.8 m wide passenger car
TLC_MAX = 20.0  # s, TLC values are capped here (no crossing in sight)


def time_to_lane_crossing(
    d: np.ndarray,
    dt: float,
    lane_width: float,
    half_width: float = VEHICLE_HALF_WIDTH,
    tlc_max: float = TLC_MAX,
) -> np.ndarray:
    """First-order TLC (s) at every sample of the lateral deviation ``d`` (m, left positive).

    ``d_dot`` is the central-difference derivative of ``d``; the distance from the vehicle
    edge to the line it moves towards is divided by ``|d_dot|``; 0 once the edge is over the
    line, ``tlc_max`` when not moving laterally, and never more than ``tlc_max``.
    """
    d = np.asarray(d, dtype=float).reshape(-1)
    if d.size < 2:
        raise ValueError(f"TLC needs at least 2 samples of d, got {d.size}")
    if not np.all(np.isfinite(d)):
        raise ValueError("TLC needs a finite lateral deviation d (the rollout diverged)")
    if dt <= 0 or lane_width <= 0 or half_width < 0 or tlc_max <= 0:
        raise ValueError(
            f"need dt > 0, lane_width > 0, half_width >= 0 and tlc_max > 0; got dt={dt}, "
            f"lane_width={lane_width}, half_width={half_width}, tlc_max={tlc_max}"
        )
    d_dot = np.gradient(d, dt)
    half_lane = lane_width / 2.0
    left_gap = half_lane - half_width - d  # vehicle's left edge to the left line
    right_gap = half_lane - half_width + d  # vehicle's right edge to the right line
    gap = np.where(d_dot > 0, left_gap, right_gap)
    speed = np.abs(d_dot)
    with np.errstate(divide="ignore", invalid="ignore"):
        tlc = np.where(speed > 0, gap / speed, np.inf)
    tlc = np.where((left_gap <= 0) | (right_gap <= 0), 0.0, tlc)
    return np.minimum(tlc, tlc_max)


def ttlc(ctx) -> dict[str, float]:
    """Time to lane crossing: minimum and 5th percentile of first-order TLC over the rollouts (s)."""
    values = np.concatenate(
        [time_to_lane_crossing(traj.d, traj.dt, traj.lane_width) for traj in ctx.rollouts]
    )
    return {"min": float(values.min()), "p5": float(np.percentile(values, 5))}
