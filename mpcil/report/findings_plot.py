"""Forest plots of the findings: each clause's mean difference with its interval, per condition.

One figure per finding, one panel per clause (the clauses have their own units), one line per
condition: the effect (mean of ``left - right`` over the paired runs, or of the values minus
the threshold), its bootstrap interval, coloured by the clause's verdict, and the runs'
differences as dots. The dashed line is 0, the claim's threshold. A finding's second column
(the distributional score where a clause reads CL) adds its score clauses as panels. Rendered
with the Agg backend (docs/findings.md, "Reading the forest plot"). Q4 has a forest plot of its
own, and Q2 a scatter of the rows' means on the training road against the held-out road
(:func:`rank_plot`).
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Iterator, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpcil.report.findings_rules import FAILS, HOLDS, ClauseResult, FindingResult

__all__ = ["COLOURS", "figures", "forest", "rank_plot", "write_forest_plots"]

COLOURS = {HOLDS: "tab:green", FAILS: "tab:red"}
"""Verdict -> colour (undetermined: grey)."""
_GREY = "0.45"


def _panels(
    per_condition: Sequence[tuple[str, FindingResult, FindingResult | None]], score: str
) -> list[tuple[str, list[tuple[str, ClauseResult]]]]:
    """(clause text, [(condition, result)]) per panel, in the finding's clause order."""
    panels: dict[str, list[tuple[str, ClauseResult]]] = {}
    for condition, res, second in per_condition:
        clauses = list(res.clauses)
        for c in clauses:
            panels.setdefault(c.clause, []).append((condition, c))
        if second is not None:
            for c in second.clauses:
                if f"{score}[" in c.clause:
                    panels.setdefault(f"second column: {c.clause}", []).append((condition, c))
    return list(panels.items())


def forest(
    per_condition: Sequence[tuple[str, FindingResult, FindingResult | None]],
    score: str = "",
    level: float = 0.95,
) -> Any:
    """The forest plot of one finding.

    Args:
        per_condition: ``(condition, result, second column or None)``, one per condition.
        score: the second column's metric (its clauses are drawn as panels of their own).
        level: the intervals' confidence level (for the legend).

    Returns:
        A matplotlib Figure (close it with ``plt.close``).
    """
    finding = per_condition[0][1].finding
    panels = _panels(per_condition, score)
    heights = [0.5 + 0.32 * len(rows) for _, rows in panels]  # inches per panel
    gap, top, bottom = 0.6, 0.7, 0.6  # inches: between panels (a title), above, below
    total = top + bottom + sum(heights) + gap * (len(panels) - 1)
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(7.5, total),
        gridspec_kw={"height_ratios": heights},
        squeeze=False,
    )
    fig.subplots_adjust(  # fixed margins: no layout pass, one draw per figure
        left=0.2,
        right=0.84,
        top=1 - top / total,
        bottom=bottom / total,
        hspace=gap / (sum(heights) / len(panels)),
    )
    for ax, (text, rows) in zip(axes[:, 0], panels):
        for y, (condition, c) in enumerate(rows):
            e = c.evidence
            colour = COLOURS.get(c.verdict, _GREY)
            diffs = np.asarray(c.diffs, dtype=float)
            if diffs.size:
                jitter = np.linspace(-0.12, 0.12, diffs.size) if diffs.size > 1 else np.zeros(1)
                ax.plot(diffs, y + jitter, ".", color=colour, alpha=0.35, markersize=4)
            if e.effect is None:
                ax.text(0, y, f"{condition}: no runs", va="center", fontsize=7, color=_GREY)
                continue
            if e.low is not None and e.high is not None:
                ax.errorbar(
                    e.effect,
                    y,
                    xerr=[[e.effect - e.low], [e.high - e.effect]],
                    fmt="o",
                    color=colour,
                    capsize=3,
                )
            else:  # too few runs for a verdict: the mean alone, hollow
                ax.plot(e.effect, y, "o", mfc="none", color=colour)
            ax.annotate(
                f"{c.verdict}, n={e.n}",
                (1.0, y),
                xycoords=("axes fraction", "data"),
                xytext=(4, 0),
                textcoords="offset points",
                va="center",
                fontsize=7,
                color=colour,
            )
        ax.axvline(0.0, color="0.3", linestyle="--", linewidth=0.8)
        ax.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=8)
        ax.set_ylim(-0.6, len(rows) - 0.4)
        ax.invert_yaxis()
        ax.tick_params(axis="x", labelsize=7)
        ax.set_title("\n".join(textwrap.wrap(text, 90)), fontsize=8, loc="left")
    axes[-1, 0].set_xlabel(
        f"difference left - right (value - threshold), mean and {level:g} interval; dots: runs",
        fontsize=8,
    )
    fig.suptitle(
        f"{finding.key}: {finding.title}", fontsize=10, x=0.02, y=1 - 0.15 / total, ha="left"
    )
    return fig


def rank_plot(per_condition: Sequence[tuple[str, Any]], level: float) -> Any:
    """Q2: each row's mean on the training road (x) against the held-out road (y).

    Args:
        per_condition: ``(condition, Q2 result)`` with rankings
            (:class:`mpcil.report.findings_questions.QuestionResult`).
        level: the intervals' confidence level (in the titles).

    Returns:
        One panel per metric ranked (CL, then the second column's score); each row a labelled
        dot per condition; the title gives tau, its interval and the verdict, coloured by it.
    """
    metrics = list(dict.fromkeys(r.metric for _, q in per_condition for r in q.ranks))
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.6), squeeze=False)
    markers = "osD^v<>"
    for ax, metric in zip(axes[0], metrics):
        titles = []
        for k, (condition, q) in enumerate(per_condition):
            for r in q.ranks:
                if r.metric != metric or not r.rows:
                    continue
                colour = COLOURS.get(r.verdict, _GREY)
                x = [t.train for t in r.rows]
                y = [t.heldout for t in r.rows]
                ax.scatter(x, y, color=colour, marker=markers[k % len(markers)], label=condition)
                for t in r.rows:
                    ax.annotate(t.row.split("_")[0], (t.train, t.heldout), fontsize=7)
                e = r.evidence
                tau = "undefined" if e.effect is None else f"{e.effect:.2f}"
                ends = f" [{e.low:.2f}, {e.high:.2f}]" if e.low is not None else ""
                titles.append(f"{condition}: tau {tau}{ends}, {r.verdict}")
        ax.set_xlabel(f"{metric}, training road (row mean)")
        ax.set_ylabel(f"heldout/{metric} (row mean)")
        ax.set_title("\n".join(titles), fontsize=8)
        if len(per_condition) > 1:
            ax.legend(fontsize=7)
    fig.suptitle(
        f"Q2: the rows on the training road and on the held-out road ({level:g} intervals)"
    )
    fig.tight_layout()
    return fig


def figures(report: Any) -> Iterator[tuple[str, Any]]:
    """``(file name, figure)`` per finding of ``report`` (:class:`mpcil.findings.Report`):
    ``forest_<key>.png``; then ``forest_Q4.png`` and ``rank_Q2.png`` where a condition has
    their runs. Each figure is closed when the next is made."""
    stats = report.stats
    made: list[tuple[str, Callable[[], Any]]] = []
    for i, key in enumerate(r.finding.key for r in report.conditions[0].results):
        made.append(
            (
                f"forest_{key}.png",
                partial(forest, _per_condition(report, i), stats.score, stats.level),
            )
        )
    q4 = [
        (c.condition, q.finding, q.score)
        for c in report.conditions
        for q in c.questions
        if q.key == "Q4" and q.finding is not None
    ]
    if q4:
        made.append(("forest_Q4.png", partial(forest, q4, stats.score, stats.level)))
    q2 = [
        (c.condition, q)
        for c in report.conditions
        for q in c.questions
        if q.key == "Q2" and q.ranks
    ]
    if q2:
        made.append(("rank_Q2.png", partial(rank_plot, q2, stats.level)))
    for name, make in made:
        fig = make()
        try:
            yield name, fig
        finally:
            plt.close(fig)


def write_forest_plots(report: Any, directory: str | Path) -> list[Path]:
    """One PNG per finding of ``report`` in ``directory``; returns the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures(report):
        fig.savefig(out / name, dpi=110)
        paths.append(out / name)
    return paths


def _per_condition(report: Any, i: int) -> list[tuple[str, FindingResult, FindingResult | None]]:
    return [
        (c.condition, c.results[i], c.score[i] if i < len(c.score) else None)
        for c in report.conditions
    ]
