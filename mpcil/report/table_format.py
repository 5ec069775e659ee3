"""Table 1 as text: Markdown, LaTeX, CSV and HTML, ours beside the paper's values.

The cells round as the paper does (two decimals; off-road steps as integers), ``/`` marks an
undefined value, and the Human (held-out) rows of the noise ceiling follow the Human row
(:func:`with_ceilings`).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from mpcil.report import htmlpage
from mpcil.report.htmlpage import Cell
from mpcil.report.table_rows import _PAPER_COL, _POLICY, CEILING_ROWS, GROUPS, METRICS, W1, RowStats
from mpcil.resources import paper_table1

if TYPE_CHECKING:
    import pandas as pd


def _num(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "/"
    return f"{x:.{digits}f}"


def _config_cells(st: RowStats, latex: bool) -> list[str]:
    kind = st.params.get("policy", "")
    algo = st.params.get("algo", "")
    action = st.params.get("action", "")
    if kind == "human":
        return [st.row, "Human", "", "", ""]
    algo_txt = " + ".join(a.upper() for a in algo.split("_")) if algo and algo != "none" else ""
    if latex:
        a = {"delta": r"$\delta$", "delta_rate": r"$\dot{\delta}$"}.get(action, action)
    else:
        a = {"delta": "δ", "delta_rate": "δ̇"}.get(action, action)
    d_la = st.params.get("d_la", "")
    d_la_txt = "/" if kind == "nn" or not d_la else f"{float(d_la):g}"
    return [
        st.row.replace("_", r"\_") if latex else st.row,
        _POLICY.get(kind, kind),
        algo_txt,
        a,
        d_la_txt,
    ]


def _ours(st: RowStats, key: str, std_key: str | None, pm: str) -> str:
    m = st.mean.get(key)
    if m is None or not math.isfinite(m):
        return "/"
    digits = 0 if key == "off_road" and st.n_seeds == 1 else 2
    if std_key is None:
        text = _num(m, digits)
        if st.n_seeds > 1:
            text += f" {pm} {_num(st.std.get(key), 2)}"
        return text
    text = f"{_num(m)} {pm} {_num(st.mean.get(std_key))}"
    if st.n_seeds > 1:
        text += f" ({pm}{_num(st.std.get(key))})"
    return text


def _paper(st: RowStats, key: str, std_key: str | None, pm: str) -> str:
    if st.paper_key is None:
        return ""
    row = paper_table1().loc[st.paper_key]
    m = row[_PAPER_COL[key]]
    if key == "off_road":
        return _num(float(m), 0)
    if std_key is None:
        return _num(float(m))
    s = row[_PAPER_COL[std_key]]
    if not math.isfinite(float(m)):
        return "/"
    return f"{_num(float(m))} {pm} {_num(float(s))}"


def _cells(st: RowStats, latex: bool) -> list[str]:
    pm = r"$\pm$" if latex else "±"
    cells = _config_cells(st, latex)
    for name, key, std_key in GROUPS:
        cells += [_ours(st, key, std_key, pm), _paper(st, key, std_key, pm)]
        if name == W1[2]:
            cells.append(_ours(st, W1[1], None, pm))
    return cells + [str(st.n_seeds)]


def _column_kinds() -> list[str]:
    """Per number column: ``ours``, ``paper`` or ``w1`` (ours, without a paper column)."""
    kinds = []
    for name, _, _ in GROUPS:
        kinds += ["ours", "paper"] + (["w1"] if name == W1[2] else [])
    return kinds


def _headers(latex: bool) -> list[str]:
    head = ["Row", "Policy", "Algorithm", "a", "d_la"]
    if latex:
        head = ["Row", "Policy", "Algorithm", "$a$", "$d_{la}$"]
    for name, _, _ in GROUPS:
        group = name
        name = "$j_y$" if latex and name == "j_y" else ("$d$" if latex and name == "d" else name)
        head += [name, f"{name} (paper)"]
        if group == W1[2]:
            head.append("$W_1$" if latex else W1[0])
    return head + ["seeds"]


def to_frame(stats: Sequence[RowStats]) -> pd.DataFrame:
    """Machine-readable table: config, then per metric ours, its spread over seeds and the
    paper's value.

    Args:
        stats: the rows.

    Returns:
        A DataFrame, one row per table row (the columns of ``--format csv``).
    """
    import pandas as pd

    table = paper_table1()
    records = []
    for st in stats:
        rec: dict[str, Any] = {"row": st.row, "paper_row": st.paper_key or ""}
        for k in ("policy", "algo", "action", "d_la", "plant", "backend", "budget"):
            rec[k] = st.params.get(k, "")
        rec["n_seeds"] = st.n_seeds
        rec["seeds"] = " ".join(st.seeds)
        for ours, paper in METRICS:
            rec[paper] = st.mean.get(ours, math.nan)
            rec[f"{paper}_seed_std"] = st.std.get(ours, math.nan)
            rec[f"{paper}_paper"] = (
                float(table.loc[st.paper_key][paper]) if st.paper_key is not None else math.nan
            )
        rec[W1[1]] = st.mean.get(W1[1], math.nan)
        rec[f"{W1[1]}_seed_std"] = st.std.get(W1[1], math.nan)
        rec["run_ids"] = " ".join(st.run_ids)
        records.append(rec)
    return pd.DataFrame.from_records(records)


def html_table(stats: Sequence[RowStats], caption: str = "") -> str:
    """Table 1 as a self-contained HTML page: ours beside the paper's, in the paper's order.

    The cells are the Markdown table's (same rounding, same ``/`` for undefined values), but
    a row is labelled as in the paper (``1`` ... ``8``, ``Human``; its row key is the cell's
    tooltip) and each metric group's header spans two columns, ours and the paper's (shaded).
    MLflow's artifact view shows the page whole, in an iframe.

    Args:
        stats: the rows (from :func:`aggregate`, in the paper's order).
        caption: a line above the table (e.g. the runs' budget, plant and backend).

    Returns:
        The HTML document.
    """
    first = [Cell(h, rowspan=2) for h in _headers(False)[:5]]
    for name, _, _ in GROUPS:
        first.append(Cell(name, colspan=2))
        if name == W1[2]:
            first.append(Cell(W1[0], rowspan=2))
    first.append(Cell("seeds", rowspan=2))
    second = [c for _ in GROUPS for c in (Cell("ours"), Cell("paper", css="paper"))]
    kinds = _column_kinds()
    rows = []
    for st in with_ceilings(stats):
        cells = _cells(st, False)
        config, numbers = cells[:5], cells[5:-1]
        label = {None: st.row, "human": "Human"}.get(st.paper_key, st.paper_key)
        if st.paper_key is None and st.params.get("policy") == "human":
            label = st.row.replace("human", "Human", 1)  # the held-out rows
        row = [Cell(str(label), css="text", title=st.row)]  # the paper's row label
        row += [Cell(c, css="text") for c in config[1:]]
        row += [Cell(c, css="paper" if k == "paper" else "") for k, c in zip(kinds, numbers)]
        rows.append(row + [Cell(cells[-1])])
    legend = (
        "OL: open-loop error (rad, or rad/s for δ̇); CL: closed-loop likelihood (1/m); W1: "
        "mean per-station Wasserstein distance of d to the human laps' (m, lower is closer; "
        "the Human (held-out) rows: what one unseen human lap scores); "
        "Off-road: time steps; j_y: lateral jerk (m/s^3); d: lateral deviation (m); SRR: "
        "steering reversals per minute (docs/metrics.md). With several seeds each number is "
        "the mean over seeds and ± (or the brackets) the spread over seeds. /: not defined. "
        "Paper: Acerbo et al., IFAC 2023, Table 1."
    )
    grid = htmlpage.table([first, second], rows, caption)
    title = "<h1>Table 1: ours beside the paper's</h1>"
    body = f'{title}\n{grid}\n<p class="note">{legend}</p>'
    return htmlpage.page("Table 1", body)


def ceiling_rows(st: RowStats) -> list[RowStats]:
    """The Human (held-out) rows of a Human row: its ``ceiling/<set>_`` metrics as a row each.

    Args:
        st: the Human row (its runs logged the noise ceiling, :mod:`mpcil.metrics.ceiling`).

    Returns:
        One row per ceiling of :data:`CEILING_ROWS` that has a finite value (none for runs
        made before the ceiling or on ``demos=file``), aggregated over the Human row's seeds.
    """
    out = []
    for name, label in CEILING_ROWS:
        prefix = f"ceiling/{name}_"
        mean = {k[len(prefix) :]: v for k, v in st.mean.items() if k.startswith(prefix)}
        if not any(math.isfinite(v) for v in mean.values()):
            continue
        std = {k[len(prefix) :]: v for k, v in st.std.items() if k.startswith(prefix)}
        out.append(RowStats(label, dict(st.params), list(st.run_ids), mean, std, list(st.seeds)))
    return out


def with_ceilings(stats: Sequence[RowStats]) -> list[RowStats]:
    """``stats`` with the Human (held-out) rows (:func:`ceiling_rows`) after each Human row.

    Args:
        stats: the rows.

    Returns:
        The rows with the ceiling rows inserted.
    """
    out: list[RowStats] = []
    for st in stats:
        out.append(st)
        if st.params.get("policy") == "human" and st.paper_key is not None:
            out += ceiling_rows(st)
    return out


def format_table(stats: Sequence[RowStats], fmt: str = "markdown") -> str:
    """Table 1 as text, with the Human (held-out) rows after the Human row (:func:`with_ceilings`).

    Args:
        stats: the rows (from :func:`mpcil.report.table_select.aggregate`).
        fmt: ``markdown``, ``latex``, ``csv`` or ``html``.

    Returns:
        The table's text.

    Raises:
        ValueError: an unknown format.
    """
    if fmt == "html":
        return html_table(stats)
    stats = with_ceilings(stats)
    if fmt == "csv":
        buf = io.StringIO()
        to_frame(stats).to_csv(buf, index=False, float_format="%.6g")
        return buf.getvalue()
    if fmt == "markdown":
        head = _headers(False)
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(_cells(st, False)) + " |" for st in stats]
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        head = _headers(True)
        spec = "lllll|" + "|".join("ccc" if n == W1[2] else "cc" for n, _, _ in GROUPS) + "|c"
        lines = [r"\begin{tabular}{" + spec + "}", r"\hline", " & ".join(head) + r" \\", r"\hline"]
        lines += [" & ".join(_cells(st, True)) + r" \\" for st in stats]
        lines += [r"\hline", r"\end{tabular}"]
        return "\n".join(lines) + "\n"
    raise ValueError(f"unknown table format {fmt!r}; accepted: markdown, latex, csv, html")
