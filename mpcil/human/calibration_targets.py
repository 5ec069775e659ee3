"""The calibration targets of the synthetic human driver (docs/human.md, "Calibration"): the
paper's human row of Table 1 with mpcil's tolerances, the statistics of a driver's laps, the
rest-track guard (the noise-free driver must come to rest after a curve) and the loss.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcil.human.driver import HumanDriver
from mpcil.human.families import family_of


@dataclass(frozen=True)
class Target:
    """A human statistic of Table 1: metric key, paper value, acceptance tolerance, loss weight."""

    key: str
    label: str
    paper: float
    tolerance: float
    weight: float = 1.0


def _paper_human_row() -> dict[str, float]:
    path = Path(__file__).resolve().parent.parent / "resources" / "paper_table1.csv"
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if row["row"] == "human":
                return {
                    k: float(v)
                    for k, v in row.items()
                    if v not in ("", None) and k not in ("row", "policy")
                }
    raise RuntimeError(f"{path} has no 'human' row")


def targets() -> tuple[Target, ...]:
    """The calibration targets: the paper's human row with mpcil's tolerances.

    Returns:
        One :class:`Target` per statistic of Table 1's human row (d mean and std in m, SRR in
        1/min, jerk mean and std in m/s^3, CL likelihood in 1/m, off-road steps with weight 0:
        its cost is :data:`OFF_ROAD_COST`).

    Raises:
        RuntimeError: the packaged paper_table1.csv has no ``human`` row.
    """
    h = _paper_human_row()
    return (
        Target("lateral_deviation_mean", "d mean (m)", h["d_mean"], 0.05),
        Target("lateral_deviation_std", "d std (m)", h["d_std"], 0.05),
        Target("srr", "SRR (1/min)", h["srr_per_min"], 3.0),
        Target("lateral_jerk_mean", "jerk mean (m/s^3)", h["jerk_mean"], 0.05),
        Target("lateral_jerk_std", "jerk std (m/s^3)", h["jerk_std"], 0.07),
        Target("cl_likelihood", "CL likelihood (1/m)", h["cl_likelihood"], 0.15),
        Target("off_road", "off-road steps", h["off_road_steps"], 0.0, weight=0.0),
    )


METRIC_NAMES = ("lateral_deviation", "srr", "lateral_jerk", "cl_likelihood", "off_road")
OFF_ROAD_COST = 25.0
REST_COST = 10.0
FAILED_COST = 1e4
REST_STRAIGHT = 600.0  # m, straight after the guard's curve
REST_WINDOW = 300.0  # m, final part of it on which the noise-free driver must be (nearly) still
REST_ALLOWED = 1  # corrections allowed there (a tolerated residual drift may trigger one)
REST_GAP_DEG = 1.0  # deg at the wheel: a reversal of the two-point driver's wheel on the guard
DEFAULT_SEEDS = (0, 1, 2, 3, 4)  # driver seeds each candidate drives (10 laps each)


def measure(laps: list, track: Any) -> dict[str, float]:
    """The human statistics of ``laps`` with mpcil's registered metrics (laps judge themselves).

    Args:
        laps: the driver's laps (:class:`~mpcil.core.trajectory.Trajectory`).
        track: the road they were driven on.

    Returns:
        The values of :data:`METRIC_NAMES` by statistic key (e.g. ``srr``,
        ``lateral_jerk_mean``), as the Table 1 rows are measured.
    """
    from mpcil import metrics
    from mpcil.demos.base import Demonstrations
    from mpcil.metrics.context import MetricContext

    demos = Demonstrations(laps, track, source="calibration")
    return metrics.compute(MetricContext(laps, demos), METRIC_NAMES)


def rest_track() -> Any:
    """The guard's road: 100 m straight, a left curve (R 400 m, 60 m arc, 40 m clothoids),
    then a ``REST_STRAIGHT`` straight.

    Returns:
        The road on which :func:`late_corrections` checks that the noise-free driver comes to
        rest after a curve.
    """
    from mpcil.core.track import Curve, Track

    return Track.from_curves(
        [Curve(kappa=1 / 400.0, arc=60.0, entry=40.0, exit=40.0)],
        [100.0, REST_STRAIGHT],
        name="rest-guard",
    )


def late_corrections(params: Any, plant: Any, gain: float) -> int:
    """Corrections of the noise-free driver (no accumulator/motor noise, no drift, one lap) on
    the last ``REST_WINDOW`` m of :func:`rest_track` (``plant`` must be on that road).

    The two-point driver (:mod:`mpcil.human.two_point`) corrects at every update, so its
    corrections are counted as the reversals of its wheel angle larger than ``REST_GAP_DEG``
    (unfiltered) there, its updates regular and noise-free.

    Args:
        params: the candidate's parameters (either family).
        plant: a plant on :func:`rest_track`.
        gain: m, the car's steady-state steering gain (Donges driver only).

    Returns:
        The number of corrections (or reversals) in the final window; more than
        :data:`REST_ALLOWED` costs :data:`REST_COST` each in :func:`loss`.
    """
    if family_of(params).name == "two_point":
        return late_reversals(params, plant)
    quiet = params.with_values(acc_noise=0.0, motor_noise=0.0, offset_std=0.0, wander_std=0.0)
    lap = HumanDriver(plant, quiet, gain=gain).drive(1, seed=0)[0]
    start = plant.track.length - REST_WINDOW
    return int(sum(s >= start for s in lap.meta["correction_sigma"]))


def late_reversals(params: Any, plant: Any) -> int:
    """Wheel reversals above ``REST_GAP_DEG`` of the noise-free two-point driver (regular
    updates, no motor or steering noise, no drift, one lap) on the last ``REST_WINDOW`` m of
    :func:`rest_track` (``plant`` must be on that road).

    Args:
        params: two-point driver parameters.
        plant: a plant on :func:`rest_track`.

    Returns:
        The number of wheel-angle reversals in the final window.
    """
    from mpcil.human.two_point import TwoPointDriver
    from mpcil.metrics.signals import steering_reversals

    quiet = params.with_values(
        motor_noise=0.0, steer_noise=0.0, update_cv=0.0, offset_std=0.0, wander_std=0.0
    )
    lap = TwoPointDriver(plant, quiet).drive(1, seed=0)[0]
    late = np.asarray(lap.sigma) >= plant.track.length - REST_WINDOW
    wheel = np.asarray(lap.wheel_angle)[late]
    return int(steering_reversals(wheel, lap.dt, gap_deg=REST_GAP_DEG, cutoff_hz=None))


def loss(stats: dict[str, float], tgts: tuple[Target, ...] | None = None) -> float:
    """Weighted normalised squared error + off-road and guard costs (module docstring).

    Args:
        stats: the candidate's statistics by key (with ``off_road`` and, optionally,
            ``late_corrections``).
        tgts: the targets judged (default: :func:`targets`); a zero tolerance drops a target.

    Returns:
        ``sum w ((stat - paper) / tolerance)^2 + OFF_ROAD_COST * off_road + REST_COST *
        max(0, late_corrections - REST_ALLOWED)`` (0 at the paper's values, on road and at rest).
    """
    total = 0.0
    for t in tgts or targets():
        if t.tolerance > 0:
            total += t.weight * ((stats[t.key] - t.paper) / t.tolerance) ** 2
    late = stats.get("late_corrections", 0.0)
    return total + OFF_ROAD_COST * stats["off_road"] + REST_COST * max(0.0, late - REST_ALLOWED)


def passes(stats: dict[str, float], t: Target) -> bool:
    """Whether a statistic is within its target's tolerance of the paper's value.

    Args:
        stats: statistics by key.
        t: the target, whose ``key`` must be in ``stats``.

    Returns:
        ``|stats[t.key] - t.paper| <= t.tolerance`` (with 1e-12 of slack for rounding).
    """
    return abs(stats[t.key] - t.paper) <= t.tolerance + 1e-12
