"""Which runs a condition's findings read (paired or crossed seeds), and each row's variance
split between the driver and the initialisation.

A run is keyed by (training seed, demonstration seed). The seeds are **paired** when training
seed i always comes with demonstration seed i (one driver per initialisation: the two are
confounded), **crossed** when every training seed of a set S meets every demonstration seed
of a set D (S x D runs per row). A store may hold both (a crossed study beside older paired
sweeps): the crossed grid is then the design and the runs outside it are left out, each named
with why, so that every row is read on the same runs.

The variance split is the two-way random-effects model without replication,
``y_sd = mu + a_s + b_d + e_sd`` (``a``: the initialisation, variance ``var_seed``; ``b``: the
driver, ``var_driver``; ``e``: their interaction and the noise, which one run per cell cannot
tell apart), estimated by the ANOVA method of moments on the complete grid: with the mean
squares ``MS_S``, ``MS_D`` and ``MS_E`` on ``S - 1``, ``D - 1`` and ``(S - 1)(D - 1)`` degrees
of freedom, ``var_seed = (MS_S - MS_E) / D``, ``var_driver = (MS_D - MS_E) / S`` and
``var_resid = MS_E``, a negative estimate set to 0 (Searle, Casella and McCulloch, *Variance
Components*, 1992, sec. 4.2; docs/findings.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["CROSSED", "PAIRED", "Design", "Split", "design_of", "variance_split"]

SeedKey = tuple[str, str]
CROSSED, PAIRED, GRID, OTHER, NONE = "crossed", "paired", "grid", "other", "none"


def _order(x: str) -> tuple[int, str]:
    return (len(x), x)


def _set(xs: Sequence[str] | set[str]) -> str:
    return "{" + ", ".join(sorted(xs, key=_order)) + "}"


@dataclass
class Design:
    """The seeds of a condition's runs, what was left out and what is missing.

    Attributes:
        kind: ``crossed``, ``paired``, ``grid`` (a complete product with one seed or one
            driver), ``other`` or ``none``.
        seeds: training seeds of the design (crossed: S).
        demos: demonstration seeds of the design (crossed: D).
        left_out: ``(row, key, why)`` of runs not read.
        missing: ``(row, key)`` of design cells a row has no FINISHED run for.
    """

    kind: str
    seeds: list[str]
    demos: list[str]
    left_out: list[tuple[str, SeedKey, str]] = field(default_factory=list)
    missing: list[tuple[str, SeedKey]] = field(default_factory=list)

    def in_design(self, key: SeedKey, seed_free: bool = False) -> bool:
        if self.kind != CROSSED:
            return True
        if seed_free:
            return key[1] in self.demos
        return key[0] in self.seeds and key[1] in self.demos

    def text(self) -> str:
        """One sentence: the design and why these runs."""
        s, d = _set(self.seeds), _set(self.demos)
        if self.kind == CROSSED:
            return (
                f"crossed: training seeds {s} x demonstration seeds {d}, "
                f"{len(self.seeds) * len(self.demos)} runs per row"
            )
        if self.kind == PAIRED:
            return (
                f"paired: training seed i with demonstration seed i, i in {s} (driver and "
                "initialisation confounded; no variance split)"
            )
        if self.kind == GRID and len(self.seeds) == len(self.demos) == 1:
            return (
                f"one run per row: training seed {self.seeds[0]}, demonstration seed "
                f"{self.demos[0]} (no variance split)"
            )
        if self.kind == GRID:
            return f"training seeds {s} x demonstration seeds {d} (no variance split)"
        if self.kind == NONE:
            return "no runs"
        return f"runs at training seeds {s} and demonstration seeds {d}, neither paired nor crossed"

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "text": self.text(),
            "seeds": self.seeds,
            "demos_seeds": self.demos,
            "left_out": [
                {"row": r, "run": f"{k[0]}/{k[1]}", "why": w} for r, k, w in self.left_out
            ],
            "missing": [{"row": r, "run": f"{k[0]}/{k[1]}"} for r, k in self.missing],
        }


def design_of(keys: Mapping[str, set[SeedKey]], seed_free: frozenset[str] | set[str]) -> Design:
    """The design of a condition's runs, from the seed keys of each row.

    Args:
        keys: row -> the (training seed, demonstration seed) keys of its runs.
        seed_free: rows matched on the demonstration seed alone (the Human row).

    Returns:
        The design: crossed if some training seeds S (at least 2) each meet the same
        demonstration seeds D (at least 2); the runs outside S x D are left out.
    """
    trained = {r: k for r, k in keys.items() if r not in seed_free and k}
    union = set().union(*trained.values()) if trained else set().union(*keys.values())
    if not union:
        return Design(NONE, [], [])
    seeds_of: dict[str, set[str]] = {}
    for s, d in union:
        seeds_of.setdefault(d, set()).add(s)
    demos = {d for d, ss in seeds_of.items() if len(ss) >= 2}
    seeds = {s for s, _ in union if len({d for t, d in union if t == s} & demos) >= 2}
    demos = {d for d in demos if len(seeds_of[d] & seeds) >= 2}
    all_s = sorted({s for s, _ in union}, key=_order)
    all_d = sorted({d for _, d in union}, key=_order)
    if len(seeds) >= 2 and len(demos) >= 2:
        design = Design(CROSSED, sorted(seeds, key=_order), sorted(demos, key=_order))
        grid = f"training seeds {_set(seeds)} x demonstration seeds {_set(demos)}"
        for row in sorted(keys):
            free = row in seed_free
            for key in sorted(keys[row], key=lambda k: (_order(k[0]), _order(k[1]))):
                if not design.in_design(key, free):
                    what = "; a paired run" if key[0] == key[1] and not free else ""
                    design.left_out.append((row, key, f"outside the crossed design ({grid}){what}"))
            if not free and keys[row]:
                for s in design.seeds:
                    for d in design.demos:
                        if (s, d) not in keys[row]:
                            design.missing.append((row, (s, d)))
        return design
    if len(union) >= 2 and all(s == d for s, d in union):
        design = Design(PAIRED, all_s, all_d)
    elif len(union) == len(all_s) * len(all_d):
        design = Design(GRID, all_s, all_d)
    else:
        design = Design(OTHER, all_s, all_d)
    for row in sorted(trained):
        for key in sorted(union - trained[row], key=lambda k: (_order(k[0]), _order(k[1]))):
            design.missing.append((row, key))
    return design


@dataclass
class Split:
    """A row's metric over a crossed grid: its mean and variance components.

    Attributes:
        row: the row; metric: the metric.
        n: runs in the complete grid used (``len(seeds) * len(demos)``).
        mean: grand mean.
        var_driver: variance that follows the demonstration seed (the driver).
        var_seed: variance that follows the training seed (the initialisation).
        var_resid: interaction and noise (not separable with one run per cell).
        note: demonstration seeds left out for a missing cell, or why there is no split.
    """

    row: str
    metric: str
    n: int
    mean: float
    var_driver: float
    var_seed: float
    var_resid: float
    seeds: list[str]
    demos: list[str]
    note: str = ""

    @property
    def total(self) -> float:
        return self.var_driver + self.var_seed + self.var_resid

    def share(self, part: float) -> float | None:
        return part / self.total if self.total > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "row": self.row,
            "metric": self.metric,
            "n": self.n,
            "mean": self.mean,
            "var_driver": self.var_driver,
            "var_seed": self.var_seed,
            "var_resid": self.var_resid,
            "share_driver": self.share(self.var_driver),
            "share_seed": self.share(self.var_seed),
            "share_resid": self.share(self.var_resid),
            "seeds": self.seeds,
            "demos_seeds": self.demos,
            "note": self.note,
        }


def components(grid: np.ndarray) -> tuple[float, float, float]:
    """``(var_driver, var_seed, var_resid)`` of a complete grid ``y[seed, driver]``.

    Args:
        grid: shape (S, D), S and D >= 2, one value per cell.

    Returns:
        The ANOVA (method of moments) estimates, negative ones set to 0.
    """
    y = np.asarray(grid, dtype=float)
    n_s, n_d = y.shape
    mu = y.mean()
    by_seed, by_driver = y.mean(axis=1), y.mean(axis=0)
    ms_s = n_d * float(np.sum((by_seed - mu) ** 2)) / (n_s - 1)
    ms_d = n_s * float(np.sum((by_driver - mu) ** 2)) / (n_d - 1)
    resid = y - by_seed[:, None] - by_driver[None, :] + mu
    ms_e = float(np.sum(resid**2)) / ((n_s - 1) * (n_d - 1))
    return max(0.0, (ms_d - ms_e) / n_s), max(0.0, (ms_s - ms_e) / n_d), ms_e


def variance_split(
    row: str,
    metric: str,
    values: Mapping[SeedKey, float],
    seeds: Sequence[str],
    demos: Sequence[str],
) -> Split | None:
    """The variance split of one row's metric over the crossed grid ``seeds x demos``.

    A demonstration seed with a missing cell is left out (named in ``note``); None when fewer
    than 2 training seeds or 2 demonstration seeds remain.
    """
    keep = [d for d in demos if all((s, d) in values for s in seeds)]
    dropped = [d for d in demos if d not in keep]
    if len(seeds) < 2 or len(keep) < 2:
        return None
    grid = np.array([[values[(s, d)] for d in keep] for s in seeds], dtype=float)
    if not np.all(np.isfinite(grid)):
        return None
    var_d, var_s, var_e = components(grid)
    note = f"demonstration seeds {_set(dropped)} left out: a missing run" if dropped else ""
    return Split(
        row, metric, grid.size, float(grid.mean()), var_d, var_s, var_e, list(seeds), keep, note
    )
