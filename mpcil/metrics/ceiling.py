"""The noise ceiling: what human laps the metrics have not seen score against the demonstrations.

A policy row is one closed-loop lap judged against the demonstrations (paper sec. 4.4). Its
ceiling is what one lap of a human scores with the same metric code: (a) held-out laps of the
run's driver (the same driver parameters, fresh lap noise) and (b) laps of other drivers of
the same population (other driver seeds), each lap judged alone, as a policy's lap is, against
the run's demonstrations. The Human row's job logs them under ``ceiling/`` and
``python -m mpcil.table`` prints them as the Human (held-out) rows (docs/metrics.md).

    values = noise_ceiling(demos, drive, laps=10, drivers=4)
    values["ceiling/same_driver_cl_w1"], values["ceiling/population_cl_likelihood"]

``drive(seed, n_laps)`` returns the demonstrations of driver ``seed`` (anything with
``.laps``); :meth:`mpcil.demos.sources.SyntheticDemos.with_seed` makes them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from mpcil.metrics.context import MetricContext
from mpcil.metrics.registry import compute
from mpcil.metrics.wasserstein import station_w1

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory
    from mpcil.demos.base import Demonstrations

__all__ = [
    "CEILING_METRICS",
    "PREFIX",
    "SETS",
    "heldout_seed",
    "population_seeds",
    "score_laps",
    "noise_ceiling",
]

CEILING_METRICS = ("cl_likelihood", "cl_w1", "off_road", "lateral_jerk", "lateral_deviation", "srr")
"""The registered metrics a held-out lap is scored with: Table 1's closed-loop columns and
``cl_w1`` (``ol_error`` needs a policy)."""

PREFIX = "ceiling/"
SETS = ("same_driver", "population")
"""The two ceilings: held-out laps of the run's driver, laps of other drivers."""

SPREAD = ("cl_likelihood", "cl_w1")
"""Metrics whose spread over the held-out laps is logged too (``<set>_<metric>_lap_std``)."""

_HELDOUT_SPAWN_KEY = 1


def heldout_seed(seed: int) -> int:
    """The seed of the held-out laps of driver ``seed``: numpy's ``SeedSequence(seed)`` child
    with spawn key 1 (an independent stream, never a small driver seed of a study).

    Args:
        seed: the driver's seed (``demos.seed``).

    Returns:
        A seed in ``[0, 2^32)`` other than ``seed``.
    """
    state = np.random.SeedSequence(int(seed), spawn_key=(_HELDOUT_SPAWN_KEY,)).generate_state(1)
    out = int(state[0])
    return out if out != int(seed) else (out + 1) % 2**32


def population_seeds(seed: int, drivers: int) -> list[int]:
    """The other drivers of the population: the first ``drivers`` seeds 0, 1, ... except ``seed``.

    For the 5 demonstration seeds 0-4 of a crossed study and ``drivers=4``, each driver's
    population is the other four.

    Args:
        seed: the run's driver seed.
        drivers: how many other drivers, >= 0.

    Returns:
        The seeds, increasing.
    """
    if drivers < 0:
        raise ValueError(f"drivers must be >= 0, got {drivers}")
    return [s for s in range(drivers + 1) if s != int(seed)][:drivers]


def score_laps(
    laps: Sequence[Trajectory], demos: Demonstrations, names: Sequence[str] = CEILING_METRICS
) -> list[dict[str, float]]:
    """Each lap scored alone against ``demos`` by the registered metrics ``names``.

    Args:
        laps: the held-out laps (:class:`mpcil.core.trajectory.Trajectory`).
        demos: the demonstrations they are judged against (``.laps``).
        names: registered metric names.

    Returns:
        One ``metrics.compute`` dict per lap.
    """
    return [compute(MetricContext([lap], demos), names) for lap in laps]


def _summary(name: str, laps: Sequence[Trajectory], demos: Demonstrations) -> dict[str, float]:
    key = f"{PREFIX}{name}"
    scores = score_laps(laps, demos)
    if not scores:
        nan = float("nan")
        out = {f"{key}_{k}": nan for k in compute_keys()}
        out.update({f"{key}_{m}_lap_std": nan for m in SPREAD})
        return {**out, f"{key}_joint_cl_w1": nan, f"{key}_laps": 0.0}
    out = {f"{key}_{k}": float(np.mean([s[k] for s in scores])) for k in scores[0]}
    out.update({f"{key}_{m}_lap_std": float(np.std([s[m] for s in scores])) for m in SPREAD})
    out[f"{key}_joint_cl_w1"] = station_w1(laps, demos.laps)
    out[f"{key}_laps"] = float(len(scores))
    return out


def compute_keys() -> list[str]:
    """The logged keys of :data:`CEILING_METRICS`, in order.

    Returns:
        The keys, ``lateral_jerk_mean``, ``lateral_jerk_std``, ... (a mean and a std for the
        metrics that are a lap's mean and spread).
    """
    keys = []
    for name in CEILING_METRICS:
        if name in ("lateral_jerk", "lateral_deviation"):
            keys += [f"{name}_mean", f"{name}_std"]
        else:
            keys.append(name)
    return keys


def noise_ceiling(
    demos: Demonstrations,
    drive: Callable[[int, int], Demonstrations],
    seed: int,
    laps: int = 10,
    drivers: int = 4,
) -> dict[str, float]:
    """The ceiling metrics of the driver ``seed`` whose demonstrations are ``demos``.

    Per set (``same_driver``: ``laps`` fresh laps of seed :func:`heldout_seed`;
    ``population``: ``len(demos.laps)`` laps of each seed of :func:`population_seeds`), each
    lap is scored alone with :data:`CEILING_METRICS` against ``demos`` and the mean over the
    laps is logged as ``ceiling/<set>_<key>``, with ``ceiling/<set>_<metric>_lap_std`` (the
    spread over laps, ddof 0) for CL and ``cl_w1``, ``ceiling/<set>_joint_cl_w1`` (all laps of
    the set judged together) and ``ceiling/<set>_laps`` (how many). A set of no laps is NaN;
    neither set: no metrics.

    Args:
        demos: the run's demonstrations (``.laps``).
        drive: ``drive(seed, n_laps)``: the demonstrations of another seed of the same driver.
        seed: the run's driver seed (``demos.seed``).
        laps: held-out laps of the same driver, >= 0.
        drivers: other drivers, >= 0.

    Returns:
        The ``ceiling/`` metrics (``{}`` if ``laps`` and ``drivers`` are 0).
    """
    if laps < 0 or drivers < 0:
        raise ValueError(f"ceiling laps and drivers must be >= 0, got {laps} and {drivers}")
    if laps == 0 and drivers == 0:
        return {}
    same = list(drive(heldout_seed(seed), laps).laps) if laps else []
    n_laps = len(demos.laps)
    others = [lap for s in population_seeds(seed, drivers) for lap in drive(s, n_laps).laps]
    out = _summary("same_driver", same, demos)
    out.update(_summary("population", others, demos))
    out[f"{PREFIX}population_drivers"] = float(drivers)
    return out
