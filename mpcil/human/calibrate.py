"""Calibrate the synthetic human driver to the paper's human row (Table 1).

    python -m mpcil.human.calibrate [--plant pacejka] [--seeds 0,1,2,3,4] [--budget 100]
        [--plant-param KEY=VALUE ...] [--entry KEY] [--check]

Procedure (docs/human.md, "Calibration"):

1. The driver drives ``--n-laps`` (10) laps of ``Track.paper()`` on the plant (its parameters
   with ``--plant-param``, e.g. ``steer_rate_limit=null``) for each driver seed of ``--seeds``
   (default 0-4; ``--seed N`` is ``--seeds N``): the *same* random numbers for every
   candidate (common random numbers), so the objective is a deterministic function of the
   parameters, and each seed's laps are what ``load_demos(seed=...)`` later produces.
2. Each seed's laps are measured with mpcil's own registered metrics (``mpcil.metrics.compute``
   on a ``MetricContext`` whose rollouts and demonstrations are the laps themselves): lateral
   deviation mean/std, SRR, lateral jerk mean/std, CL likelihood, off-road steps. The loss
   judges the mean over the seeds of each statistic (off-road steps: summed over all seeds).
3. Human-likeness guard: the same driver without noise drives a test road (one curve, then a
   600 m straight) and must come to rest: at most one correction on the last 300 m
   (:func:`late_corrections`). A driver whose corrections sustain themselves (a limit cycle,
   e.g. a 0.6-1.4 Hz weave that the two metric filters treat differently) is rejected.
4. Loss = sum over statistics of ``weight * ((mean - paper) / tolerance)^2`` + 25 per off-road
   step + 10 per late correction beyond one (a lap that does not finish costs 1e4).
5. Search over the free parameters mapped to [0, 1] (log scale where the range spans decades),
   in stages that share ``--budget`` evaluations: a scrambled-Sobol exploration of the steering
   parameters (seeded by the first seed; only when starting from the nominal values), bounded
   Nelder-Mead on the steering parameters (SRR and jerk), on the lateral-position parameters
   (d and the CL likelihood), then on all parameters and statistics. Each stage starts at the
   previous stage's best; the result is the evaluation with the lowest full loss. The first
   stage starts at the existing entry ``--entry`` (default: the plant's name), else at the
   default plant's (``DriverParams()`` with ``--from-nominal`` or when there is none).
6. The best parameters, the mean statistics, each seed's statistics, their spread (std, min,
   max over the seeds), the plant's parameters (``describe()``), targets, seeds and date go to
   ``mpcil/resources/human_params.json`` under ``--entry``; the driver uses the entry made on
   its plant's parameters (:func:`mpcil.human.params.calibration_key`).

``--check`` evaluates an entry on ``--seeds`` (e.g. held-out seeds 5-9) without a search.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from mpcil.human.driver import HumanDriver, steady_state_gain
from mpcil.human.families import DEFAULT_FAMILY, FAMILIES, Family, family, family_of
from mpcil.human.params import (
    DEFAULT_PLANT,
    FREE_PARAMETERS,
    FreeParameter,
    entry_family,
    load_calibration,
    params_path,
)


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


# ---------------------------------------------------------------------- parameter mapping
def to_unit(value: float, p: FreeParameter) -> float:
    """Map a parameter value into the search's unit interval (log-scaled if ``p.log``).

    Args:
        value: the parameter's value, in its own unit.
        p: the free parameter, with its bounds.

    Returns:
        0 at ``p.low``, 1 at ``p.high`` (outside them: beyond [0, 1], not clipped).
    """
    if p.log:
        return (math.log(value) - math.log(p.low)) / (math.log(p.high) - math.log(p.low))
    return (value - p.low) / (p.high - p.low)


def from_unit(u: float, p: FreeParameter) -> float:
    """Map a point of the unit interval back to a parameter value (inverse of :func:`to_unit`).

    Args:
        u: the search coordinate; clipped to [0, 1], so the value stays within the bounds.
        p: the free parameter, with its bounds.

    Returns:
        The value in the parameter's own unit, between ``p.low`` and ``p.high``.
    """
    u = min(1.0, max(0.0, float(u)))
    if p.log:
        return math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low)))
    return p.low + u * (p.high - p.low)


def make_params(u: np.ndarray, base: Any, free: tuple[FreeParameter, ...] = FREE_PARAMETERS) -> Any:
    """The candidate parameters at search point ``u``.

    Args:
        u: unit-interval coordinates, one per entry of ``free``.
        base: the parameters the others are taken from.
        free: the parameters being fitted.

    Returns:
        ``base`` with each free parameter set to :func:`from_unit` of its coordinate.
    """
    return base.with_values(**{p.name: from_unit(x, p) for x, p in zip(u, free)})


# ---------------------------------------------------------------------- calibration
@dataclass
class Evaluation:
    """One candidate: its parameters, the mean statistics over the seeds (``None`` if a lap did
    not finish), the loss of those means, the wall time, and each seed's own statistics."""

    params: Any
    stats: dict[str, float] | None
    loss: float
    seconds: float
    per_seed: dict[int, dict[str, float]] = field(default_factory=dict)


def as_seeds(seeds: int | Sequence[int]) -> tuple[int, ...]:
    """``seeds`` as a non-empty tuple of distinct integers (one int: that one seed).

    Args:
        seeds: one seed or a sequence of them.

    Returns:
        The seeds as ints, in the order given.

    Raises:
        ValueError: no seed, a repeated seed or a negative one.
    """
    out = (int(seeds),) if isinstance(seeds, (int, np.integer)) else tuple(int(s) for s in seeds)
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise ValueError(f"seeds={seeds!r}: accepted: distinct integers >= 0, at least one")
    return out


def mean_statistics(per_seed: dict[int, dict[str, float]]) -> dict[str, float]:
    """The statistics the loss judges over several driver seeds: the mean over seeds of each
    statistic, except ``off_road``, summed (off-road steps counted over all seeds' laps).

    Args:
        per_seed: each seed's statistics by key (the same keys for every seed).

    Returns:
        The statistics by key, as :func:`loss` reads them.
    """
    keys = next(iter(per_seed.values())).keys()
    out = {k: float(np.mean([s[k] for s in per_seed.values()])) for k in keys}
    if "off_road" in out:
        out["off_road"] = float(sum(s["off_road"] for s in per_seed.values()))
    return out


def spread(per_seed: dict[int, dict[str, float]]) -> dict[str, dict[str, float]]:
    """Per statistic: ``std`` (population, ddof 0), ``min`` and ``max`` over the seeds.

    Args:
        per_seed: each seed's statistics by key (the same keys for every seed).

    Returns:
        ``{key: {"std": ..., "min": ..., "max": ...}}``, in each statistic's unit.
    """
    keys = next(iter(per_seed.values())).keys()
    out = {}
    for k in keys:
        v = np.array([s[k] for s in per_seed.values()], dtype=float)
        out[k] = {"std": float(v.std()), "min": float(v.min()), "max": float(v.max())}
    return out


def evaluate(
    params: Any,
    plant: Any,
    gain: float,
    n_laps: int,
    seeds: int | Sequence[int],
    rest_plant: Any = None,
) -> Evaluation:
    """Drive ``n_laps`` laps per seed with ``params`` (common random numbers: the same seeds for
    every candidate), measure each seed's laps, and judge the mean over the seeds
    (:func:`mean_statistics`); with ``rest_plant`` (a plant on :func:`rest_track`) also the
    guard's ``late_corrections``. Seeds run one after the other (deterministic, one core).
    ``params`` of either driver family (:mod:`mpcil.human.families`) drive that family.

    Args:
        params: the candidate's parameters.
        plant: the plant the laps are driven on.
        gain: m, the car's steady-state steering gain
            (:func:`~mpcil.human.driver.steady_state_gain`).
        n_laps: laps per seed.
        seeds: the driver seeds (:func:`as_seeds`).
        rest_plant: a plant on :func:`rest_track` for the guard, or None to skip it.

    Returns:
        The candidate's evaluation; a lap that does not finish (the driver raises
        ``RuntimeError``) gives no statistics and the loss :data:`FAILED_COST`.
    """
    t0 = time.perf_counter()
    per_seed: dict[int, dict[str, float]] = {}
    try:
        for seed in as_seeds(seeds):
            laps = family_of(params).driver(plant, params, gain=gain).drive(n_laps, seed=seed)
            per_seed[seed] = measure(laps, plant.track)
        late = late_corrections(params, rest_plant, gain) if rest_plant is not None else 0
    except RuntimeError:
        return Evaluation(params, None, FAILED_COST, time.perf_counter() - t0)
    stats = {**mean_statistics(per_seed), "late_corrections": float(late)}
    return Evaluation(params, stats, loss(stats), time.perf_counter() - t0, per_seed)


def _progress_line(i: int, budget: int, ev: Evaluation, best: float) -> str:
    if ev.stats is None:
        body = "lap did not finish"
    else:
        s = ev.stats
        body = (
            f"d {s['lateral_deviation_mean']:+.3f}/{s['lateral_deviation_std']:.3f}  "
            f"srr {s['srr']:5.2f}  jerk {s['lateral_jerk_mean']:.3f}/"
            f"{s['lateral_jerk_std']:.3f}  cl {s['cl_likelihood']:.3f}  "
            f"off {s['off_road']:.0f}  late {s['late_corrections']:.0f}"
        )
    return f"eval {i:4d}/{budget}  loss {ev.loss:9.3f}  best {best:9.3f}  | {body}  ({ev.seconds:.1f} s)"


@dataclass(frozen=True)
class SearchStage:
    """One search stage: these parameters, fitted to these statistics (+ off-road/guard costs),
    by ``method`` ``"sobol"`` (seeded exploration of the whole range, the start included) or
    ``"nelder-mead"`` (bounded, from the previous stage's best)."""

    name: str
    params: tuple[str, ...]
    keys: tuple[str, ...]
    share: float  # of the evaluation budget
    method: str = "nelder-mead"


STEERING = FAMILIES["donges"].steering
POSITION = FAMILIES["donges"].position
STEERING_KEYS = ("srr", "lateral_jerk_mean", "lateral_jerk_std")
POSITION_KEYS = ("lateral_deviation_mean", "lateral_deviation_std", "cl_likelihood")


def stages_of(fam: Family) -> tuple[SearchStage, ...]:
    """The search stages of a driver family: explore and fit its steering parameters, fit its
    position parameters, then all of its free parameters (shares 25/30/25/20 %).

    Args:
        fam: the driver family, whose ``steering``, ``position`` and ``free`` name the
            parameters of each stage.

    Returns:
        The four stages: a Sobol exploration, then Nelder-Mead fits of the steering
        statistics, the position statistics and every statistic with a tolerance.
    """
    return (
        SearchStage("explore", fam.steering, STEERING_KEYS, 0.25, method="sobol"),
        SearchStage("steering", fam.steering, STEERING_KEYS, 0.3),
        SearchStage("position", fam.position, POSITION_KEYS, 0.25),
        SearchStage(
            "joint",
            tuple(p.name for p in fam.free),
            tuple(t.key for t in targets() if t.tolerance > 0),
            0.2,
        ),
    )


STAGES: tuple[SearchStage, ...] = stages_of(FAMILIES["donges"])


def calibrate(
    plant_name: str = "pacejka",
    seeds: int | Sequence[int] = DEFAULT_SEEDS,
    budget: int = 100,
    n_laps: int = 10,
    start: Any = None,
    log: Callable[[str], None] = print,
    free: tuple[FreeParameter, ...] | None = None,
    track: Any = None,
    history_path: str | Path | None = None,
    stages: tuple[SearchStage, ...] | None = None,
    explore: bool | None = None,
    plant_kwargs: dict[str, Any] | None = None,
    command: str | None = None,
    driver: str = DEFAULT_FAMILY,
) -> dict[str, Any]:
    """Fit the free driver parameters within ``budget`` evaluations.

    Stages (module docstring): a Sobol exploration of the steering parameters (``explore``;
    default: only without a ``start``), Nelder-Mead on the steering parameters for SRR and
    jerk, on the lateral-position parameters for d and the CL likelihood, then on all of them
    for every statistic; each stage starts from the previous stage's best. The result is the
    evaluation with the lowest full loss. Each evaluation drives ``n_laps`` laps per driver
    seed in ``seeds`` and the loss judges the mean over the seeds (:func:`evaluate`).
    ``plant_name`` is an option of the app's ``plant`` group (a plugin package's included:
    :func:`build_plant`); ``track`` defaults to ``Track.paper()``; ``plant_kwargs`` are the
    plant's parameters (e.g. ``{"yaw_gain_mismatch": 0.1}``); ``history_path`` (optional)
    receives one JSON line per evaluation; ``command`` is recorded as the command that made the
    record. ``driver`` is the driver family (:mod:`mpcil.human.families`; its free parameters
    and stages unless ``free``/``stages`` are given; ``start`` must be of that family).
    Returns the calibration record (what :func:`write` stores)."""
    from scipy.optimize import minimize
    from scipy.stats import qmc

    from mpcil.core.track import Track

    t_start = time.perf_counter()
    fam = family(driver)
    free = fam.free if free is None else free
    stages = stages_of(fam) if stages is None else stages
    if start is not None and family_of(start) is not fam:
        raise ValueError(
            f"start parameters {type(start).__name__} are not of the {fam.name} driver family"
        )
    custom_track = track is not None
    track = track if custom_track else Track.paper()
    seeds = as_seeds(seeds)
    plant = build_plant(plant_name, track, plant_kwargs)
    rest_plant = build_plant(plant_name, rest_track(), plant_kwargs)
    gain = steady_state_gain(plant)
    explore = start is None if explore is None else explore
    current = (start or fam.params()).validate()
    tgts = targets()
    by_name = {p.name: p for p in free}
    history: list[Evaluation] = []
    best: list[Evaluation] = []  # lowest full loss so far
    active = [st for st in stages if st.method != "sobol" or explore]
    shares = sum(st.share for st in active)
    n_done = 0

    for stage in active:
        names = [n for n in stage.params if n in by_name]
        if not names:
            continue
        params = tuple(by_name[n] for n in names)
        stage_targets = tuple(t for t in tgts if t.key in stage.keys)
        stage_budget = max(len(names) + 2, int(round(stage.share / shares * budget)))
        stage_budget = min(stage_budget, budget - n_done)
        if stage_budget < min(len(names) + 2, 4):
            break
        base = current
        x0 = np.clip([to_unit(getattr(base, p.name), p) for p in params], 0.0, 1.0)
        stage_best: list[tuple[float, Any]] = []
        log(
            f"-- stage {stage.name!r}: {', '.join(names)} -> {', '.join(stage.keys)} "
            f"({stage_budget} evaluations, {stage.method})"
        )

        def objective(u: np.ndarray) -> float:
            ev = evaluate(make_params(u, base, params), plant, gain, n_laps, seeds, rest_plant)
            history.append(ev)
            if not best or ev.loss < best[0].loss:
                best[:] = [ev]
            part = FAILED_COST if ev.stats is None else loss(ev.stats, stage_targets)
            if not stage_best or part < stage_best[0][0]:
                stage_best[:] = [(part, ev.params)]
            log(_progress_line(len(history), budget, ev, best[0].loss))
            if history_path is not None:
                with open(history_path, "a", encoding="utf-8") as fh:
                    fh.write(
                        json.dumps(
                            {
                                "eval": len(history),
                                "stage": stage.name,
                                "loss": ev.loss,
                                "stage_loss": part,
                                "params": {p.name: getattr(ev.params, p.name) for p in free},
                                "stats": ev.stats,
                                "per_seed": {str(k): v for k, v in ev.per_seed.items()},
                            }
                        )
                        + "\n"
                    )
            return part

        if stage.method == "sobol":
            # the first n points of a base-2 block: the same points as .random(n), balanced
            n_points = stage_budget - 1
            block = math.ceil(math.log2(max(n_points, 1)))
            points = qmc.Sobol(len(params), scramble=True, seed=seeds[0]).random_base2(block)[
                :n_points
            ]
            for u in np.vstack([x0[None], points]):
                objective(u)
        elif stage.method == "nelder-mead":
            # initial simplex: the start plus 0.15 of the unit range along each axis (inwards)
            simplex = [x0]
            for i in range(len(params)):
                x = x0.copy()
                x[i] = x[i] + 0.15 if x[i] <= 0.85 else x[i] - 0.15
                simplex.append(x)
            minimize(
                objective,
                x0,
                method="Nelder-Mead",
                bounds=[(0.0, 1.0)] * len(params),
                options={
                    "maxfev": stage_budget,
                    "initial_simplex": np.array(simplex),
                    "xatol": 2e-3,
                    "fatol": 1e-3,
                    "adaptive": True,
                },
            )
        else:
            raise ValueError(
                f"stage {stage.name!r}: unknown method {stage.method!r}; "
                f"accepted: 'sobol', 'nelder-mead'"
            )
        n_done = len(history)
        current = stage_best[0][1]
    ev = best[0] if best else None
    if ev is None or ev.stats is None:
        raise RuntimeError("calibration failed: no candidate drove the laps to the end")
    wall = time.perf_counter() - t_start
    if command is None:
        command = (
            f"python -m mpcil.human.calibrate --plant {plant_name} "
            + ("" if fam.name == DEFAULT_FAMILY else f"--driver {fam.name} ")
            + f"--seeds {','.join(map(str, seeds))} --budget {budget} --n-laps {n_laps}"
            + "".join(
                f" --plant-param {k}={'null' if v is None else v}"
                for k, v in (plant_kwargs or {}).items()
            )
            + (" --from-nominal" if start is None else "")
        )
    return {
        "family": fam.name,
        "params": ev.params.as_dict(),
        "free": [p.name for p in free],
        "bounds": {p.name: [p.low, p.high] for p in free},
        "achieved": ev.stats,
        "per_seed": {str(k): v for k, v in ev.per_seed.items()},
        "spread": spread(ev.per_seed),
        "targets": {t.key: t.paper for t in tgts},
        "tolerances": {t.key: t.tolerance for t in tgts},
        "pass": {t.key: passes(ev.stats, t) for t in tgts},
        "comes_to_rest": ev.stats["late_corrections"] <= REST_ALLOWED,
        "loss": ev.loss,
        "plant": plant_name,
        "plant_config": plant.describe(),
        "steady_state_gain_m": gain,
        "track": track.name if custom_track else "Track.paper(seed=0)",
        "seeds": list(seeds),
        "n_laps": n_laps,
        "evaluations": len(history),
        "budget": budget,
        "stages": [
            {
                "name": st.name,
                "params": list(st.params),
                "statistics": list(st.keys),
                "share": st.share,
                "method": st.method,
            }
            for st in active
        ],
        "wall_time_s": round(wall, 1),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
    }


def check(
    params: Any,
    plant_name: str = "pacejka",
    seeds: int | Sequence[int] = DEFAULT_SEEDS,
    n_laps: int = 10,
    plant_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Evaluate ``params`` (no search) on ``Track.paper()`` over ``seeds``, e.g. held-out ones:
    the mean statistics, their spread, each seed's and pass/fail, as in a calibration record.

    Args:
        params: the driver parameters to check (either family).
        plant_name: an option of the app's ``plant`` group.
        seeds: the driver seeds (:func:`as_seeds`).
        n_laps: laps per seed.
        plant_kwargs: the plant's parameters.

    Returns:
        ``achieved``, ``per_seed``, ``spread``, ``pass`` per target, ``comes_to_rest`` (the
        guard), ``loss``, ``seeds`` and ``plant_config``.

    Raises:
        RuntimeError: a lap did not finish.
        ValueError: bad seeds, an unknown plant or parameters the plant rejects.
    """
    from mpcil.core.track import Track

    seeds = as_seeds(seeds)
    plant = build_plant(plant_name, Track.paper(), plant_kwargs)
    rest_plant = build_plant(plant_name, rest_track(), plant_kwargs)
    ev = evaluate(params, plant, steady_state_gain(plant), n_laps, seeds, rest_plant)
    if ev.stats is None:
        raise RuntimeError("a lap did not finish")
    return {
        "achieved": ev.stats,
        "per_seed": {str(k): v for k, v in ev.per_seed.items()},
        "spread": spread(ev.per_seed),
        "pass": {t.key: passes(ev.stats, t) for t in targets()},
        "comes_to_rest": ev.stats["late_corrections"] <= REST_ALLOWED,
        "loss": ev.loss,
        "seeds": list(seeds),
        "plant_config": plant.describe(),
    }


def write(record: dict[str, Any], path: str | Path | None = None, key: str | None = None) -> Path:
    """Store ``record`` under ``key`` (default: its plant's name), keeping the other entries.

    Args:
        record: a calibration record (:func:`calibrate`), with its ``plant``.
        path: the calibration file (default: the shipped one, :func:`params_path`).
        key: the entry key, e.g. ``pacejka@two_point``.

    Returns:
        The path written.

    Raises:
        ValueError: the existing file is not a calibration file.
    """
    path = Path(path) if path is not None else params_path()
    data = load_calibration(path)
    data.setdefault("calibrations", {})[key or record["plant"]] = record
    data["description"] = (
        "Synthetic human driver parameters calibrated to the paper's human "
        "row by python -m mpcil.human.calibrate (docs/human.md)"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, default=float)
        fh.write("\n")
    return path


def table(record: dict[str, Any]) -> str:
    """The calibration table (Markdown): paper, the mean over the seeds, its spread (std, min,
    max over the seeds; off-road: the total and the per-seed range), tolerance, pass/fail.

    Args:
        record: a calibration record or a :func:`check` result.

    Returns:
        One Markdown row per target of Table 1's human row (docs/human.md shows it).
    """
    n = len(record.get("seeds", [record.get("seed", 0)]))
    lines = [
        f"| statistic | paper | mean (n={n} seeds) | std | min | max | tolerance | pass |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in targets():
        ours = record["achieved"][t.key]
        sp = record.get("spread", {}).get(t.key)
        cells = (
            ("-", "-", "-")
            if sp is None
            else (f"{sp['std']:.3f}", f"{sp['min']:.3f}", f"{sp['max']:.3f}")
        )
        ok = "yes" if record["pass"][t.key] else "**no**"
        lines.append(
            f"| {t.label} | {t.paper:g} | {ours:.3f} | {' | '.join(cells)} | {t.tolerance:g} | {ok} |"
        )
    return "\n".join(lines)


def per_seed_table(record: dict[str, Any]) -> str:
    """One row per seed (Markdown): that seed's statistics.

    Args:
        record: a calibration record or a :func:`check` result, with ``per_seed``.

    Returns:
        The table, one column per target; only its header when there are no seeds.
    """
    tgts = targets()
    lines = [
        "| seed | " + " | ".join(t.label for t in tgts) + " |",
        "|---" * (len(tgts) + 1) + "|",
    ]
    for seed, stats in record.get("per_seed", {}).items():
        lines.append(f"| {seed} | " + " | ".join(f"{stats[t.key]:.3f}" for t in tgts) + " |")
    return "\n".join(lines)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``; a clear error for anything else.

    Args:
        text: the ``--seeds`` option's value.

    Returns:
        The seeds (:func:`as_seeds`).

    Raises:
        ValueError: not distinct integers >= 0 separated by commas.
    """
    try:
        return as_seeds([int(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise ValueError(
            f"--seeds {text!r}: accepted: distinct integers >= 0 separated by commas, e.g. 0,1,2,3,4"
        ) from None


def build_plant(plant_name: str, track: Any, plant_kwargs: dict[str, Any] | None = None) -> Any:
    """The plant ``plant=<plant_name>`` of the app on ``track``, its keys overridden by
    ``plant_kwargs``: any option of the app's ``plant`` group, a plugin package's included
    (:func:`mpcil.config.factories.plant_factory`).

    Args:
        plant_name: an option of the app's ``plant`` group.
        track: the road.
        plant_kwargs: values overriding the option's keys.

    Returns:
        The plant.

    Raises:
        ValueError: no such option (one line naming the options there are), or parameters the
            plant rejects (its own message).
    """
    return _plant_factory(plant_name)[0](track=track, **(plant_kwargs or {}))


def _plant_factory(plant_name: str) -> tuple[Any, list[str]]:
    from mpcil.config.factories import plant_factory

    try:
        return plant_factory(plant_name)
    except ValueError as err:  # ConfigError: one line naming the options
        raise ValueError(f"--plant {plant_name}: {err}") from None


def parse_plant_params(plant_name: str, items: Sequence[str]) -> dict[str, float | None]:
    """``["key=value", ...]`` -> plant keyword arguments: ``null``/``none`` is None (a field
    switched off, e.g. ``steer_rate_limit=null``), anything else a float. Unknown keys and
    values the plant rejects raise ``ValueError`` with one line naming the accepted fields.

    Args:
        plant_name: an option of the app's ``plant`` group.
        items: the ``--plant-param`` values, each ``key=value``.

    Returns:
        The plant's keyword arguments, checked by building the plant on a short probe road.

    Raises:
        ValueError: an item that is not ``key=value``, a value that is not a number or null,
            an unknown plant or key, or a value the plant rejects.
    """
    from mpcil.core.track import Track

    out: dict[str, float | None] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(
                f"--plant-param {item!r}: accepted: key=value, e.g. yaw_gain_mismatch=0.1"
            )
        if text.lower() in ("null", "none"):
            out[key] = None
            continue
        try:
            out[key] = float(text)
        except ValueError:
            raise ValueError(
                f"--plant-param {item!r}: the value must be a number or null"
            ) from None
    factory, keys = _plant_factory(plant_name)  # an unknown plant fails with or without params
    if out:
        track = Track.from_curves([], [10.0], name="plant-param-check")
        unknown = sorted(set(out) - set(keys))
        try:
            factory(track=track, **out)
        except ValueError as err:
            raise ValueError(f"--plant-param for plant {plant_name!r}: {err}") from None
        except TypeError:
            if unknown:
                raise ValueError(
                    f"--plant-param for plant {plant_name!r}: unknown key(s) {unknown}; "
                    f"accepted: {', '.join(keys)}"
                ) from None
            nulls = sorted(k for k, v in out.items() if v is None)
            raise ValueError(
                f"--plant-param for plant {plant_name!r}: {', '.join(nulls)} cannot be null; "
                "accepted: null only for optional fields (e.g. steer_rate_limit), else a number"
            ) from None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m mpcil.human.calibrate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--plant",
        default="pacejka",
        help="plant to calibrate on: an option of the app's plant group, a plugin package's "
        "included (python -m mpcil.run --help lists them; default pacejka)",
    )
    ap.add_argument(
        "--driver",
        default=DEFAULT_FAMILY,
        help="driver family to calibrate (demos.driver): "
        + ", ".join(f"{f.name} ({f.summary})" for f in FAMILIES.values())
        + f"; default {DEFAULT_FAMILY}",
    )
    which = ap.add_mutually_exclusive_group()
    which.add_argument(
        "--seeds",
        default=",".join(map(str, DEFAULT_SEEDS)),
        help="driver seeds, comma-separated: each candidate drives --n-laps laps per seed "
        "(common random numbers) and the loss judges the mean over them; the first seeds the "
        f"exploration (default {','.join(map(str, DEFAULT_SEEDS))})",
    )
    which.add_argument("--seed", type=int, default=None, help="one seed: --seeds N")
    ap.add_argument(
        "--plant-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a plant parameter (repeatable; null switches an optional one off), e.g. "
        "--plant-param steer_rate_limit=null --plant-param yaw_gain_mismatch=0.1",
    )
    ap.add_argument(
        "--entry",
        default=None,
        help="key of the entry in the JSON file to start from and to write (default: the "
        "plant's name, e.g. pacejka, and PLANT@two_point for --driver two_point; see "
        "docs/human.md for the shipped keys)",
    )
    ap.add_argument("--budget", type=int, default=100, help="max objective evaluations")
    ap.add_argument(
        "--stages",
        default=",".join(st.name for st in STAGES),
        help="search stages to run, comma-separated, in this order: explore (only from the "
        "nominal values), steering, position, joint; a small --budget goes further with fewer "
        "(default: all)",
    )
    ap.add_argument(
        "--n-laps", type=int, default=10, help="laps per seed and evaluation (paper: 10)"
    )
    ap.add_argument(
        "--output",
        default=None,
        help="JSON file (default: the shipped mpcil/resources/human_params.json)",
    )
    ap.add_argument(
        "--history", default=None, help="append one JSON line per evaluation to this file"
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="no search: evaluate the entry's parameters on --seeds (e.g. held-out seeds "
        "5,6,7,8,9) with --plant-param, print the tables, write nothing",
    )
    ap.add_argument(
        "--from-nominal",
        action="store_true",
        help="start at the family's nominal parameters (DriverParams(), TwoPointParams()) with "
        "the exploration stage, even if a calibration of this plant exists",
    )
    args = ap.parse_args(argv)
    if args.budget < 2 or args.n_laps < 2:
        ap.error("--budget and --n-laps must be at least 2")
    try:
        seeds = (args.seed,) if args.seed is not None else parse_seeds(args.seeds)
        seeds = as_seeds(seeds)
        plant_kwargs = parse_plant_params(args.plant, args.plant_param)
        fam = family(args.driver)
        names = [x.strip() for x in args.stages.split(",") if x.strip()]
        known_stages = [st.name for st in stages_of(fam)]
        if not names or any(n not in known_stages for n in names):
            raise ValueError(
                f"--stages {args.stages!r}: accepted: a comma-separated subset of "
                f"{', '.join(known_stages)}"
            )
        stages = tuple(st for st in stages_of(fam) if st.name in names)
    except ValueError as err:
        ap.error(str(err).replace("demos.driver=", "--driver ").split(" (or a mapping")[0])
    entry = args.entry or fam.entry_key(args.plant)
    known = {
        k: v
        for k, v in load_calibration(args.output)["calibrations"].items()
        if entry_family(v) == fam.name
    }
    if args.check:
        if entry not in known:
            ap.error(
                f"--check: no entry {entry!r} of the {fam.name} driver in the calibration file; "
                f"accepted: {sorted(known)}"
            )
        record = check(
            fam.params.from_dict(known[entry]["params"]),
            args.plant,
            seeds,
            args.n_laps,
            plant_kwargs,
        )
        print(f"entry {entry!r} on seeds {','.join(map(str, seeds))} (loss {record['loss']:.3f})")
        print()
        print(table(record))
        print()
        print(per_seed_table(record))
        print(f"\nnoise-free driver comes to rest: {record['comes_to_rest']}")
        return 0
    start = None
    origin = entry if entry in known else fam.entry_key(DEFAULT_PLANT)
    if origin in known and not args.from_nominal:
        start = fam.params.from_dict(known[origin]["params"])
        print(
            f"starting from the existing {origin!r} calibration "
            f"(use --from-nominal to start at the literature nominal values)"
        )
    command = "python -m mpcil.human.calibrate " + " ".join(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    record = calibrate(
        args.plant,
        seeds,
        args.budget,
        args.n_laps,
        start=start,
        history_path=args.history,
        plant_kwargs=plant_kwargs,
        command=command,
        driver=fam.name,
        stages=stages,
    )
    path = write(record, args.output, key=entry)
    print()
    print(table(record))
    print()
    print(per_seed_table(record))
    print()
    print(
        f"noise-free driver comes to rest: {record['comes_to_rest']} "
        f"({record['achieved']['late_corrections']:.0f} late corrections)"
    )
    print(
        "calibrated parameters: "
        + ", ".join(f"{k}={record['params'][k]:.4g}" for k in record["free"])
    )
    print(
        f"wrote {path} entry {entry!r}  ({record['evaluations']} evaluations, "
        f"{time.perf_counter() - t0:.0f} s wall)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
