"""The calibration search of the synthetic human driver (docs/human.md, "Calibration"): the
parameters mapped to the unit interval, a candidate's evaluation over the driver seeds, the
search stages (Sobol exploration, bounded Nelder-Mead), :func:`calibrate` and the held-out
:func:`check`.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from mpcil.human.calibration_targets import (
    DEFAULT_SEEDS,
    FAILED_COST,
    REST_ALLOWED,
    Target,
    late_corrections,
    loss,
    measure,
    passes,
    rest_track,
    targets,
)
from mpcil.human.driver import steady_state_gain
from mpcil.human.families import DEFAULT_FAMILY, FAMILIES, Family, family, family_of
from mpcil.human.params import FREE_PARAMETERS, FreeParameter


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
    search = _Search(
        plant, rest_plant, steady_state_gain(plant), n_laps, seeds, budget, free, log, history_path
    )
    explore = start is None if explore is None else explore
    active = [st for st in stages if st.method != "sobol" or explore]
    _run_stages(search, active, (start or fam.params()).validate())
    if not search.best or search.best[0].stats is None:
        raise RuntimeError("calibration failed: no candidate drove the laps to the end")
    wall = time.perf_counter() - t_start
    if command is None:
        command = _default_command(plant_name, fam, search, plant_kwargs, start)
    track_name = track.name if custom_track else "Track.paper(seed=0)"
    return _record(search, fam, plant_name, track_name, active, wall, command)


@dataclass
class _Search:
    """What the stages of one :func:`calibrate` run share: what an evaluation drives, every
    evaluation so far (``history``) and the one with the lowest full loss (``best``)."""

    plant: Any
    rest_plant: Any
    gain: float
    n_laps: int
    seeds: tuple[int, ...]
    budget: int
    free: tuple[FreeParameter, ...]
    log: Callable[[str], None]
    history_path: str | Path | None
    history: list[Evaluation] = field(default_factory=list)
    best: list[Evaluation] = field(default_factory=list)  # lowest full loss so far

    def objective(
        self,
        stage: SearchStage,
        base: Any,
        params: tuple[FreeParameter, ...],
        stage_targets: tuple[Target, ...],
        stage_best: list[tuple[float, Any]],
    ) -> Callable[[np.ndarray], float]:
        """The stage's objective: evaluate ``base`` with ``params`` at the search point, record
        it (history, best, ``stage_best``, log line, history file) and return its stage loss.

        Args:
            stage: the stage being run.
            base: the parameters the others are taken from.
            params: the stage's free parameters.
            stage_targets: the statistics the stage's loss judges.
            stage_best: ``[(stage loss, params)]`` of the stage's best so far, updated in place.

        Returns:
            The objective of a search point in the unit cube.
        """

        def objective(u: np.ndarray) -> float:
            ev = evaluate(
                make_params(u, base, params),
                self.plant,
                self.gain,
                self.n_laps,
                self.seeds,
                self.rest_plant,
            )
            self.history.append(ev)
            if not self.best or ev.loss < self.best[0].loss:
                self.best[:] = [ev]
            part = FAILED_COST if ev.stats is None else loss(ev.stats, stage_targets)
            if not stage_best or part < stage_best[0][0]:
                stage_best[:] = [(part, ev.params)]
            self.log(_progress_line(len(self.history), self.budget, ev, self.best[0].loss))
            if self.history_path is not None:
                self.append_history(self.history_path, stage, ev, part)
            return part

        return objective

    def append_history(
        self, path: str | Path, stage: SearchStage, ev: Evaluation, part: float
    ) -> None:
        """Append the latest evaluation as one JSON line to the history file.

        Args:
            path: the history file.
            stage: the stage it belongs to.
            ev: the evaluation.
            part: its stage loss.
        """
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(
                json.dumps(
                    {
                        "eval": len(self.history),
                        "stage": stage.name,
                        "loss": ev.loss,
                        "stage_loss": part,
                        "params": {p.name: getattr(ev.params, p.name) for p in self.free},
                        "stats": ev.stats,
                        "per_seed": {str(k): v for k, v in ev.per_seed.items()},
                    }
                )
                + "\n"
            )


def _run_stages(search: _Search, active: list[SearchStage], current: Any) -> None:
    """Run the ``active`` stages in order, each from the previous stage's best (first:
    ``current``), sharing ``search.budget``; a stage too small to search ends the search."""
    tgts = targets()
    by_name = {p.name: p for p in search.free}
    shares = sum(st.share for st in active)
    n_done = 0
    for stage in active:
        names = [n for n in stage.params if n in by_name]
        if not names:
            continue
        params = tuple(by_name[n] for n in names)
        stage_targets = tuple(t for t in tgts if t.key in stage.keys)
        stage_budget = max(len(names) + 2, int(round(stage.share / shares * search.budget)))
        stage_budget = min(stage_budget, search.budget - n_done)
        if stage_budget < min(len(names) + 2, 4):
            break
        x0 = np.clip([to_unit(getattr(current, p.name), p) for p in params], 0.0, 1.0)
        stage_best: list[tuple[float, Any]] = []
        search.log(
            f"-- stage {stage.name!r}: {', '.join(names)} -> {', '.join(stage.keys)} "
            f"({stage_budget} evaluations, {stage.method})"
        )
        objective = search.objective(stage, current, params, stage_targets, stage_best)
        _run_method(stage, objective, x0, stage_budget, search.seeds[0])
        n_done = len(search.history)
        current = stage_best[0][1]


def _run_method(
    stage: SearchStage,
    objective: Callable[[np.ndarray], float],
    x0: np.ndarray,
    stage_budget: int,
    seed: int,
) -> None:
    """Search with the stage's method from ``x0`` within ``stage_budget`` evaluations."""
    if stage.method == "sobol":
        _explore(objective, x0, stage_budget, seed)
    elif stage.method == "nelder-mead":
        _nelder_mead(objective, x0, stage_budget)
    else:
        raise ValueError(
            f"stage {stage.name!r}: unknown method {stage.method!r}; "
            f"accepted: 'sobol', 'nelder-mead'"
        )


def _explore(
    objective: Callable[[np.ndarray], float], x0: np.ndarray, stage_budget: int, seed: int
) -> None:
    """Evaluate ``x0``, then scrambled-Sobol points (seeded by ``seed``) of the unit cube."""
    from scipy.stats import qmc

    # the first n points of a base-2 block: the same points as .random(n), balanced
    n_points = stage_budget - 1
    block = math.ceil(math.log2(max(n_points, 1)))
    points = qmc.Sobol(len(x0), scramble=True, seed=seed).random_base2(block)[:n_points]
    for u in np.vstack([x0[None], points]):
        objective(u)


def _nelder_mead(
    objective: Callable[[np.ndarray], float], x0: np.ndarray, stage_budget: int
) -> None:
    """Bounded Nelder-Mead in the unit cube from ``x0`` within ``stage_budget`` evaluations."""
    from scipy.optimize import minimize

    # initial simplex: the start plus 0.15 of the unit range along each axis (inwards)
    simplex = [x0]
    for i in range(len(x0)):
        x = x0.copy()
        x[i] = x[i] + 0.15 if x[i] <= 0.85 else x[i] - 0.15
        simplex.append(x)
    minimize(
        objective,
        x0,
        method="Nelder-Mead",
        bounds=[(0.0, 1.0)] * len(x0),
        options={
            "maxfev": stage_budget,
            "initial_simplex": np.array(simplex),
            "xatol": 2e-3,
            "fatol": 1e-3,
            "adaptive": True,
        },
    )


def _default_command(
    plant_name: str,
    fam: Family,
    search: _Search,
    plant_kwargs: dict[str, Any] | None,
    start: Any,
) -> str:
    """The command line that repeats a :func:`calibrate` call made without a ``command``."""
    return (
        f"python -m mpcil.human.calibrate --plant {plant_name} "
        + ("" if fam.name == DEFAULT_FAMILY else f"--driver {fam.name} ")
        + f"--seeds {','.join(map(str, search.seeds))} --budget {search.budget} "
        + f"--n-laps {search.n_laps}"
        + "".join(
            f" --plant-param {k}={'null' if v is None else v}"
            for k, v in (plant_kwargs or {}).items()
        )
        + (" --from-nominal" if start is None else "")
    )


def _record(
    search: _Search,
    fam: Family,
    plant_name: str,
    track_name: str,
    active: list[SearchStage],
    wall: float,
    command: str,
) -> dict[str, Any]:
    """The calibration record of a finished search: its best evaluation and how it was made."""
    ev = search.best[0]
    assert ev.stats is not None  # calibrate raised otherwise
    tgts = targets()
    return {
        "family": fam.name,
        "params": ev.params.as_dict(),
        "free": [p.name for p in search.free],
        "bounds": {p.name: [p.low, p.high] for p in search.free},
        "achieved": ev.stats,
        "per_seed": {str(k): v for k, v in ev.per_seed.items()},
        "spread": spread(ev.per_seed),
        "targets": {t.key: t.paper for t in tgts},
        "tolerances": {t.key: t.tolerance for t in tgts},
        "pass": {t.key: passes(ev.stats, t) for t in tgts},
        "comes_to_rest": ev.stats["late_corrections"] <= REST_ALLOWED,
        "loss": ev.loss,
        "plant": plant_name,
        "plant_config": search.plant.describe(),
        "steady_state_gain_m": search.gain,
        "track": track_name,
        "seeds": list(search.seeds),
        "n_laps": search.n_laps,
        "evaluations": len(search.history),
        "budget": search.budget,
        "stages": [_stage_record(st) for st in active],
        "wall_time_s": round(wall, 1),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
    }


def _stage_record(st: SearchStage) -> dict[str, Any]:
    """A stage as the calibration record lists it."""
    return {
        "name": st.name,
        "params": list(st.params),
        "statistics": list(st.keys),
        "share": st.share,
        "method": st.method,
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
