"""The findings' report as text, Markdown, HTML or JSON, and the findings x condition matrix.

Each condition reads: its design and notes, each finding
(:mod:`mpcil.report.findings_format_finding`), the noise ceiling
(:mod:`mpcil.report.findings_ceiling`), Q2-Q4 (:mod:`mpcil.report.findings_format_questions`)
and the variance split; with several conditions the matrix comes first. The HTML report is the Markdown one as a self-contained page.
"""

from __future__ import annotations

import json
import math

from mpcil.report.findings_ceiling import ceiling_markdown, ceiling_text
from mpcil.report.findings_format_finding import (
    direction_text,
    md_finding,
    num,
    text_finding,
    text_table,
)
from mpcil.report.findings_format_questions import md_questions, text_questions
from mpcil.report.findings_report import ConditionReport, Report
from mpcil.report.findings_rules import CL, FindingResult
from mpcil.report.findings_stats import StatsConfig
from mpcil.report.table_rows import BASELINE

__all__ = ["FORMATS", "SPLIT_HEAD", "SPLIT_TITLE", "format_report", "matrix"]

FORMATS = ("text", "markdown", "json", "html")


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
                num(s.mean),
                num(math.sqrt(s.var_driver)),
                num(math.sqrt(s.var_seed)),
                num(math.sqrt(s.var_resid)),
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


def _text_condition(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    head = f"condition={rep.condition}" + (f" ({rep.group})" if rep.group else "")
    lines = [head, "=" * len(head)]
    lines += _text_design(rep)
    if rep.inherited:
        lines.append(f"rows from condition={BASELINE}: {', '.join(rep.inherited)}")
    if rep.score_note:
        lines.append(f"second column: {rep.score_note}")
    for i, r in enumerate(rep.results):
        lines += text_finding(r, rep.score[i] if i < len(rep.score) else None, stats)
    if rep.ceiling:
        lines += ["", *ceiling_text(rep.ceiling), *rep.ceiling_levels]
    lines += text_questions(rep.questions, stats)
    if rep.splits:
        lines += ["", SPLIT_TITLE, *text_table(SPLIT_HEAD, _split_rows(rep))]
    return lines


def _md_condition(rep: ConditionReport, stats: StatsConfig) -> list[str]:
    lines = [f"## condition={rep.condition}", ""]
    if rep.group:
        lines += [f"Runs: {rep.group}, {rep.n_runs} run(s).", ""]
    lines += [f"- {ln}" for ln in _text_design(rep)] + [""]
    if rep.inherited:
        lines += [f"Rows from condition={BASELINE}: {', '.join(rep.inherited)}.", ""]
    if rep.score_note:
        lines += [f"Second column: {rep.score_note}.", ""]
    for i, r in enumerate(rep.results):
        lines += md_finding(r, rep.score[i] if i < len(rep.score) else None, stats)
    if rep.ceiling:
        lines += ceiling_markdown(rep.ceiling)
        lines += [f"- {ln}" for ln in rep.ceiling_levels] + [""]
    lines += md_questions(rep.questions, stats)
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
    return "\n".join(text_table(["finding", *names], rows)) + "\n"


def _header(report: Report) -> str:
    s = report.stats
    return (
        f"Each clause on the paired differences over runs: mean effect, its {s.level:g} "
        f"bootstrap interval ({s.interval}, {s.resamples} resamples, rng seed {s.rng_seed}), "
        f"n runs and the exact one-sided sign test (k of n on the claimed side). Holds when the "
        f"interval lies on the claimed side, fails when on the other, else undetermined; "
        f"undetermined below {s.min_runs} runs (the fewest with which the sign test can reach "
        f"p <= {s.alpha:g}). Second column: {s.score} "
        f"({direction_text(s)}) where a clause reads {CL}."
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
