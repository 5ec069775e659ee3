"""A sweeper's search (Optuna and the like): its objective, its best trial, what its parent holds.

A sweep driven by a sweeper other than Hydra's basic one is a *search*: the sweeper picks each
trial from the values the earlier ones returned (``mpcil.run`` returns the metric
``objective.metric``, negated when the sweeper's own direction is not ``objective.direction``,
so Optuna's "Best value: -1.39" is a CL likelihood of 1.39). When the search ends, its best
trial is the finished run whose logged metric is best in the sense of ``objective.direction``
(the true sign: a maximised CL likelihood is the highest one). It is tagged on the sweep's parent
run (``mpcil.best_run_id``, ``mpcil.best_value``, ``mpcil.objective``,
``mpcil.objective_direction``) and on the run itself (``mpcil.best_of``: the parent's id), and
printed in one line. A search's trials are Table 1 rows only if it sampled the experiment presets
(``experiment`` among its swept keys); only then does its parent get Table 1 and the findings.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from mpcil.tracking import Tracker, with_retry

__all__ = [
    "TAG_BEST_RUN",
    "TAG_BEST_VALUE",
    "TAG_OBJECTIVE",
    "TAG_DIRECTION",
    "TAG_BEST_OF",
    "Search",
    "BestTrial",
    "search_of",
    "swept_keys",
    "best_trial",
    "tag_best",
    "best_line",
]

TAG_BEST_RUN = "mpcil.best_run_id"
"""On a search's parent: the run id of its best trial."""
TAG_BEST_VALUE = "mpcil.best_value"
"""On a search's parent: the best trial's objective, as the run logged it (true sign)."""
TAG_OBJECTIVE = "mpcil.objective"
"""On a search's parent and its best run: the objective's metric name."""
TAG_DIRECTION = "mpcil.objective_direction"
"""On a search's parent and its best run: ``maximize`` or ``minimize`` (mpcil's sense)."""
TAG_BEST_OF = "mpcil.best_of"
"""On the best trial's run: the parent run id of the search it is best of."""

BASIC_SWEEPER = "BasicSweeper"
"""Hydra's grid sweeper (every combination, no objective): its sweeps are not searches."""
ROWS_KEY = "experiment"
"""The config group of the Table 1 row presets."""


@dataclass(frozen=True)
class Search:
    """What a sweeper's search optimises, and over which keys.

    Attributes:
        sweeper: the sweeper's class name, e.g. ``OptunaSweeper``.
        metric: ``objective.metric``, the metric each trial's run logs and returns.
        direction: ``objective.direction`` (``maximize`` or ``minimize``), the metric's sense.
        sweeper_direction: the sweeper's own direction, or None when it has none.
        space: the keys the search samples (``lookahead.d_la``), from its sweep overrides.
    """

    sweeper: str
    metric: str
    direction: str
    sweeper_direction: str | None
    space: tuple[str, ...]

    @property
    def rows_swept(self) -> bool:
        """Whether the search samples the experiment presets, i.e. its trials are Table 1 rows."""
        return ROWS_KEY in self.space

    @property
    def negated(self) -> bool:
        """Whether each trial returned the negated metric (the sweeper's direction differs)."""
        return self.sweeper_direction is not None and self.sweeper_direction != self.direction


def swept_keys(overrides: Iterable[str]) -> tuple[str, ...]:
    """The keys that ``overrides`` sweep (``a=1,2``, ``choice``, ``range``, ``interval``).

    Args:
        overrides: Hydra overrides, e.g. ``["lookahead.d_la=interval(9,30)", "policy=nnmpc"]``.

    Returns:
        The swept keys without prefix or package (``+experiment@_global_`` -> ``experiment``),
        in order, each once.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    keys = []
    for item in overrides:
        try:
            (override,) = parser.parse_overrides([item])
        except Exception:  # noqa: BLE001 - a sweeper's own syntax (a dict of bounds): swept
            keys.append(item.split("=", 1)[0].lstrip("+~").split("@", 1)[0])
            continue
        if override.is_sweep_override():
            keys.append(override.key_or_group)
    return tuple(dict.fromkeys(keys))


def _direction(value: Any) -> str | None:
    if value is None or isinstance(value, (list, tuple, ListConfig)):
        return None  # none, or several objectives: mpcil returns one value
    return str(getattr(value, "name", value)).lower()


def search_of(config: DictConfig) -> Search | None:
    """The search a multirun's primary config describes, or None for a grid sweep.

    Args:
        config: the primary config Hydra hands to the sweep callback.

    Returns:
        The :class:`Search`: the sweeper, the objective of ``objective.*``, and the keys swept
        by the sweeper's params (``hydra.sweeper.params``, or optuna's ``search_space``) and the
        command line; None when the sweeper is Hydra's basic one.
    """
    target = str(OmegaConf.select(config, "hydra.sweeper._target_") or "")
    if not target or target.rsplit(".", 1)[-1] == BASIC_SWEEPER:
        return None
    params = OmegaConf.select(config, "hydra.sweeper.params")
    params = OmegaConf.to_container(params, resolve=True) if params is not None else {}
    overrides = [f"{k!s}={v!s}" for k, v in params.items()] if isinstance(params, dict) else []
    overrides += list(OmegaConf.select(config, "hydra.overrides.task") or [])
    space = OmegaConf.select(config, "hydra.sweeper.search_space")  # optuna's older form
    keys = [str(k) for k in space] if isinstance(space, DictConfig) else []
    return Search(
        sweeper=target.rsplit(".", 1)[-1],
        metric=str(OmegaConf.select(config, "objective.metric") or "cl_likelihood"),
        direction=str(OmegaConf.select(config, "objective.direction") or "maximize").lower(),
        sweeper_direction=_direction(OmegaConf.select(config, "hydra.sweeper.direction")),
        space=tuple(dict.fromkeys([*swept_keys(overrides), *keys])),
    )


@dataclass(frozen=True)
class BestTrial:
    """The best trial of a search.

    Attributes:
        run_id: its MLflow run.
        value: ``metric`` as its run logged it (the true sign).
        job: its job record (``mpcil_job.json``: job number, label, overrides).
        trials: how many finished trials had a finite value of the metric.
    """

    run_id: str
    value: float
    job: Mapping[str, Any]
    trials: int


def best_trial(
    tracker: Tracker, jobs: Sequence[Mapping[str, Any]], metric: str, direction: str
) -> BestTrial | None:
    """The finished trial whose run logged the best ``metric`` in the sense ``direction``.

    Args:
        tracker: the store of the search's runs.
        jobs: the job records of the search's finished trials (each with a ``run_id``).
        metric: the objective's metric name.
        direction: ``maximize`` or ``minimize``.

    Returns:
        The best trial (the first one on a tie, as Optuna picks), or None when no trial's run
        has a finite value of ``metric``.
    """
    if direction not in ("maximize", "minimize"):
        raise ValueError(f"objective.direction={direction}; accepted: maximize, minimize")
    sign = 1.0 if direction == "maximize" else -1.0
    values: dict[str, tuple[float, Mapping[str, Any]]] = {}
    for job in jobs:
        run_id = job.get("run_id")
        if not run_id or run_id in values:
            continue
        value = with_retry(tracker.client.get_run, run_id).data.metrics.get(metric)
        if value is not None and math.isfinite(float(value)):
            values[run_id] = (float(value), job)
    if not values:
        return None
    run_id = max(values, key=lambda r: sign * values[r][0])  # max keeps the first of ties
    value, job = values[run_id]
    return BestTrial(run_id, value, job, len(values))


def tag_best(tracker: Tracker, parent_run_id: str, best: BestTrial, search: Search) -> None:
    """Tag the best trial on the search's parent and on its run; untag an earlier best.

    Args:
        tracker: the store.
        parent_run_id: the search's parent run.
        best: its best trial.
        search: the search (objective name and direction).
    """
    objective = {TAG_OBJECTIVE: search.metric, TAG_DIRECTION: search.direction}
    tracker.open_run(parent_run_id).set_tags(
        {TAG_BEST_RUN: best.run_id, TAG_BEST_VALUE: repr(best.value), **objective}
    )
    tracker.open_run(best.run_id).set_tags({TAG_BEST_OF: parent_run_id, **objective})
    for run in tracker.search(f"tags.`{TAG_BEST_OF}` = '{parent_run_id}'"):
        if run.info.run_id != best.run_id:  # best of an earlier launch of this search
            with_retry(tracker.client.delete_tag, run.info.run_id, TAG_BEST_OF)


def _trial_params(job: Mapping[str, Any], space: Sequence[str]) -> list[str]:
    out = []
    for item in job.get("overrides") or []:
        key = str(item).split("=", 1)[0].lstrip("+~").split("@", 1)[0]
        if key in space:
            out.append(str(item))
    return out


def best_line(parent_run_id: str, best: BestTrial, search: Search) -> str:
    """The console line naming a search's best trial, its objective and true-signed value.

    Args:
        parent_run_id: the search's parent run.
        best: its best trial.
        search: the search.

    Returns:
        e.g. ``mpcil: sweep parent run <id>: best trial run <id> (job 1 NN-MPC SL δ̇ 12.3:
        lookahead.d_la=12.3): cl_likelihood = 1.39 (maximize, best of 2 trials; OptunaSweeper
        saw -1.39: it minimizes)``.
    """
    job = best.job
    what = f"job {job.get('job')} {job.get('label') or job.get('row') or ''}".strip()
    params = _trial_params(job, search.space)
    if params:
        what += ": " + " ".join(params)
    line = (
        f"mpcil: sweep parent run {parent_run_id}: best trial run {best.run_id} ({what}): "
        f"{search.metric} = {best.value:.6g} ({search.direction}, best of {best.trials} "
        f"trial{'s' if best.trials != 1 else ''}"
    )
    if search.negated:
        line += f"; {search.sweeper} saw {-best.value:.6g}: it {search.sweeper_direction}s"
    return line + ")"
