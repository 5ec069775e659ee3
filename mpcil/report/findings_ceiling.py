"""Each row against the noise ceiling: is it told apart from a lap the human never showed?

The Human row's runs log the noise ceiling (:mod:`mpcil.metrics.ceiling`): what laps of the
same driver that the metrics have not seen (``same_driver``) and laps of other drivers of the
population (``population``) score against the demonstrations, with the same metric code as the
policies' closed loops. A row is compared with a ceiling as a clause of the findings is, on the
differences over runs matched by demonstration seed (the ceiling depends on the driver only):

    cl_w1[row] > ceiling/same_driver_cl_w1[human]

reads "the row's closed loop is further from the human, in W1, than a held-out lap of its own
driver". Its verdict says which of three a row is: **worse** than the ceiling (holds: told
apart from the human), **better** than it (fails: it scores better than a lap of a human
does, which for one deterministic lap, with CL and with W1 alike, is the mark of a car that
drives the average), or **within** the noise (undetermined). The statistics are the findings' own
(:func:`mpcil.report.findings_rules.evaluate_clause`); nothing here is a verdict on a claim of
the paper. docs/findings.md, "The noise ceiling".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mpcil.report.findings_observations import row_order
from mpcil.report.findings_rules import (
    FAILS,
    HOLDS,
    ClauseResult,
    Metric,
    Observations,
    evaluate_clause,
    gt,
    lt,
)
from mpcil.report.findings_stats import StatsConfig

__all__ = [
    "CEILING_SETS",
    "CeilingResult",
    "ceiling_levels",
    "ceiling_markdown",
    "ceiling_results",
    "ceiling_text",
]

CEILING_SETS: tuple[tuple[str, str], ...] = (
    ("same_driver", "held-out laps of the same driver"),
    ("population", "laps of other drivers"),
)
"""The ceilings the Human row logs (``ceiling/<set>_<metric>``) and what each is."""
HUMAN = "human"
WORSE, BETTER, WITHIN = "worse", "better", "within"
NAN = float("nan")
_PLACE = {HOLDS: WORSE, FAILS: BETTER}


@dataclass
class CeilingResult:
    """One row against one ceiling on one metric.

    Attributes:
        row: the row's preset name.
        metric: the metric compared (``cl_likelihood`` or ``cl_w1``).
        ceiling: the ceiling set (a key of :data:`CEILING_SETS`).
        place: ``worse`` than the ceiling (told apart from the human), ``better`` than it, or
            ``within`` (inside the noise, or too few runs for a verdict).
        clause: the clause's result (effect, interval, n, the numbers).
    """

    row: str
    metric: str
    ceiling: str
    place: str
    clause: ClauseResult

    def as_dict(self) -> dict[str, Any]:
        return {
            "row": self.row,
            "metric": self.metric,
            "ceiling": self.ceiling,
            "place": self.place,
            **self.clause.as_dict(),
        }


def _key(ceiling: str, metric: str) -> str:
    """The Human row's metric that logs ``ceiling`` on ``metric``."""
    return f"ceiling/{ceiling}_{metric}"


def ceiling_results(
    obs: Observations,
    stats: StatsConfig,
    metrics: Sequence[tuple[str, str]] = (("cl_likelihood", "maximize"), ("cl_w1", "minimize")),
) -> list[CeilingResult]:
    """Every trained row of ``obs`` against each ceiling the Human row logged.

    Args:
        obs: the condition's runs (the Human row's runs carry ``ceiling/*``).
        stats: the findings' interval, resamples, level and seed.
        metrics: (metric, direction) pairs; ``minimize``: lower is more human-like.

    Returns:
        One result per row, metric and ceiling, in row order; empty when the Human row has no
        ceiling (runs made before it, or ``demos=file``).
    """
    human = obs.values.get(HUMAN, {})
    logged = set().union(*(set(v) for v in human.values())) if human else set()
    out: list[CeilingResult] = []
    rows = sorted((r for r in obs.values if r not in obs.seed_free), key=row_order)
    for row in rows:
        for metric, direction in metrics:
            worse = gt if direction == "minimize" else lt  # the row scores worse than the ceiling
            for name, _ in CEILING_SETS:
                key = _key(name, metric)
                if key not in logged:
                    continue
                clause = worse(Metric(row, metric), Metric(HUMAN, key))
                result = evaluate_clause(clause, obs, stats)
                out.append(
                    CeilingResult(row, metric, name, _PLACE.get(result.verdict, WITHIN), result)
                )
    return out


def ceiling_levels(
    obs: Observations, metrics: Sequence[str] = ("cl_likelihood", "cl_w1")
) -> list[str]:
    """The ceilings themselves: per set and metric, the mean over the Human row's runs and
    their range (one line each; none without a ceiling)."""
    human = obs.values.get(HUMAN, {})
    lines = []
    for name, what in CEILING_SETS:
        parts = []
        for metric in metrics:
            key = _key(name, metric)
            vals = [float(run[key]) for run in human.values() if math.isfinite(run.get(key, NAN))]
            if vals:
                mean = sum(vals) / len(vals)
                parts.append(f"{metric} {mean:.3g} (runs {min(vals):.3g}-{max(vals):.3g})")
        if parts:
            lines.append(f"{name} ({what}, {len(human)} Human run(s)): " + ", ".join(parts))
    return lines


def _interval(c: ClauseResult) -> str:
    e = c.evidence
    if e.effect is None:
        return "-"
    if e.low is None or e.high is None:
        return f"{e.effect:+.3g} (n={e.n})"
    return f"{e.effect:+.3g} [{e.low:+.3g}, {e.high:+.3g}] (n={e.n})"


def _table(results: Sequence[CeilingResult]) -> tuple[list[str], list[list[str]]]:
    cols = sorted({(r.metric, r.ceiling) for r in results})
    head = ["row"] + [f"{metric} vs {ceiling}" for metric, ceiling in cols]
    by_row: dict[str, dict[tuple[str, str], CeilingResult]] = {}
    for r in results:
        by_row.setdefault(r.row, {})[(r.metric, r.ceiling)] = r
    rows = []
    for row, cells in by_row.items():
        rows.append(
            [row]
            + [
                f"{cells[c].place}: {_interval(cells[c].clause)}" if c in cells else "-"
                for c in cols
            ]
        )
    return head, rows


INTRO = (
    "noise ceiling: each row's score minus the Human row's ceiling of the same driver seed "
    "(effect [interval] (n)); worse: told apart from a human lap, better: scores better than "
    "a human lap does (more average, not more human), within: inside the noise"
)


def ceiling_text(results: Sequence[CeilingResult]) -> list[str]:
    """The comparison as aligned text lines (nothing when no ceiling was logged)."""
    if not results:
        return []
    head, rows = _table(results)
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return [INTRO, fmt.format(*head), *(fmt.format(*r) for r in rows)]


def ceiling_markdown(results: Sequence[CeilingResult]) -> list[str]:
    """The comparison as a Markdown table with its explanation (nothing without a ceiling)."""
    if not results:
        return []
    head, rows = _table(results)
    return [
        f"**{INTRO[0].upper()}{INTRO[1:]}.**",
        "",
        "| " + " | ".join(head) + " |",
        "|---" * len(head) + "|",
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]
