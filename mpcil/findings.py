"""The paper's findings checked on the tracked runs: claim, numbers, verdict (an app).

    python -m mpcil.findings                              # after experiment=table1
    python -m mpcil.findings --by condition               # after experiment=sensitivity
    python -m mpcil.findings --sweep latest --format markdown
    python -m mpcil.findings --where budget=paper --format json --plots docs/findings
    python -m mpcil.findings --level 0.9 --resamples 1999 --interval percentile

Reads the FINISHED row runs of an MLflow experiment as :mod:`mpcil.table` does (``--where``
filters, never mixing budgets, plants or backends), keeps the newest run per row, training seed
and demonstration seed, reads them on one design (paired or crossed seeds,
:mod:`mpcil.report.findings_design`: the runs left out are named with why) and evaluates the
predicates of :mod:`mpcil.report.findings_rules` on the paired differences over runs (bootstrap
interval and sign test, :mod:`mpcil.report.findings_stats`; their settings are the ``findings`` node
of conf/config.yaml, overridden by the options). Every finding that reads the CL likelihood
is evaluated a second time on a distributional score (``findings.score``), and each row's
variance is split between the driver and the initialisation on a crossed design. Runs carry a ``condition`` param (the sensitivity study's factor; ``baseline`` by default):
one condition is reported at a time, or all of them as a matrix with ``--by condition``. In a
condition, a row that has no run at all (the factor does not change it: e.g. ``sc_raw`` only
runs the SC rows) is read from ``condition=baseline``, and the report says so; a row with only
FAILED, KILLED or RUNNING runs is missing. After the findings, each condition reports Q2-Q4
(:mod:`mpcil.report.findings_questions`): the rows' CL ranking on the held-out road against the
training road, each verdict per driver family (the param ``demos.driver``; the findings
themselves read the default family, :data:`DEFAULT_DRIVER`), and DAgger against BC at equal
labels; a question without its runs is ``no runs``. A sweep logs its report to its parent run
when it ends (:func:`log_to_parent`); ``--sweep`` rereads one sweep's runs and logs there again.
See docs/findings.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpcil import table
from mpcil.config.where import check_where
from mpcil.report.findings_ceiling import (
    CeilingResult,
    ceiling_levels,
    ceiling_markdown,
    ceiling_results,
    ceiling_text,
)
from mpcil.report.findings_design import CROSSED, Design, Split, design_of, variance_split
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
from mpcil.report.findings_rules import (
    CL,
    FAILS,
    FINDINGS,
    HOLDS,
    ROW,
    UNDETERMINED,
    AbsDiff,
    ClauseResult,
    Finding,
    FindingResult,
    Metric,
    Observations,
    SeedKey,
    Term,
    evaluate,
    evaluate_all,
    score_variant,
)
from mpcil.report.findings_stats import StatsConfig
from mpcil.tracking import (
    KIND_ROW,
    KIND_SWEEP,
    TAG_KIND,
    TAG_PARENT,
    Tracker,
    TrackingError,
    quiet_run_urls,
    with_retry,
)
from mpcil.tracking.store import open_store

__all__ = [
    "DEFAULT_DRIVER",
    "DRIVER_PARAM",
    "ConditionReport",
    "Report",
    "build_report",
    "driver_of",
    "format_report",
    "log_to_parent",
    "main",
    "observations",
    "seed_key",
    "stats_defaults",
]

FORMATS = ("text", "markdown", "json", "html")
REPORT_MD, REPORT_JSON, REPORT_HTML = "findings.md", "findings.json", "findings.html"
PLOT_DIR = "findings"
"""Artifact directory of the forest plots in a sweep's parent run."""


def seed_key(rec: table.RunRecord) -> SeedKey:
    """(training seed, demonstration seed) of a run (``file`` demonstrations: ``file``).

    Args:
        rec: a tracked row run; its ``seed`` and ``demos_seed`` params are read (``"0"`` when
            absent).

    Returns:
        The two seeds as strings, the key under which runs of one row are paired.
    """
    return (str(rec.params.get("seed", "0")), str(rec.params.get("demos_seed", "0")))


DRIVER_PARAM = table.DRIVER_PARAM
DEFAULT_DRIVER = table.DEFAULT_DRIVER
driver_of = table.driver_of


def _seed_free(records: Sequence[table.RunRecord]) -> frozenset[str]:
    return frozenset(r.row for r in records if r.params.get("policy") == "human")


def stats_defaults() -> StatsConfig:
    """The ``findings`` node of the packaged conf/config.yaml (the app's defaults).

    Returns:
        The statistics settings (interval method, resamples, level, rng seed, score) that
        :func:`build_report` uses when none are given.

    Raises:
        ValueError: a bad value or an unknown key in that node.
    """
    import yaml

    from mpcil.config.preflight import CONFIG_DIR

    node = yaml.safe_load((CONFIG_DIR / "config.yaml").read_text()).get("findings") or {}
    return StatsConfig.from_mapping(node)


def observations(records: Sequence[table.RunRecord]) -> Observations:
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
    obs = Observations(values, _seed_free(records) | {"human"}, ids)
    if superseded:
        obs.notes["superseded"] = (
            f"{superseded} older run(s) of the same row and seeds left out (the newest counts)"
        )
    return obs


@dataclass
class ConditionReport:
    """The findings of one condition, where its rows came from, its design and variance split.

    ``score`` holds the second verdict column (the findings that read CL, on the score
    ``StatsConfig.score``; None for the others), ``score_note`` why it is empty if it is.
    """

    condition: str
    group: str
    results: list[FindingResult]
    inherited: list[str] = field(default_factory=list)
    run_ids: list[str] = field(default_factory=list)
    n_runs: int = 0
    design: Design = field(default_factory=lambda: Design("none", [], []))
    splits: list[Split] = field(default_factory=list)
    score: list[FindingResult | None] = field(default_factory=list)
    score_note: str = ""
    notes: list[str] = field(default_factory=list)
    ceiling: list[CeilingResult] = field(default_factory=list)
    ceiling_levels: list[str] = field(default_factory=list)
    questions: list[QuestionResult] = field(default_factory=list)
    """Q2, Q3 and Q4 on this condition's runs (:mod:`mpcil.report.findings_questions`)."""

    def as_dict(self) -> dict[str, Any]:
        """The condition's report as JSON-ready values (the ``conditions`` of findings.json).

        Returns:
            Its design, notes, variance split, findings, second-column score findings, noise
            ceiling and Q2-Q4 answers, keyed as in findings.json.
        """
        return {
            "condition": self.condition,
            "group": self.group,
            "rows_from_baseline": self.inherited,
            "n_runs": self.n_runs,
            "run_ids": self.run_ids,
            "design": self.design.as_dict(),
            "notes": self.notes,
            "variance_split": [s.as_dict() for s in self.splits],
            "findings": [r.as_dict() for r in self.results],
            "score_note": self.score_note,
            "score_findings": [None if r is None else r.as_dict() for r in self.score],
            "noise_ceiling": {
                "levels": self.ceiling_levels,
                "rows": [c.as_dict() for c in self.ceiling],
            },
            "questions": [q.as_dict() for q in self.questions],
        }


@dataclass
class Report:
    """Findings per condition (one entry unless ``--by condition``), and what was read."""

    conditions: list[ConditionReport]
    stats: StatsConfig
    messages: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The whole report as JSON-ready values (what ``--format json`` writes).

        Returns:
            The statistics settings, one entry per condition and the messages printed on reading.
        """
        return {
            "stats": self.stats.as_dict(),
            "conditions": [c.as_dict() for c in self.conditions],
            "messages": self.messages,
        }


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


def _in_design(
    use: Sequence[table.RunRecord], seed_free: frozenset[str]
) -> tuple[list[table.RunRecord], Design]:
    """The runs of the condition's design, and the design (left-out runs named)."""
    keys: dict[str, set[SeedKey]] = {}
    for rec in use:
        keys.setdefault(rec.row, set()).add(seed_key(rec))
    design = design_of(keys, seed_free)
    kept = [r for r in use if design.in_design(seed_key(r), r.row in seed_free)]
    return kept, design


def _splits(obs: Observations, design: Design, findings: Sequence[Finding]) -> list[Split]:
    """Per row and metric its findings read, the variance split over the crossed grid."""
    if design.kind != CROSSED:
        return []
    order = list(ROW.values())
    out = []
    rows = _row_metrics(findings)
    for row in sorted(rows, key=lambda r: (order.index(r) if r in order else len(order), r)):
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


def _score_column(
    obs: Observations, findings: Sequence[Finding], stats: StatsConfig
) -> tuple[list[FindingResult | None], str]:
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


def _condition_report(
    condition: str,
    records: Sequence[table.RunRecord],
    baseline: Sequence[table.RunRecord],
    attempted: dict[str, set[str]],
    findings: Sequence[Finding],
    stats: StatsConfig,
    questions: bool = True,
) -> tuple[ConditionReport, str]:
    key, mine, message = table.pick_group(records)
    group = table.group_text(key) if key is not None else ""
    inherited: list[str] = []
    use = list(mine)
    why: dict[str, str] = {}
    if condition != table.BASELINE and key is not None:
        have = {r.row for r in mine}
        tried = attempted.get(condition, set())
        same = [r for r in baseline if _group_key(r) == key or _backend_free(r, key)]
        for row in sorted({r.row for r in same} - have):
            if row in tried:  # the factor changes this row but its runs did not finish
                why[row] = f"no FINISHED run of {row} under condition={condition}"
                continue
            if factor_changes(row, condition):  # the factor changes this row: never run
                why[row] = f"{row} was not run under condition={condition}, whose factor changes it"
                continue
            inherited.append(row)
            use += [r for r in same if r.row == row]
    for row in attempted.get(condition, set()) - {r.row for r in use}:
        why.setdefault(row, f"no FINISHED run of {row} under condition={condition}")
    seed_free = _seed_free(use) | {"human"}
    use, design = _in_design(use, seed_free)
    obs = observations(use)
    obs.missing_why.update(why)
    notes = [obs.notes.pop("superseded")] if "superseded" in obs.notes else []
    for row in inherited:
        obs.notes[row] = f"from condition={table.BASELINE}"
    results = evaluate_all(obs, findings, stats)
    score, score_note = _score_column(obs, findings, stats)
    ids = sorted({r.run_id for r in use})
    report = ConditionReport(
        condition,
        group,
        results,
        inherited,
        ids,
        len(use),
        design,
        _splits(obs, design, findings),
        score,
        score_note,
        notes,
        ceiling_results(obs, stats),
        ceiling_levels(obs),
    )
    if questions:  # Q3 is added by build_report, which has every driver family's runs
        report.questions = [_q2(use, stats), _q4(obs, stats)]
    return report, message.replace("mpcil.table", f"mpcil.findings: condition={condition}")


STUDY = "python -m mpcil.run -m experiment=generalisation"
"""The command that makes the runs of Q2-Q4 (docs/findings.md)."""


def _q2(use: Sequence[table.RunRecord], stats: StatsConfig) -> QuestionResult:
    """Q2 on the condition's runs that have ``heldout/`` metrics, of one held-out road."""
    q = QuestionResult(Q2.key, Q2.title, Q2.claim, Q2.source, NO_RUNS, "")
    try:
        held, _ = table.pick_road(use, "heldout")
    except ValueError:
        q.why = f"no run has {table.HELDOUT} metrics; make them: {STUDY}"
        return q
    ids = {r.run_id for r in held}
    kept = [r for r in use if r.run_id in ids]
    p = kept[-1].params
    q.road = (
        f"track={p.get('track', 'paper')}, eval_track={p.get('eval_track', '?')}, "
        f"eval_track_seed={p.get('eval_track_seed', 'none')}"
    )
    other = sum(
        1
        for r in use
        if r.run_id not in ids and any(k.startswith(table.HELDOUT) for k in r.metrics)
    )
    if other:
        q.road += f"; {other} run(s) on another road left out"
    obs = observations(kept)
    order = list(ROW.values())
    rows = sorted(
        (r for r in obs.values if r not in obs.seed_free),
        key=lambda r: (order.index(r) if r in order else len(order), r),
    )
    has_score = any(f"{table.HELDOUT}{stats.score}" in r.metrics for r in kept)
    metrics = [CL, stats.score] if has_score else [CL]
    for metric in metrics:
        held_metric = f"{table.HELDOUT}{metric}"
        pairs = {}
        for row in rows:
            vals = [(run.get(metric), run.get(held_metric)) for run in obs.values[row].values()]
            pairs[row] = [
                (float(a), float(b))
                for a, b in vals
                if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
            ]
        q.ranks.append(rank_agreement(pairs, metric, held_metric, stats))
    q.verdict, q.why = q.ranks[0].verdict, q.ranks[0].why
    return q


def _q4(obs: Observations, stats: StatsConfig) -> QuestionResult:
    """Q4 on the condition's runs: a finding (:data:`Q4`), or no runs without its rows."""
    q = QuestionResult(Q4.key, Q4.title, Q4.claim, Q4.source, NO_RUNS, "")
    absent = [r for r in Q4.rows() if not obs.has_row(r) and r not in obs.missing_why]
    if absent:
        q.why = f"no FINISHED runs of {', '.join(absent)}; make them: {STUDY}"
        return q
    q.finding = evaluate(Q4, obs, stats)
    second, _ = _score_column(obs, [Q4], stats)
    q.score = second[0]
    q.verdict, q.why = q.finding.verdict, q.finding.why
    return q


def _q3(
    condition: str,
    reference: ConditionReport,
    families: Mapping[str, Sequence[table.RunRecord]],
    main: str,
    attempted: dict[str, set[str]],
    findings: Sequence[Finding],
    stats: StatsConfig,
) -> QuestionResult:
    """Q3: the findings on each other driver family's runs of ``condition``, against the
    reference family's (``reference``, already evaluated)."""
    q = QuestionResult(Q3.key, Q3.title, Q3.claim, Q3.source, NO_RUNS, "")
    results = {main: reference.results}
    score = {main: reference.score}
    q.families = [(main, reference.n_runs)]
    for family in sorted(set(families) - {main}):
        recs = [r for r in families[family] if table.condition_of(r) == condition]
        if not recs:
            continue
        base = [r for r in families[family] if table.condition_of(r) == table.BASELINE]
        rep, _ = _condition_report(
            condition, recs, base, attempted, findings, stats, questions=False
        )
        results[family], score[family] = rep.results, rep.score
        q.families.append((family, rep.n_runs))
    if len(results) < 2:
        q.why = (
            f"only {DRIVER_PARAM}={main} runs; make the second family's: {STUDY} "
            f"{DRIVER_PARAM}=NAME"
        )
        return q
    q.agreements = compare_families(results, score)
    q.verdict, q.why = q3_verdict(q.agreements)
    return q


_FACTOR_CHANGES: dict[tuple[str, str], bool] = {}
_BUDGET_OF_STAGE = {  # the budget fields a built-in stage reads (mpcil.algos.Budget)
    "bc": ("ol_",),
    "sl": ("ol_", "sl_"),
    "sc": ("sc_", "cl_", "max_cl_"),
    "dagger": ("dagger_", "ol_", "cl_"),
}


def _budget_used(cfg: dict[str, Any]) -> dict[str, Any]:
    """The budget fields the row's stages read (all of them for a stage mpcil does not know):
    a factor on the SC budget does not change a row without SC."""
    budget = dict(cfg.get("budget") or {})
    stages = list(((cfg.get("algo") or {}).get("stages") or {}))
    if any(st not in _BUDGET_OF_STAGE for st in stages):
        return budget
    prefixes = tuple(p for st in stages for p in _BUDGET_OF_STAGE[st])
    shared = ("val_windows", "max_ol_batches")
    return {
        k: v
        for k, v in budget.items()
        if k.startswith(prefixes) or (k in shared and any(st in ("bc", "sl") for st in stages))
    }


def factor_changes(row: str, condition: str) -> bool:
    """Does the factor preset ``sens/<condition>`` change the config of the row preset ``row``?

    Both are composed (``[row,sens/<condition>]`` against ``row``) and compared, ``condition``
    aside. A row it does not change may be read from the baseline; one it changes may not.

    Args:
        row: a row preset name under conf/experiment (a Table 1 row).
        condition: a factor preset name under conf/experiment/sens.

    Returns:
        True when the composed configs differ (the result is cached per pair); False when they
        are equal or when either preset does not exist (a user's own condition: its rows are
        read as before).
    """
    key = (row, condition)
    if key not in _FACTOR_CHANGES:
        from mpcil.config.build import _container
        from mpcil.config.preflight import CONFIG_DIR, compose_job

        exp = CONFIG_DIR / "experiment"
        if (
            not (exp / f"{row}.yaml").is_file()
            or not (exp / "sens" / f"{condition}.yaml").is_file()
        ):
            _FACTOR_CHANGES[key] = False
        else:
            sweep = "+experiment@_global_"
            base = _container(compose_job([f"{sweep}={row}"]))
            cfg = _container(compose_job([f"{sweep}=[{row},sens/{condition}]"]))
            for c in (base, cfg):
                c.pop("condition", None)
                c["budget"] = _budget_used(c)
            _FACTOR_CHANGES[key] = base != cfg
    return _FACTOR_CHANGES[key]


def _group_key(rec: table.RunRecord) -> tuple[str, str, str]:
    return (
        rec.params.get("budget", ""),
        rec.params.get("plant", ""),
        rec.params.get("backend", "none") or "none",
    )


def _backend_free(rec: table.RunRecord, key: tuple[str, str, str]) -> bool:
    budget, plant, backend = _group_key(rec)
    return backend == "none" and (budget, plant) == key[:2]


def build_report(
    records: Sequence[table.RunRecord],
    attempted: dict[str, set[str]] | None = None,
    by_condition: bool = False,
    stats: StatsConfig | None = None,
    findings: Sequence[Finding] = FINDINGS,
    condition: str | None = None,
) -> Report:
    """Evaluate ``findings`` on FINISHED ``records``.

    Args:
        records: FINISHED row runs (already filtered).
        attempted: per condition, the rows with any run at all (any status); a row absent
            here has no run under that condition and is read from the baseline.
        by_condition: one report per condition (else the baseline's, or the only one).
        stats: interval method, resamples, level, seed and score (default
            :func:`stats_defaults`).
        findings: the findings to evaluate (default: the paper's, :data:`FINDINGS`).
        condition: report this condition only (its missing rows still read from the baseline).

    Returns:
        One :class:`ConditionReport` per condition read (or one in all), with the statistics
        used and the messages to print.
    """
    stats = stats or stats_defaults()
    attempted = attempted or {}
    families = table.by_driver(records)
    messages = []
    main = table.main_driver(families) if families else DEFAULT_DRIVER
    if len(families) > 1:
        others = ", ".join(
            f"{DRIVER_PARAM}={f} ({len(families[f])} runs)" for f in sorted(set(families) - {main})
        )
        messages.append(
            f"mpcil.findings: the findings read {DRIVER_PARAM}={main}; {others} are compared "
            "by Q3 (one family alone: --where demos.driver=NAME)"
        )
    by: dict[str, list[table.RunRecord]] = {}
    for rec in families.get(main, []):
        by.setdefault(table.condition_of(rec), []).append(rec)
    if not by:
        raise ValueError("no FINISHED row runs match; run python -m mpcil.run -m experiment=table1")
    if condition is not None:
        if condition not in by:
            raise ValueError(
                f"condition={condition}: no FINISHED runs; conditions with runs: "
                f"{', '.join(sorted(by))}"
            )
        names = [condition]
    elif by_condition:
        names = ([table.BASELINE] if table.BASELINE in by else []) + sorted(
            set(by) - {table.BASELINE}
        )
    else:
        newest = max(by, key=lambda c: max(r.start_time for r in by[c]))
        names = [table.BASELINE if table.BASELINE in by else newest]
        if len(by) > 1:
            others = ", ".join(sorted(set(by) - set(names)))
            messages.append(
                f"mpcil.findings: condition={names[0]}; other conditions, not mixed in: "
                f"{others}. All of them: --by condition; one: --where condition=NAME"
            )
    baseline = by.get(table.BASELINE, [])
    out = []
    for name in names:
        rep, msg = _condition_report(name, by[name], baseline, attempted, findings, stats)
        q3 = _q3(name, rep, families, main, attempted, findings, stats)
        rep.questions.insert(1, q3)
        out.append(rep)
        if msg:
            messages.append(msg)
    return Report(out, stats, messages)


# --------------------------------------------------------------------------- formatting
def _num(x: float) -> str:
    if not math.isfinite(x):
        return str(x)
    if x == int(x) and abs(x) < 1e6:
        return str(int(x))
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def _numbers(c: Any, limit: int = 10) -> str:
    """``a op b`` per run, e.g. ``0.11 vs 0.89 (0/0)``; constants are shown once."""
    if not c.seeds:
        return ""
    const = c.constant
    parts = []
    for (s, d), a, b, t in list(zip(c.seeds, c.left, c.right, c.true))[:limit]:
        mark = "" if t else "✗"
        parts.append(f"{_num(a)}{'' if const else ' vs ' + _num(b)}{mark} ({s}/{d})")
    more = f", ... ({len(c.seeds) - limit} more)" if len(c.seeds) > limit else ""
    return ", ".join(parts) + more


def _p(p: float | None) -> str:
    return "n/a" if p is None else (f"{p:.2g}" if p < 0.01 else f"{p:.3f}")


def evidence_text(c: ClauseResult) -> str:
    """``effect -0.6 [-0.7, -0.5] (BCa), n=10, sign 10/10 p=0.00098`` (what a clause rests on).

    Args:
        c: an evaluated clause with its evidence over runs.

    Returns:
        The mean paired effect, its bootstrap interval and method, the number of runs and the
        one-sided sign test; only ``n=<runs>`` when there is no effect to show.
    """
    e = c.evidence
    if e.effect is None:
        return f"n={e.n}"
    interval = (
        f" [{_num(e.low)}, {_num(e.high)}] ({e.method})"
        if e.low is not None and e.high is not None
        else " (no interval: too few runs)"
    )
    return (
        f"effect {_num(e.effect)}{interval}, n={e.n}, sign test {e.k}/{e.n_sign} p={_p(e.p_sign)}"
    )


def _text_design(rep: ConditionReport, limit: int = 12) -> list[str]:
    lines = [f"design: {rep.design.text()}; {rep.n_runs} run(s) read"]
    lines += [f"note: {n}" for n in rep.notes]
    out = rep.design.left_out
    for row, (s, d), why in out[:limit]:
        lines.append(f"left out: {row} {s}/{d}: {why}")
    if len(out) > limit:
        lines.append(f"left out: ... ({len(out) - limit} more, listed in the JSON report)")
    miss = rep.design.missing
    if miss:
        by_row: dict[str, list[str]] = {}
        for row, (s, d) in miss:
            by_row.setdefault(row, []).append(f"{s}/{d}")
        for row, keys in by_row.items():
            lines.append(
                f"missing: {row} has no FINISHED run at {', '.join(keys)} (seed/demos seed); "
                "its clauses read the other runs"
            )
    return lines


def _split_rows(rep: ConditionReport) -> list[list[str]]:
    def share(x: float | None) -> str:
        return "-" if x is None else f"{100 * x:.0f} %"

    rows = []
    for s in rep.splits:
        rows.append(
            [
                s.row,
                s.metric,
                str(s.n),
                _num(s.mean),
                _num(math.sqrt(s.var_driver)),
                _num(math.sqrt(s.var_seed)),
                _num(math.sqrt(s.var_resid)),
                share(s.share(s.var_driver)),
                share(s.share(s.var_seed)),
                share(s.share(s.var_resid)),
                s.note,
            ]
        )
    return rows


SPLIT_HEAD = [
    "row",
    "metric",
    "n",
    "mean",
    "sd driver",
    "sd init",
    "sd resid",
    "driver",
    "init",
    "resid",
    "note",
]
SPLIT_TITLE = (
    "variance split (crossed seeds; driver = demos.seed, init = seed, resid = their "
    "interaction and noise; ANOVA estimates as sd and share of the variance)"
)


def _text_table(head: list[str], rows: list[list[str]]) -> list[str]:
    width = [max(len(x) for x in col) for col in zip(head, *rows)]
    return ["  ".join(x.ljust(w) for x, w in zip(r, width)).rstrip() for r in [head, *rows]]


def _score_clauses(r: FindingResult, score: str) -> list[ClauseResult]:
    return [c for c in r.clauses if f"{score}[" in c.clause]


def _direction(stats: StatsConfig) -> str:
    return "lower is better" if stats.score_direction == "minimize" else "higher is better"


def _text_finding(r: FindingResult, second: FindingResult | None, stats: StatsConfig) -> list[str]:
    """One finding's lines: claim, clauses with their evidence and numbers, the second column."""
    lines: list[str] = []
    f = r.finding
    lines += [
        "",
        f"{f.key} [{r.verdict}] {f.title}",
        f"  claim: {f.claim}",
        f"  source: {f.source}",
        f"  rows: {', '.join(f.rows())}; metrics: {', '.join(f.metrics())}",
    ]
    for c in r.clauses:
        lines.append(f"  - {c.clause}: {c.verdict} ({c.why})")
        if c.seeds:
            lines.append(f"      {evidence_text(c)}")
            lines.append(f"      {_numbers(c)}")
    for c in r.diagnostics:
        lines.append(f"  diagnostic (not in the verdict): {c.clause}: {c.verdict} ({c.why})")
        if c.seeds:
            lines.append(f"      {evidence_text(c)}")
    if r.verdict != HOLDS:
        lines.append(f"  why: {r.why}")
    if second is not None:
        lines.append(
            f"  second column, {stats.score} ({_direction(stats)}) [{second.verdict}] "
            "(its other clauses as above)"
        )
        for c in _score_clauses(second, stats.score):
            lines.append(f"  - {c.clause}: {c.verdict} ({c.why})")
            if c.seeds:
                lines.append(f"      {evidence_text(c)}")
    return lines


def _interval_text(e: Any) -> str:
    if e.low is None or e.high is None:
        return "-"
    return f"[{_num(e.low)}, {_num(e.high)}]"


def _rank_text(r: Any) -> str:
    """``tau 0.82 [0.6, 0.95] (BCa), n=72 runs in 12 rows, 60 concordant / 6 discordant pairs``."""
    e = r.evidence
    tau = "undefined" if e.effect is None else _num(e.effect)
    interval = f" {_interval_text(e)} ({e.method})" if e.method else " (no interval)"
    return (
        f"tau {tau}{interval}, n={e.n} runs in {len(r.rows)} rows, "
        f"{r.concordant} concordant / {r.discordant} discordant row pairs"
    )


def _rank_rows(r: Any) -> str:
    """Each row's mean on the training road -> on the held-out road (its runs)."""
    return ", ".join(f"{t.row} {_num(t.train)} -> {_num(t.heldout)} ({t.n})" for t in r.rows)


def _side_by_side(c: Any) -> str:
    e = c.evidence
    effect = "-" if e.effect is None else _num(e.effect)
    return f"{c.verdict}, {effect} {_interval_text(e)} n={e.n}"


def _text_questions(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    """Q2-Q4 of a condition as text lines (:mod:`mpcil.report.findings_questions`)."""
    lines: list[str] = []
    for q in rep.questions:
        if q.key == "Q4" and q.finding is not None:
            lines += _text_finding(q.finding, q.score, stats)
            continue
        lines += ["", f"{q.key} [{q.verdict}] {q.title}", f"  claim: {q.claim}"]
        lines.append(f"  source: {q.source}")
        if q.verdict == NO_RUNS:
            lines.append(f"  why: {q.why}")
            continue
        if q.key == "Q2":
            lines.append(f"  roads: {q.road}")
            for i, r in enumerate(q.ranks):
                kind = "" if i == 0 else "second column: "
                lines.append(f"  - {kind}{r.clause}: {r.verdict} ({r.why})")
                lines.append(f"      {_rank_text(r)}")
                lines.append(f"      {_rank_rows(r)}")
        if q.key == "Q3":
            fams = [f for f, _ in q.families]
            lines.append(
                "  families: "
                + ", ".join(f"{DRIVER_PARAM}={f} ({n} runs)" for f, n in q.families)
                + f"; {fams[0]} is the reference"
            )
            for a in q.agreements:
                said = " | ".join(f"{f} {a.results[f].verdict}" for f in fams)
                second = f"; {stats.score}: {a.score_verdict}" if a.score_verdict else ""
                lines.append(f"  - {a.finding.key}: {said} -> {a.verdict}{second}")
                for i, c in enumerate(a.results[fams[0]].clauses):
                    cells = " | ".join(
                        f"{f} {_side_by_side(a.results[f].clauses[i])}" for f in fams
                    )
                    lines.append(f"      {c.clause}: {cells}")
            if q.verdict != HOLDS:
                lines.append(f"  why: {q.why}")
    return lines


def _md_questions(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    """Q2-Q4 of a condition as Markdown sections."""
    lines: list[str] = []
    for q in rep.questions:
        if q.key == "Q4" and q.finding is not None:
            lines += _md_finding(q.finding, q.score, stats)
            continue
        lines += [f"### {q.key}: {q.title} — **{q.verdict}**", "", f"{q.claim} ({q.source})", ""]
        if q.verdict == NO_RUNS:
            lines += [f"No runs: {q.why}.", ""]
            continue
        if q.key == "Q2":
            lines += [f"Roads: {q.road}.", ""]
            lines += [
                "| clause | verdict | tau | interval | n | rows: training -> held-out (runs) |",
                "|---|---|---|---|---|---|",
            ]
            for i, r in enumerate(q.ranks):
                kind = "" if i == 0 else "second column "
                e = r.evidence
                tau = "-" if e.effect is None else _num(e.effect)
                lines.append(
                    f"| {kind}`{r.clause}` | {r.verdict} | {tau} | {_interval_text(e)} | "
                    f"{e.n} | {_rank_rows(r)} |"
                )
            lines += [""]
        if q.key == "Q3":
            fams = [f for f, _ in q.families]
            runs = ", ".join(f"`{DRIVER_PARAM}={f}` ({n} runs)" for f, n in q.families)
            lines += [f"Families: {runs}; `{fams[0]}` is the reference.", ""]
            lines += [
                "| finding | clause | " + " | ".join(fams) + " | agree |",
                "|---|---|" + "---|" * len(fams) + "---|",
            ]
            for a in q.agreements:
                second = f"; {stats.score}: {a.score_verdict}" if a.score_verdict else ""
                verdicts = " | ".join(f"**{a.results[f].verdict}**" for f in fams)
                lines.append(
                    f"| {a.finding.key} | (verdict) | {verdicts} | **{a.verdict}**{second} |"
                )
                for i, c in enumerate(a.results[fams[0]].clauses):
                    cells = " | ".join(_side_by_side(a.results[f].clauses[i]) for f in fams)
                    lines.append(f"| {a.finding.key} | `{c.clause}` | {cells} | |")
            lines += [""]
        lines += [f"Verdict: **{q.verdict}** ({q.why}).", ""]
    return lines


def _text_condition(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    head = f"condition={rep.condition}" + (f" ({rep.group})" if rep.group else "")
    lines = [head, "=" * len(head)]
    lines += _text_design(rep)
    if rep.inherited:
        lines.append(f"rows from condition={table.BASELINE}: {', '.join(rep.inherited)}")
    if rep.score_note:
        lines.append(f"second column: {rep.score_note}")
    for i, r in enumerate(rep.results):
        lines += _text_finding(r, rep.score[i] if i < len(rep.score) else None, stats)
    if rep.ceiling:
        lines += ["", *ceiling_text(rep.ceiling), *rep.ceiling_levels]
    lines += _text_questions(rep, stats)
    if rep.splits:
        lines += ["", SPLIT_TITLE, *_text_table(SPLIT_HEAD, _split_rows(rep))]
    return lines


def _md_finding(r: FindingResult, second: FindingResult | None, stats: StatsConfig) -> list[str]:
    """One finding as a Markdown section: claim, a table of its clauses, its verdicts."""
    lines: list[str] = []
    f = r.finding
    also = f"; {stats.score}: **{second.verdict}**" if second is not None else ""
    lines += [
        f"### {f.key}: {f.title} — **{r.verdict}**{also}",
        "",
        f"{f.claim} ({f.source})",
        "",
        "| clause | verdict | effect | interval | n | sign test (k/n, p) | numbers (seed/demos seed) |",
        "|---|---|---|---|---|---|---|",
    ]
    shown = [(c, "") for c in r.clauses]
    if second is not None:
        shown += [(c, "second column ") for c in _score_clauses(second, stats.score)]
    shown += [(c, "diagnostic ") for c in r.diagnostics]
    for c, kind in shown:
        e = c.evidence
        effect = "" if e.effect is None else _num(e.effect)
        interval = (
            f"[{_num(e.low)}, {_num(e.high)}]" if e.low is not None and e.high is not None else "-"
        )
        sign = f"{e.k}/{e.n_sign}, {_p(e.p_sign)}" if e.effect is not None else "-"
        verdict = c.verdict + (" (not in the verdict)" if kind == "diagnostic " else "")
        lines.append(
            f"| {kind}`{c.clause}` | {verdict} | {effect} | {interval} | {e.n} | {sign} | "
            f"{_numbers(c, 6) or c.why} |"
        )
    lines += ["", f"Verdict: **{r.verdict}** ({r.why}).", ""]
    if second is not None:
        lines += [f"Second column ({stats.score}): **{second.verdict}** ({second.why}).", ""]
    return lines


def _md_condition(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    lines = [f"## condition={rep.condition}", ""]
    if rep.group:
        lines += [f"Runs: {rep.group}, {rep.n_runs} run(s).", ""]
    lines += [f"- {ln}" for ln in _text_design(rep)] + [""]
    if rep.inherited:
        lines += [f"Rows from condition={table.BASELINE}: {', '.join(rep.inherited)}.", ""]
    if rep.score_note:
        lines += [f"Second column: {rep.score_note}.", ""]
    for i, r in enumerate(rep.results):
        lines += _md_finding(r, rep.score[i] if i < len(rep.score) else None, stats)
    if rep.ceiling:
        lines += ceiling_markdown(rep.ceiling)
        lines += [f"- {ln}" for ln in rep.ceiling_levels] + [""]
    lines += _md_questions(rep, stats)
    if rep.splits:
        lines += [f"**{SPLIT_TITLE[0].upper()}{SPLIT_TITLE[1:]}**", ""]
        lines += ["| " + " | ".join(SPLIT_HEAD) + " |", "|---" * len(SPLIT_HEAD) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in _split_rows(rep)]
        lines += [""]
    return lines


def _cell(r: FindingResult, second: FindingResult | None, score: str) -> str:
    tallies = " ".join(c.tally for c in r.clauses)
    cell = f"{r.verdict} ({tallies})"
    if second is not None:
        cell += f"; {score}: {second.verdict}"
    return cell


def matrix(report: Report, fmt: str = "markdown") -> str:
    """Finding x condition -> verdict, each clause's ``runs true / runs`` in brackets, and the
    second column's verdict for the findings that read CL; then Q2-Q4's verdicts.

    Args:
        report: a report with one or more conditions (their findings in the same order).
        fmt: ``markdown`` for a Markdown table; anything else gives an aligned text table.

    Returns:
        The table, ending in a newline.
    """
    names = [c.condition for c in report.conditions]
    score = report.stats.score
    rows = []
    for i, f in enumerate(report.conditions[0].results if report.conditions else []):
        cells = []
        for c in report.conditions:
            second = c.score[i] if i < len(c.score) else None
            cells.append(_cell(c.results[i], second, score))
        rows.append([f"{f.finding.key} {f.finding.title}", *cells])
    for i, q in enumerate(report.conditions[0].questions if report.conditions else []):
        cells = [c.questions[i].verdict if i < len(c.questions) else "-" for c in report.conditions]
        rows.append([f"{q.key} {q.title}", *cells])
    if fmt == "markdown":
        out = ["| finding | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(out) + "\n"
    return "\n".join(_text_table(["finding", *names], rows)) + "\n"


def _header(report: Report) -> str:
    s = report.stats
    return (
        f"Each clause on the paired differences over runs: mean effect, its {s.level:g} "
        f"bootstrap interval ({s.interval}, {s.resamples} resamples, rng seed {s.rng_seed}), "
        f"n runs and the exact one-sided sign test (k of n on the claimed side). Holds when the "
        f"interval lies on the claimed side, fails when on the other, else undetermined; "
        f"undetermined below {s.min_runs} runs (the fewest with which the sign test can reach "
        f"p <= {s.alpha:g}). Second column: {s.score} "
        f"({_direction(s)}) where a clause reads {CL}."
    )


def format_report(report: Report, fmt: str = "text") -> str:
    """The report as ``text``, ``markdown``, ``json`` or ``html`` (the Markdown report as a
    self-contained page, which MLflow's artifact view shows whole).

    Args:
        report: the report to render.
        fmt: one of :data:`FORMATS`.

    Returns:
        The rendered report, ending in a newline.

    Raises:
        ValueError: ``fmt`` is not one of :data:`FORMATS`.
    """
    if fmt == "json":
        return json.dumps(report.as_dict(), indent=1) + "\n"
    if fmt == "html":
        from mpcil.report import htmlpage

        return htmlpage.page("Findings", htmlpage.markdown(format_report(report, "markdown")))
    if fmt not in FORMATS:
        raise ValueError(f"unknown findings format {fmt!r}; accepted: {', '.join(FORMATS)}")
    lines: list[str] = []
    if fmt == "markdown":
        lines += ["# Findings", ""]
        lines += [_header(report) + " Generated by `python -m mpcil.findings`.", ""]
    else:
        lines += [_header(report), ""]
    if len(report.conditions) > 1:
        if fmt == "markdown":
            lines += ["## Matrix", "", matrix(report, "markdown")]
        else:
            lines += ["findings x condition (verdict, runs true per clause; second column)", ""]
            lines += [matrix(report, "text")]
    for rep in report.conditions:
        if fmt == "markdown":
            lines += _md_condition(rep, report.stats)
        else:
            lines += _text_condition(rep, report.stats) + [""]
    return "\n".join(lines).rstrip("\n") + "\n"


# --------------------------------------------------------------------------- reading runs
def _row_runs(tracker: Tracker, finished: bool) -> list[Any]:
    status = " and attributes.status = 'FINISHED'" if finished else ""
    return tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}'{status}")


def find_sweep(tracker: Tracker, which: str) -> Any:
    """The parent run ``which``: a run id, ``latest``, or an experiment preset name (the
    newest sweep whose overrides contain ``experiment=<name>``).

    Args:
        tracker: the open MLflow store of the experiment.
        which: ``latest``, a parent run id or an experiment preset name.

    Returns:
        The MLflow run of that sweep's parent.

    Raises:
        ValueError: the experiment has no sweep parent runs, or none matches ``which`` (the
            line lists up to ten that exist).
    """
    sweeps = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_SWEEP}'")
    if not sweeps:
        raise ValueError("no sweep parent runs in this experiment; run python -m mpcil.run -m ...")
    if which == "latest":
        return sweeps[0]
    for r in sweeps:
        if r.info.run_id == which:
            return r
    named = [
        r
        for r in sweeps
        if f"experiment={which}" in r.data.tags.get("mpcil.sweep_overrides", "").split()
    ]
    if named:
        return named[0]
    listed = "; ".join(f"{r.info.run_id} ({r.info.run_name})" for r in sweeps[:10])
    raise ValueError(
        f"--sweep {which!r}: no such sweep; accepted: latest, an experiment name, or a parent "
        f"run id: {listed}"
    )


def _sweep_run_ids(tracker: Tracker, parent: Any) -> set[str]:
    """Runs of a sweep: its children, plus the runs it reused (listed in its findings.json)."""
    ids = {r.info.run_id for r in tracker.search(f"tags.`{TAG_PARENT}` = '{parent.info.run_id}'")}
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = with_retry(
                tracker.client.download_artifacts, parent.info.run_id, REPORT_JSON, tmp
            )
            ids |= set(json.loads(Path(path).read_text()).get("run_ids", []))
        except Exception:  # noqa: BLE001 - no report logged yet
            pass
    return ids


def read_runs(
    tracker: Tracker, where: dict[str, str] | None = None, run_ids: set[str] | None = None
) -> tuple[list[table.RunRecord], dict[str, set[str]]]:
    """FINISHED row runs matching ``where`` (and among ``run_ids``), and per condition the rows
    with any run at all.

    Args:
        tracker: the experiment's tracker.
        where: param -> value filters (``--where``, ``condition`` aside).
        run_ids: only these runs (one sweep's), or None for all.

    Returns:
        ``(records, attempted)``: the FINISHED runs' records, and per condition the rows with
        any run.

    Raises:
        ValueError: a filter names a param no run has, or the filters keep no FINISHED run
            (:func:`mpcil.config.where.check_where`).
    """
    finished: list[table.RunRecord] = []
    attempted: dict[str, set[str]] = {}
    runs = [
        r for r in _row_runs(tracker, finished=False) if run_ids is None or r.info.run_id in run_ids
    ]
    done = [dict(r.data.params) for r in runs if r.info.status == "FINISHED"]
    check_where(where or {}, done, table.param_matches)
    for r in runs:
        params = dict(r.data.params)
        if where and not all(table.param_matches(params, k, v) for k, v in where.items()):
            continue
        rec = table.record_of(r)
        attempted.setdefault(table.condition_of(rec), set()).add(rec.row)
        if r.info.status == "FINISHED":
            finished.append(rec)
    return finished, attempted


def log_to_parent(
    tracker: Tracker,
    parent_run_id: str,
    run_ids: Sequence[str],
    stats: StatsConfig | Mapping[str, Any] | None = None,
) -> str:
    """Log the findings of a sweep's runs to its parent: ``findings.html``, ``findings.md``,
    ``findings.json`` and one forest plot per finding, ``findings/forest_<key>.png``.

    Args:
        tracker: the experiment's tracker.
        parent_run_id: the sweep's parent run.
        run_ids: the sweep's runs (any status).
        stats: the statistics' settings, or the sweep config's ``findings`` node
            (default: :func:`stats_defaults`).

    Returns:
        What was logged, in one line.
    """
    from mpcil.report.findings_plot import figures

    if stats is not None and not isinstance(stats, StatsConfig):
        stats = StatsConfig.from_mapping(stats)
    wanted = set(run_ids)
    runs = [with_retry(tracker.client.get_run, rid) for rid in dict.fromkeys(run_ids)]
    records = [table.record_of(r) for r in runs if r.info.status == "FINISHED"]
    attempted: dict[str, set[str]] = {}
    for r in runs:
        rec = table.record_of(r)
        attempted.setdefault(table.condition_of(rec), set()).add(rec.row)
    report = build_report(records, attempted, by_condition=True, stats=stats)
    data = report.as_dict()
    data["run_ids"] = sorted(wanted)
    run = tracker.open_run(parent_run_id)
    run.log_text(format_report(report, "html"), REPORT_HTML)
    run.log_text(format_report(report, "markdown"), REPORT_MD)
    run.log_text(json.dumps(data, indent=1) + "\n", REPORT_JSON)
    n_plots = 0
    for name, fig in figures(report):
        run.log_figure(fig, f"{PLOT_DIR}/{name}")
        n_plots += 1
    verdicts = [r.verdict for c in report.conditions for r in c.results]
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in (HOLDS, FAILS, UNDETERMINED))
    return (
        f"logged {REPORT_HTML}/.md/.json and {n_plots} forest plot(s) in {PLOT_DIR}/ "
        f"({len(report.conditions)} condition(s): {counts})"
    )


# --------------------------------------------------------------------------- app
def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m mpcil.findings`` (format, store, sweep, filters, stats).

    Returns:
        The parser; its statistics options override the ``findings`` config node.
    """
    p = argparse.ArgumentParser(prog="python -m mpcil.findings", description=__doc__.split("\n")[0])
    p.add_argument("--format", choices=FORMATS, default="text")
    p.add_argument("--experiment", default="mpcil", help="MLflow experiment (default: mpcil)")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="keep runs whose param matches, e.g. --where budget=paper (repeatable)",
    )
    p.add_argument(
        "--sweep",
        "--experiment-parent",
        dest="sweep",
        default=None,
        metavar="RUN_ID|latest|EXPERIMENT",
        help="only the runs of one sweep (its parent run id, latest, or e.g. sensitivity); "
        "the report is logged to that parent run",
    )
    p.add_argument(
        "--by",
        choices=("condition",),
        default=None,
        help="one report per condition and the findings x condition matrix",
    )
    stats = p.add_argument_group(
        "statistics", "defaults: the findings node of conf/config.yaml (docs/findings.md)"
    )
    stats.add_argument(
        "--interval", default=None, help="bootstrap interval: bca, percentile or basic"
    )
    stats.add_argument("--resamples", type=int, default=None, help="bootstrap resamples (>= 100)")
    stats.add_argument("--level", type=float, default=None, help="confidence level, in (0, 1)")
    stats.add_argument("--rng-seed", type=int, default=None, help="seed of the bootstrap")
    stats.add_argument(
        "--score", default=None, metavar="METRIC", help="metric of the second verdict column"
    )
    stats.add_argument(
        "--score-direction", default=None, help="minimize (lower is better) or maximize"
    )
    p.add_argument(
        "--plots",
        default=None,
        metavar="DIR",
        help="also write one forest plot per finding here (forest_<key>.png)",
    )
    p.add_argument("--output", default=None, metavar="PATH", help="also write the report here")
    p.add_argument("--no-log", action="store_true", help="with --sweep: do not log the report")
    return p


_OPTION = {
    "interval": "--interval",
    "resamples": "--resamples",
    "level": "--level",
    "rng_seed": "--rng-seed",
    "score": "--score",
    "score_direction": "--score-direction",
}


def _stats_of(args: argparse.Namespace) -> StatsConfig:
    """The config's ``findings`` node with the options given on the command line.

    Raises:
        ValueError: one line naming the option (or config key) and what is accepted.
    """
    base = stats_defaults().as_dict()
    base.pop("min_runs")
    given = {k: getattr(args, k) for k in _OPTION if getattr(args, k) is not None}
    try:
        return StatsConfig(**{**base, **given})
    except ValueError as exc:
        msg = str(exc)
        for key, option in _OPTION.items():
            if key in given and msg.startswith(f"findings.{key}="):
                msg = option + " " + msg.split("=", 1)[1]
        raise ValueError(msg) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Read the runs, evaluate the findings, print the report and log it to the sweep's parent.

    Args:
        argv: command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success; 2 after printing one ``error:`` line for a bad option or an unreadable
        store.
    """
    args = build_parser().parse_args(argv)
    quiet_run_urls()
    try:
        stats = _stats_of(args)  # refused before the store is opened
        tracker = open_store(args.tracking_uri, args.experiment)
        parent = find_sweep(tracker, args.sweep) if args.sweep else None
        ids = _sweep_run_ids(tracker, parent) if parent is not None else None
        where = table.parse_where(args.where)
        condition = where.pop("condition", None)  # the baseline is read too, for its rows
        records, attempted = read_runs(tracker, where, ids)
        report = build_report(
            records,
            attempted,
            by_condition=args.by == "condition",
            stats=stats,
            condition=condition,
        )
        for msg in report.messages:
            print(msg, file=sys.stderr, flush=True)
        text = format_report(report, args.format)
        if args.output:
            Path(args.output).write_text(text)
        if args.plots:
            from mpcil.report.findings_plot import write_forest_plots

            paths = write_forest_plots(report, args.plots)
            print(f"mpcil.findings: {len(paths)} forest plot(s) in {args.plots}", file=sys.stderr)
        if parent is not None and not args.no_log:
            logged_as = log_to_parent(tracker, parent.info.run_id, sorted(ids or ()), stats)
            print(
                f"mpcil.findings: sweep parent run {parent.info.run_id}: {logged_as}",
                file=sys.stderr,
            )
    except (ValueError, TrackingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


def cli() -> None:
    """Console-script entry point (``mpcil-findings``)."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
