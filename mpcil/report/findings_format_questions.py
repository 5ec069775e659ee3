"""Q2-Q4 of a condition as text and as Markdown (one walk over the questions, two renderings).

Q2 shows the roads and the rank agreement of each clause, Q3 each finding's verdicts per driver
family side by side, Q4 is rendered as a finding is
(:mod:`mpcil.report.findings_format_finding`); a question without its runs says why.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from mpcil.report.findings_format_finding import (
    interval_text,
    md_finding,
    num,
    text_finding,
)
from mpcil.report.findings_questions import NO_RUNS, Q2, Q3, Q4, QuestionResult
from mpcil.report.findings_rules import HOLDS, FindingResult
from mpcil.report.findings_stats import StatsConfig
from mpcil.report.table_rows import DRIVER_PARAM

__all__ = ["md_questions", "text_questions"]


def _rank_text(r: Any) -> str:
    """``tau 0.82 [0.6, 0.95] (BCa), n=72 runs in 12 rows, 60 concordant / 6 discordant pairs``."""
    e = r.evidence
    tau = "undefined" if e.effect is None else num(e.effect)
    interval = f" {interval_text(e)} ({e.method})" if e.method else " (no interval)"
    return (
        f"tau {tau}{interval}, n={e.n} runs in {len(r.rows)} rows, "
        f"{r.concordant} concordant / {r.discordant} discordant row pairs"
    )


def _rank_rows(r: Any) -> str:
    """Each row's mean on the training road -> on the held-out road (its runs)."""
    return ", ".join(f"{t.row} {num(t.train)} -> {num(t.heldout)} ({t.n})" for t in r.rows)


def _side_by_side(c: Any) -> str:
    e = c.evidence
    effect = "-" if e.effect is None else num(e.effect)
    return f"{c.verdict}, {effect} {interval_text(e)} n={e.n}"


class _Style(NamedTuple):
    """How one format renders each part of a question."""

    finding: Callable[[FindingResult, FindingResult | None, StatsConfig], list[str]]
    head: Callable[[QuestionResult], list[str]]
    no_runs: Callable[[QuestionResult], list[str]]
    body: Mapping[str, Callable[[QuestionResult, StatsConfig], list[str]]]
    """Question key -> its own section (Q2's roads and ranks, Q3's families)."""
    verdict: Callable[[QuestionResult], list[str]]


def _walk(questions: Sequence[QuestionResult], stats: StatsConfig, style: _Style) -> list[str]:
    """The questions in order, each rendered by ``style``: Q4 as a finding when it has one."""
    lines: list[str] = []
    for q in questions:
        if q.key == Q4.key and q.finding is not None:
            lines += style.finding(q.finding, q.score, stats)
            continue
        lines += style.head(q)
        if q.verdict == NO_RUNS:
            lines += style.no_runs(q)
            continue
        body = style.body.get(q.key)
        if body is not None:
            lines += body(q, stats)
        lines += style.verdict(q)
    return lines


# --------------------------------------------------------------------------- text
def _text_head(q: QuestionResult) -> list[str]:
    return ["", f"{q.key} [{q.verdict}] {q.title}", f"  claim: {q.claim}", f"  source: {q.source}"]


def _text_q2(q: QuestionResult, stats: StatsConfig) -> list[str]:
    lines = [f"  roads: {q.road}"]
    for i, r in enumerate(q.ranks):
        kind = "" if i == 0 else "second column: "
        lines.append(f"  - {kind}{r.clause}: {r.verdict} ({r.why})")
        lines.append(f"      {_rank_text(r)}")
        lines.append(f"      {_rank_rows(r)}")
    return lines


def _text_q3(q: QuestionResult, stats: StatsConfig) -> list[str]:
    fams = [f for f, _ in q.families]
    lines = [
        "  families: "
        + ", ".join(f"{DRIVER_PARAM}={f} ({n} runs)" for f, n in q.families)
        + f"; {fams[0]} is the reference"
    ]
    for a in q.agreements:
        said = " | ".join(f"{f} {a.results[f].verdict}" for f in fams)
        second = f"; {stats.score}: {a.score_verdict}" if a.score_verdict else ""
        lines.append(f"  - {a.finding.key}: {said} -> {a.verdict}{second}")
        for i, c in enumerate(a.results[fams[0]].clauses):
            cells = " | ".join(f"{f} {_side_by_side(a.results[f].clauses[i])}" for f in fams)
            lines.append(f"      {c.clause}: {cells}")
    if q.verdict != HOLDS:
        lines.append(f"  why: {q.why}")
    return lines


_TEXT = _Style(
    finding=text_finding,
    head=_text_head,
    no_runs=lambda q: [f"  why: {q.why}"],
    body={Q2.key: _text_q2, Q3.key: _text_q3},
    verdict=lambda q: [],  # Q2's clauses say why; Q3 says it when it does not hold
)


def text_questions(questions: Sequence[QuestionResult], stats: StatsConfig) -> list[str]:
    """Q2-Q4 of a condition as text lines (:mod:`mpcil.report.findings_questions`).

    Args:
        questions: the condition's answers, in order.
        stats: the statistics' settings (the second column's score).

    Returns:
        The lines, each question starting with a blank one.
    """
    return _walk(questions, stats, _TEXT)


# --------------------------------------------------------------------------- Markdown
def _md_head(q: QuestionResult) -> list[str]:
    return [f"### {q.key}: {q.title} — **{q.verdict}**", "", f"{q.claim} ({q.source})", ""]


def _md_q2(q: QuestionResult, stats: StatsConfig) -> list[str]:
    lines = [f"Roads: {q.road}.", ""]
    lines += [
        "| clause | verdict | tau | interval | n | rows: training -> held-out (runs) |",
        "|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(q.ranks):
        kind = "" if i == 0 else "second column "
        e = r.evidence
        tau = "-" if e.effect is None else num(e.effect)
        lines.append(
            f"| {kind}`{r.clause}` | {r.verdict} | {tau} | {interval_text(e)} | "
            f"{e.n} | {_rank_rows(r)} |"
        )
    return lines + [""]


def _md_q3(q: QuestionResult, stats: StatsConfig) -> list[str]:
    fams = [f for f, _ in q.families]
    runs = ", ".join(f"`{DRIVER_PARAM}={f}` ({n} runs)" for f, n in q.families)
    lines = [f"Families: {runs}; `{fams[0]}` is the reference.", ""]
    lines += [
        "| finding | clause | " + " | ".join(fams) + " | agree |",
        "|---|---|" + "---|" * len(fams) + "---|",
    ]
    for a in q.agreements:
        second = f"; {stats.score}: {a.score_verdict}" if a.score_verdict else ""
        verdicts = " | ".join(f"**{a.results[f].verdict}**" for f in fams)
        lines.append(f"| {a.finding.key} | (verdict) | {verdicts} | **{a.verdict}**{second} |")
        for i, c in enumerate(a.results[fams[0]].clauses):
            cells = " | ".join(_side_by_side(a.results[f].clauses[i]) for f in fams)
            lines.append(f"| {a.finding.key} | `{c.clause}` | {cells} | |")
    return lines + [""]


_MARKDOWN = _Style(
    finding=md_finding,
    head=_md_head,
    no_runs=lambda q: [f"No runs: {q.why}.", ""],
    body={Q2.key: _md_q2, Q3.key: _md_q3},
    verdict=lambda q: [f"Verdict: **{q.verdict}** ({q.why}).", ""],
)


def md_questions(questions: Sequence[QuestionResult], stats: StatsConfig) -> list[str]:
    """Q2-Q4 of a condition as Markdown sections.

    Args:
        questions: the condition's answers, in order.
        stats: the statistics' settings (the second column's score).

    Returns:
        One section per question, each ending in a blank line.
    """
    return _walk(questions, stats, _MARKDOWN)
