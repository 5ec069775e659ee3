"""A condition's runs as the findings read them: seed keys, the newest run per key, the design.

Per row, training seed and demonstration seed the newest FINISHED run counts
(:func:`observations`); the runs are read on one design (:func:`in_design`, paired or crossed
seeds, :mod:`mpcil.report.findings_design`), over which each row's variance is split between the
driver and the initialisation (:func:`splits`), and every finding that reads the CL likelihood is
evaluated a second time on a distributional score (:func:`score_column`). Rows are listed in the
paper's order (:func:`row_order`). Plain Python, no MLflow.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mpcil.report.findings_design import CROSSED, Design, Split, design_of, variance_split
from mpcil.report.findings_rules import (
    ROW,
    AbsDiff,
    Finding,
    FindingResult,
    Metric,
    Observations,
    SeedKey,
    Term,
    evaluate_all,
    score_variant,
)
from mpcil.report.findings_stats import StatsConfig
from mpcil.report.table_rows import RunRecord

__all__ = [
    "in_design",
    "observations",
    "row_order",
    "score_column",
    "seed_free",
    "seed_key",
    "splits",
]

_ORDER = list(ROW.values())


def row_order(row: str) -> tuple[int, str]:
    """Sort key of a row: the paper's rows in their order (:data:`ROW`), then others by name.

    Args:
        row: a row preset name.

    Returns:
        Its place among the known rows (after all of them when unknown) and its name.
    """
    return (_ORDER.index(row) if row in _ORDER else len(_ORDER), row)


def seed_key(rec: RunRecord) -> SeedKey:
    """(training seed, demonstration seed) of a run (``file`` demonstrations: ``file``).

    Args:
        rec: a tracked row run; its ``seed`` and ``demos_seed`` params are read (``"0"`` when
            absent).

    Returns:
        The two seeds as strings, the key under which runs of one row are paired.
    """
    return (str(rec.params.get("seed", "0")), str(rec.params.get("demos_seed", "0")))


def seed_free(records: Sequence[RunRecord]) -> frozenset[str]:
    """The rows of ``records`` whose runs do not depend on the training seed.

    Args:
        records: row runs.

    Returns:
        The rows run with ``policy=human`` (the Human row: matched on the driver only).
    """
    return frozenset(r.row for r in records if r.params.get("policy") == "human")


def observations(records: Sequence[RunRecord]) -> Observations:
    """The newest run per row and seed key, as metric values (older ones noted).

    Args:
        records: FINISHED row runs, in any order; for a repeated (row, seed key) the run with
            the latest start (then end) time wins.

    Returns:
        The metric values per row and seed key, with the human row treated as seed-free and
        the count of superseded runs in its ``notes``.
    """
    values: dict[str, dict[SeedKey, dict[str, float]]] = {}
    ids: dict[str, dict[SeedKey, str]] = {}
    superseded = 0
    for rec in sorted(records, key=lambda r: (r.start_time, r.end_time)):
        superseded += seed_key(rec) in values.get(rec.row, {})
        values.setdefault(rec.row, {})[seed_key(rec)] = dict(rec.metrics)
        ids.setdefault(rec.row, {})[seed_key(rec)] = rec.run_id
    obs = Observations(values, seed_free(records) | {"human"}, ids)
    if superseded:
        obs.notes["superseded"] = (
            f"{superseded} older run(s) of the same row and seeds left out (the newest counts)"
        )
    return obs


def in_design(
    use: Sequence[RunRecord], seed_free_rows: frozenset[str]
) -> tuple[list[RunRecord], Design]:
    """The runs of a condition's design, and the design (left-out runs named).

    Args:
        use: the condition's FINISHED runs.
        seed_free_rows: the rows matched on the demonstration seed only.

    Returns:
        The runs the design keeps, and the design (:func:`mpcil.report.findings_design.design_of`).
    """
    keys: dict[str, set[SeedKey]] = {}
    for rec in use:
        keys.setdefault(rec.row, set()).add(seed_key(rec))
    design = design_of(keys, seed_free_rows)
    kept = [r for r in use if design.in_design(seed_key(r), r.row in seed_free_rows)]
    return kept, design


def _metric_terms(term: Term) -> list[Metric]:
    if isinstance(term, Metric):
        return [term]
    if isinstance(term, AbsDiff):
        return _metric_terms(term.a) + _metric_terms(term.b)
    return []


def _row_metrics(findings: Sequence[Finding]) -> dict[str, list[str]]:
    """Row -> the metrics the findings' clauses read from it (diagnostics aside)."""
    out: dict[str, set[str]] = {}
    for f in findings:
        for c in f.clauses:
            for t in _metric_terms(c.left) + _metric_terms(c.right):
                out.setdefault(t.row, set()).add(t.metric)
    return {r: sorted(ms) for r, ms in out.items()}


def splits(obs: Observations, design: Design, findings: Sequence[Finding]) -> list[Split]:
    """Per row and metric its findings read, the variance split over the crossed grid.

    Args:
        obs: the condition's observations.
        design: their design; only a crossed one is split.
        findings: the findings whose clauses name the rows and metrics.

    Returns:
        One split per row and metric with enough runs, rows in :func:`row_order`; empty unless
        the design is crossed.
    """
    if design.kind != CROSSED:
        return []
    out = []
    rows = _row_metrics(findings)
    for row in sorted(rows, key=row_order):
        for metric in rows[row]:
            vals = {}
            for s in design.seeds:
                for d in design.demos:
                    v = obs.get(row, metric, (s, d))  # the Human row: matched on the driver
                    if v is not None and math.isfinite(v):
                        vals[(s, d)] = v
            split = variance_split(row, metric, vals, design.seeds, design.demos)
            if split is not None:
                out.append(split)
    return out


def score_column(
    obs: Observations, findings: Sequence[Finding], stats: StatsConfig
) -> tuple[list[FindingResult | None], str]:
    """The second verdict column: each finding that reads CL, on the score ``stats.score``.

    Args:
        obs: the condition's observations.
        findings: the findings of the first column.
        stats: the statistics' settings (its ``score`` and ``score_direction``).

    Returns:
        Per finding its score variant's result (None for a finding that does not read CL), and
        why the column is empty when no run has the score ("" otherwise).
    """
    variants = [
        score_variant(f, stats.score, stats.score_direction == "minimize") for f in findings
    ]
    has = any(stats.score in run for runs in obs.values.values() for run in runs.values())
    if not has:
        note = (
            f"{stats.score}: not in these runs; add it: "
            f"python -m mpcil.recompute --metrics {stats.score}"
        )
        return [None] * len(findings), note
    out: list[FindingResult | None] = []
    for v in variants:
        out.append(None if v is None else evaluate_all(obs, [v], stats)[0])
    return out, ""
