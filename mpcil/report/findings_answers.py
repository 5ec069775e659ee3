"""Q2-Q4 answered on a condition's runs (the questions: :mod:`mpcil.report.findings_questions`).

Q2 reads the runs that have ``heldout/`` metrics of one held-out road (:func:`q2`), Q3 compares
the findings already evaluated on each driver family's runs (:func:`q3`), Q4 is a finding on the
condition's observations (:func:`q4`). A question without its runs is ``no runs`` and names the
study that makes them (:data:`STUDY`). Plain Python, no MLflow.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

from mpcil.report.findings_observations import observations, row_order, score_column
from mpcil.report.findings_questions import (
    NO_RUNS,
    Q2,
    Q3,
    Q4,
    QuestionResult,
    compare_families,
    q3_verdict,
    rank_agreement,
)
from mpcil.report.findings_rules import CL, FindingResult, Observations, evaluate
from mpcil.report.findings_stats import StatsConfig
from mpcil.report.table_rows import DRIVER_PARAM, RunRecord
from mpcil.report.table_select import HELDOUT, pick_road

__all__ = ["STUDY", "FamilyReading", "q2", "q3", "q4"]

STUDY = "python -m mpcil.run -m experiment=generalisation"
"""The command that makes the runs of Q2-Q4 (docs/findings.md)."""


def _road_text(use: Sequence[RunRecord], kept: Sequence[RunRecord]) -> str:
    """The held-out road Q2 reads, and how many runs on another road it leaves out."""
    p = kept[-1].params
    road = (
        f"track={p.get('track', 'paper')}, eval_track={p.get('eval_track', '?')}, "
        f"eval_track_seed={p.get('eval_track_seed', 'none')}"
    )
    ids = {r.run_id for r in kept}
    other = sum(
        1 for r in use if r.run_id not in ids and any(k.startswith(HELDOUT) for k in r.metrics)
    )
    if other:
        road += f"; {other} run(s) on another road left out"
    return road


def _pairs(
    obs: Observations, rows: Sequence[str], metric: str, held_metric: str
) -> dict[str, list[tuple[float, float]]]:
    """Per row, each run's (training road, held-out road) values where both are finite."""
    pairs = {}
    for row in rows:
        vals = [(run.get(metric), run.get(held_metric)) for run in obs.values[row].values()]
        pairs[row] = [
            (float(a), float(b))
            for a, b in vals
            if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
        ]
    return pairs


def q2(use: Sequence[RunRecord], stats: StatsConfig) -> QuestionResult:
    """Q2 on the condition's runs that have ``heldout/`` metrics, of one held-out road.

    Args:
        use: the condition's runs (its design's).
        stats: the statistics' settings; the score is a second clause when the runs have it.

    Returns:
        The rank agreement of the rows' CL (and score) on the two roads, or ``no runs``.
    """
    q = QuestionResult(Q2.key, Q2.title, Q2.claim, Q2.source, NO_RUNS, "")
    try:
        held, _ = pick_road(use, "heldout")
    except ValueError:
        q.why = f"no run has {HELDOUT} metrics; make them: {STUDY}"
        return q
    ids = {r.run_id for r in held}
    kept = [r for r in use if r.run_id in ids]
    q.road = _road_text(use, kept)
    obs = observations(kept)
    rows = sorted((r for r in obs.values if r not in obs.seed_free), key=row_order)
    has_score = any(f"{HELDOUT}{stats.score}" in r.metrics for r in kept)
    for metric in [CL, stats.score] if has_score else [CL]:
        held_metric = f"{HELDOUT}{metric}"
        pairs = _pairs(obs, rows, metric, held_metric)
        q.ranks.append(rank_agreement(pairs, metric, held_metric, stats))
    q.verdict, q.why = q.ranks[0].verdict, q.ranks[0].why
    return q


def q4(obs: Observations, stats: StatsConfig) -> QuestionResult:
    """Q4 on the condition's runs: a finding (:data:`Q4`), or no runs without its rows.

    Args:
        obs: the condition's observations.
        stats: the statistics' settings.

    Returns:
        The finding's result and its second column, or ``no runs`` naming the absent rows.
    """
    q = QuestionResult(Q4.key, Q4.title, Q4.claim, Q4.source, NO_RUNS, "")
    absent = [r for r in Q4.rows() if not obs.has_row(r) and r not in obs.missing_why]
    if absent:
        q.why = f"no FINISHED runs of {', '.join(absent)}; make them: {STUDY}"
        return q
    q.finding = evaluate(Q4, obs, stats)
    second, _ = score_column(obs, [Q4], stats)
    q.score = second[0]
    q.verdict, q.why = q.finding.verdict, q.finding.why
    return q


class FamilyReading(NamedTuple):
    """The findings of one driver family's runs of a condition (what Q3 compares)."""

    n_runs: int
    results: list[FindingResult]
    score: list[FindingResult | None]


def q3(readings: Mapping[str, FamilyReading]) -> QuestionResult:
    """Q3: the findings on each other driver family's runs, against the reference family's.

    Args:
        readings: driver family -> its findings, the reference family first (the one the
            findings read), then the others that have runs of the condition.

    Returns:
        Per finding whether the families' verdicts agree, or ``no runs`` with one family only.
    """
    q = QuestionResult(Q3.key, Q3.title, Q3.claim, Q3.source, NO_RUNS, "")
    main = next(iter(readings))
    q.families = [(family, r.n_runs) for family, r in readings.items()]
    if len(readings) < 2:
        q.why = (
            f"only {DRIVER_PARAM}={main} runs; make the second family's: {STUDY} "
            f"{DRIVER_PARAM}=NAME"
        )
        return q
    results = {family: r.results for family, r in readings.items()}
    score = {family: r.score for family, r in readings.items()}
    q.agreements = compare_families(results, score)
    q.verdict, q.why = q3_verdict(q.agreements)
    return q
