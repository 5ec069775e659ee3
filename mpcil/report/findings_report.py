"""The findings' report: one :class:`ConditionReport` per condition, and the :class:`Report`.

Runs carry a ``condition`` param (the sensitivity study's factor; ``baseline`` by default): one
condition is reported at a time, or all of them with ``by_condition``. In a condition, a row that
has no run at all and that the condition's factor does not change is read from
``condition=baseline``, and the report says so (:func:`condition_report`); a row with only
FAILED, KILLED or RUNNING runs is missing. The findings read the default driver family (the
param ``demos.driver``); Q3 compares the others (:mod:`mpcil.report.findings_answers`). Plain
Python, no MLflow: :mod:`mpcil.findings` reads the runs and composes the factor presets.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mpcil.report.findings_answers import FamilyReading, q2, q3, q4
from mpcil.report.findings_ceiling import CeilingResult, ceiling_levels, ceiling_results
from mpcil.report.findings_design import Design, Split
from mpcil.report.findings_observations import (
    in_design,
    observations,
    score_column,
    seed_free,
    splits,
)
from mpcil.report.findings_questions import QuestionResult
from mpcil.report.findings_rules import Finding, FindingResult, evaluate_all
from mpcil.report.findings_stats import StatsConfig
from mpcil.report.table_rows import BASELINE, DEFAULT_DRIVER, DRIVER_PARAM, RunRecord
from mpcil.report.table_select import by_condition as runs_by_condition
from mpcil.report.table_select import by_driver, condition_of, group_text, main_driver, pick_group

__all__ = ["ConditionReport", "FactorChanges", "Report", "build_report", "condition_report"]

FactorChanges = Callable[[str, str], bool]
"""``(row, condition) -> bool``: does the condition's factor change the row's config?"""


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


def _group_key(rec: RunRecord) -> tuple[str, str, str]:
    return (
        rec.params.get("budget", ""),
        rec.params.get("plant", ""),
        rec.params.get("backend", "none") or "none",
    )


def _backend_free(rec: RunRecord, key: tuple[str, str, str]) -> bool:
    budget, plant, backend = _group_key(rec)
    return backend == "none" and (budget, plant) == key[:2]


def _inherited(
    condition: str,
    key: tuple[str, str, str],
    mine: Sequence[RunRecord],
    baseline: Sequence[RunRecord],
    tried: set[str],
    factor_changes: FactorChanges,
) -> tuple[list[str], list[RunRecord], dict[str, str]]:
    """The baseline's rows a condition reads (those it has no run of and does not change).

    Returns:
        The rows read from the baseline, their runs, and why each other absent row is missing.
    """
    have = {r.row for r in mine}
    same = [r for r in baseline if _group_key(r) == key or _backend_free(r, key)]
    rows: list[str] = []
    runs: list[RunRecord] = []
    why: dict[str, str] = {}
    for row in sorted({r.row for r in same} - have):
        if row in tried:  # the factor changes this row but its runs did not finish
            why[row] = f"no FINISHED run of {row} under condition={condition}"
            continue
        if factor_changes(row, condition):  # the factor changes this row: never run
            why[row] = f"{row} was not run under condition={condition}, whose factor changes it"
            continue
        rows.append(row)
        runs += [r for r in same if r.row == row]
    return rows, runs, why


def _runs_read(
    condition: str,
    key: tuple[str, str, str] | None,
    mine: Sequence[RunRecord],
    baseline: Sequence[RunRecord],
    attempted: Mapping[str, set[str]],
    factor_changes: FactorChanges,
) -> tuple[list[RunRecord], list[str], dict[str, str]]:
    """The runs a condition reads: its own group's and the baseline's rows it inherits.

    Returns:
        The runs, the rows read from the baseline, and why each absent row is missing.
    """
    inherited: list[str] = []
    use = list(mine)
    why: dict[str, str] = {}
    if condition != BASELINE and key is not None:
        tried = attempted.get(condition, set())
        inherited, runs, why = _inherited(condition, key, mine, baseline, tried, factor_changes)
        use += runs
    for row in attempted.get(condition, set()) - {r.row for r in use}:
        why.setdefault(row, f"no FINISHED run of {row} under condition={condition}")
    return use, inherited, why


def condition_report(
    condition: str,
    records: Sequence[RunRecord],
    baseline: Sequence[RunRecord],
    attempted: Mapping[str, set[str]],
    findings: Sequence[Finding],
    stats: StatsConfig,
    factor_changes: FactorChanges,
    questions: bool = True,
) -> tuple[ConditionReport, str]:
    """The findings of one condition's runs, its rows missing there read from the baseline.

    Args:
        condition: the condition reported.
        records: its FINISHED runs (one driver family's).
        baseline: the baseline's FINISHED runs of the same family.
        attempted: per condition, the rows with any run at all (any status).
        findings: the findings to evaluate.
        stats: the statistics' settings.
        factor_changes: whether the condition's factor changes a row (then it is never read
            from the baseline).
        questions: also answer Q2 and Q4 (Q3 needs every family: :func:`build_report`).

    Returns:
        The condition's report, and the line that says which runs it read.
    """
    key, mine, message = pick_group(records)
    group = group_text(key) if key is not None else ""
    use, inherited, why = _runs_read(condition, key, mine, baseline, attempted, factor_changes)
    use, design = in_design(use, seed_free(use) | {"human"})
    obs = observations(use)
    obs.missing_why.update(why)
    notes = [obs.notes.pop("superseded")] if "superseded" in obs.notes else []
    for row in inherited:
        obs.notes[row] = f"from condition={BASELINE}"
    results = evaluate_all(obs, findings, stats)
    score, score_note = score_column(obs, findings, stats)
    ids = sorted({r.run_id for r in use})
    report = ConditionReport(
        condition,
        group,
        results,
        inherited,
        ids,
        len(use),
        design,
        splits(obs, design, findings),
        score,
        score_note,
        notes,
        ceiling_results(obs, stats),
        ceiling_levels(obs),
    )
    if questions:  # Q3 is added by build_report, which has every driver family's runs
        report.questions = [q2(use, stats), q4(obs, stats)]
    return report, message.replace("mpcil.table", f"mpcil.findings: condition={condition}")


def _q3(
    condition: str,
    reference: ConditionReport,
    families: Mapping[str, Sequence[RunRecord]],
    main: str,
    attempted: Mapping[str, set[str]],
    findings: Sequence[Finding],
    stats: StatsConfig,
    factor_changes: FactorChanges,
) -> QuestionResult:
    """Q3: the findings on each other driver family's runs of ``condition``, against the
    reference family's (``reference``, already evaluated)."""
    readings = {main: FamilyReading(reference.n_runs, reference.results, reference.score)}
    for family in sorted(set(families) - {main}):
        recs = [r for r in families[family] if condition_of(r) == condition]
        if not recs:
            continue
        base = [r for r in families[family] if condition_of(r) == BASELINE]
        rep, _ = condition_report(
            condition, recs, base, attempted, findings, stats, factor_changes, questions=False
        )
        readings[family] = FamilyReading(rep.n_runs, rep.results, rep.score)
    return q3(readings)


def _families_note(families: Mapping[str, Sequence[RunRecord]], main: str) -> list[str]:
    """The line saying which driver family the findings read, when there are several."""
    if len(families) <= 1:
        return []
    others = ", ".join(
        f"{DRIVER_PARAM}={f} ({len(families[f])} runs)" for f in sorted(set(families) - {main})
    )
    return [
        f"mpcil.findings: the findings read {DRIVER_PARAM}={main}; {others} are compared "
        "by Q3 (one family alone: --where demos.driver=NAME)"
    ]


def _condition_names(
    by: Mapping[str, Sequence[RunRecord]], condition: str | None, by_condition: bool
) -> tuple[list[str], list[str]]:
    """The conditions to report (``condition``, all of them, or the baseline), and the line
    naming the conditions left out."""
    if condition is not None:
        if condition not in by:
            raise ValueError(
                f"condition={condition}: no FINISHED runs; conditions with runs: "
                f"{', '.join(sorted(by))}"
            )
        return [condition], []
    if by_condition:
        return ([BASELINE] if BASELINE in by else []) + sorted(set(by) - {BASELINE}), []
    newest = max(by, key=lambda c: max(r.start_time for r in by[c]))
    names = [BASELINE if BASELINE in by else newest]
    if len(by) == 1:
        return names, []
    others = ", ".join(sorted(set(by) - set(names)))
    return names, [
        f"mpcil.findings: condition={names[0]}; other conditions, not mixed in: "
        f"{others}. All of them: --by condition; one: --where condition=NAME"
    ]


def build_report(
    records: Sequence[RunRecord],
    attempted: Mapping[str, set[str]],
    *,
    by_condition: bool,
    stats: StatsConfig,
    findings: Sequence[Finding],
    condition: str | None,
    factor_changes: FactorChanges,
) -> Report:
    """Evaluate ``findings`` on FINISHED ``records``, one report per condition read.

    Args:
        records: FINISHED row runs (already filtered).
        attempted: per condition, the rows with any run at all (any status); a row absent
            here has no run under that condition and is read from the baseline.
        by_condition: one report per condition (else the baseline's, or the only one).
        stats: interval method, resamples, level, seed and score.
        findings: the findings to evaluate.
        condition: report this condition only (its missing rows still read from the baseline).
        factor_changes: whether a condition's factor changes a row's config.

    Returns:
        One :class:`ConditionReport` per condition read (or one in all), with the statistics
        used and the messages to print.

    Raises:
        ValueError: no FINISHED row run, or none of ``condition``.
    """
    families = by_driver(records)
    main = main_driver(families) if families else DEFAULT_DRIVER
    messages = _families_note(families, main)
    by = runs_by_condition(families.get(main, []))
    if not by:
        raise ValueError("no FINISHED row runs match; run python -m mpcil.run -m experiment=table1")
    names, left_out = _condition_names(by, condition, by_condition)
    messages += left_out
    baseline = by.get(BASELINE, [])
    out = []
    for name in names:
        rep, msg = condition_report(
            name, by[name], baseline, attempted, findings, stats, factor_changes
        )
        q = _q3(name, rep, families, main, attempted, findings, stats, factor_changes)
        rep.questions.insert(1, q)
        out.append(rep)
        if msg:
            messages.append(msg)
    return Report(out, stats, messages)
