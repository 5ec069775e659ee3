"""One finding as text and as Markdown: its clauses, their evidence and numbers, its verdicts.

Also the number formats and the aligned text table the other sections of the findings' report
share (:mod:`mpcil.report.findings_format`, :mod:`mpcil.report.findings_format_questions`).
"""

from __future__ import annotations

import math
from typing import Any

from mpcil.report.findings_rules import HOLDS, ClauseResult, FindingResult
from mpcil.report.findings_stats import StatsConfig

__all__ = [
    "direction_text",
    "evidence_text",
    "interval_text",
    "md_finding",
    "num",
    "text_finding",
    "text_table",
]


def num(x: float) -> str:
    """A number as the report prints it: whole numbers whole, else three significant digits.

    Args:
        x: the number (``nan`` and ``inf`` print as Python does).

    Returns:
        E.g. ``12``, ``0.123``, ``45.6``; from 100 up in magnitude, no decimals (``1235``).
    """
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
        parts.append(f"{num(a)}{'' if const else ' vs ' + num(b)}{mark} ({s}/{d})")
    more = f", ... ({len(c.seeds) - limit} more)" if len(c.seeds) > limit else ""
    return ", ".join(parts) + more


def _p(p: float | None) -> str:
    return "n/a" if p is None else (f"{p:.2g}" if p < 0.01 else f"{p:.3f}")


def interval_text(e: Any) -> str:
    """An evidence's interval, ``[low, high]``, or ``-`` without one.

    Args:
        e: evidence with ``low`` and ``high`` (:class:`mpcil.report.findings_stats.Evidence`).

    Returns:
        The bracketed interval, or ``-``.
    """
    if e.low is None or e.high is None:
        return "-"
    return f"[{num(e.low)}, {num(e.high)}]"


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
        f" {interval_text(e)} ({e.method})"
        if e.low is not None and e.high is not None
        else " (no interval: too few runs)"
    )
    return f"effect {num(e.effect)}{interval}, n={e.n}, sign test {e.k}/{e.n_sign} p={_p(e.p_sign)}"


def text_table(head: list[str], rows: list[list[str]]) -> list[str]:
    """Columns aligned with two spaces, no trailing blanks.

    Args:
        head: the column names.
        rows: the cells, one list per row.

    Returns:
        The head line, then one line per row.
    """
    width = [max(len(x) for x in col) for col in zip(head, *rows)]
    return ["  ".join(x.ljust(w) for x, w in zip(r, width)).rstrip() for r in [head, *rows]]


def _score_clauses(r: FindingResult, score: str) -> list[ClauseResult]:
    return [c for c in r.clauses if f"{score}[" in c.clause]


def direction_text(stats: StatsConfig) -> str:
    """Which way the second column's score is better.

    Args:
        stats: the statistics' settings (its ``score_direction``).

    Returns:
        ``lower is better`` or ``higher is better``.
    """
    return "lower is better" if stats.score_direction == "minimize" else "higher is better"


def text_finding(r: FindingResult, second: FindingResult | None, stats: StatsConfig) -> list[str]:
    """One finding's lines: claim, clauses with their evidence and numbers, the second column.

    Args:
        r: the finding's result.
        second: its second column's result (None when it reads no CL).
        stats: the statistics' settings (the score's name and direction).

    Returns:
        The lines, the first one blank.
    """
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
            f"  second column, {stats.score} ({direction_text(stats)}) [{second.verdict}] "
            "(its other clauses as above)"
        )
        for c in _score_clauses(second, stats.score):
            lines.append(f"  - {c.clause}: {c.verdict} ({c.why})")
            if c.seeds:
                lines.append(f"      {evidence_text(c)}")
    return lines


def _md_clause(c: ClauseResult, kind: str) -> str:
    """One clause as a row of the finding's Markdown table (``kind``: its label prefix)."""
    e = c.evidence
    effect = "" if e.effect is None else num(e.effect)
    sign = f"{e.k}/{e.n_sign}, {_p(e.p_sign)}" if e.effect is not None else "-"
    verdict = c.verdict + (" (not in the verdict)" if kind == "diagnostic " else "")
    return (
        f"| {kind}`{c.clause}` | {verdict} | {effect} | {interval_text(e)} | {e.n} | {sign} | "
        f"{_numbers(c, 6) or c.why} |"
    )


def md_finding(r: FindingResult, second: FindingResult | None, stats: StatsConfig) -> list[str]:
    """One finding as a Markdown section: claim, a table of its clauses, its verdicts.

    Args:
        r: the finding's result.
        second: its second column's result (None when it reads no CL).
        stats: the statistics' settings (the score's name).

    Returns:
        The section's lines, ending in a blank one.
    """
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
    lines += [_md_clause(c, kind) for c, kind in shown]
    lines += ["", f"Verdict: **{r.verdict}** ({r.why}).", ""]
    if second is not None:
        lines += [f"Second column ({stats.score}): **{second.verdict}** ({second.why}).", ""]
    return lines
