"""Table 1 and Figure 3 from the tracked runs, the paper's values beside ours (an app).

    python -m mpcil.table                                  # Markdown to stdout
    python -m mpcil.table --format latex --figure fig3.png
    python -m mpcil.table --where budget=paper --where plant=pacejka --rows row4_nnmpc_sl_rate
    python -m mpcil.table --track heldout                  # the rows on their held-out road

Reads the FINISHED row runs of an MLflow experiment. Per row and seed (training seed and
demonstration seed) the newest run counts;
with several seeds every number is the mean over seeds, and the spread over seeds is shown as
``± std`` (single-valued columns) or in brackets (columns that are themselves mean ± std, whose
second number is the spread within the lap). Runs of different budgets, plants or MPC backends
are never mixed, nor runs of different study conditions (param ``condition``; the baseline
is shown unless ``--where condition=NAME``): the table shows one such group and says on stderr
which, and how to pick another (``--where budget=paper --where plant=pacejka --where
backend=qp``). A sweep logs its
own Table 1, Figure 3 and the ceiling figure to its parent run when it ends
(:func:`log_to_parent`); ``--log``
also writes them to a report run (``mpcil.kind = report``). See docs/reproduce.md.
"""

from __future__ import annotations

import argparse
import io
import math
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcil.config.where import check_where
from mpcil.report import htmlpage
from mpcil.report.htmlpage import Cell
from mpcil.resources import paper_table1
from mpcil.tracking import (
    KIND_REPORT,
    KIND_ROW,
    TAG_KIND,
    TAG_ROW,
    Tracker,
    TrackingError,
    quiet_run_urls,
    with_retry,
)
from mpcil.tracking.store import open_store

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "PRESET_ROWS",
    "METRICS",
    "RowStats",
    "collect",
    "aggregate",
    "to_frame",
    "format_table",
    "html_table",
    "figure3",
    "figure_label",
    "ceiling_rows",
    "figure_ceiling",
    "with_ceilings",
    "main",
    "run_label",
    "groups",
    "pick_group",
    "pick_road",
    "log_to_parent",
]

PRESET_ROWS: dict[str, str] = {
    "row1_nn_bc": "1",
    "row2_mpc_bc": "2",
    "row3_nnmpc_sl": "3",
    "row4_nnmpc_sl_rate": "4",
    "row5_nnmpc_sl_rate_d9_72": "5",
    "row6_nnmpc_sl_bc_rate_d9_72": "6",
    "row7_nn_bc_sc": "7",
    "row8_nnmpc_sl_sc_rate_d9_72": "8",
    "human": "human",
}
"""Experiment presets (conf/experiment) -> the paper's Table 1 row key."""

FIGURE_ROWS = ("row4_nnmpc_sl_rate", "row5_nnmpc_sl_rate_d9_72", "row8_nnmpc_sl_sc_rate_d9_72")
"""Rows of the paper's Figure 3 discussion: d_la 30 m vs 9.72 m, and 9.72 m with SC."""

METRICS: tuple[tuple[str, str], ...] = (
    ("ol_error_mean", "ol_error_mean"),
    ("ol_error_std", "ol_error_std"),
    ("cl_likelihood", "cl_likelihood"),
    ("off_road", "off_road_steps"),
    ("lateral_jerk_mean", "jerk_mean"),
    ("lateral_jerk_std", "jerk_std"),
    ("lateral_deviation_mean", "d_mean"),
    ("lateral_deviation_std", "d_std"),
    ("srr", "srr_per_min"),
)
"""(our MLflow metric key, the paper CSV column)."""

# Column groups of the paper's Table 1: header, (mean metric, optional within-lap std metric).
GROUPS: tuple[tuple[str, str, str | None], ...] = (
    ("OL", "ol_error_mean", "ol_error_std"),
    ("CL", "cl_likelihood", None),
    ("Off-road", "off_road", None),
    ("j_y", "lateral_jerk_mean", "lateral_jerk_std"),
    ("d", "lateral_deviation_mean", "lateral_deviation_std"),
    ("SRR", "srr", None),
)
W1 = ("W1", "cl_w1", "CL")
"""The column of ``cl_w1`` (ours only, the paper has no such score): header, metric, and the
group it follows."""
CEILING_ROWS: tuple[tuple[str, str], ...] = (
    ("same_driver", "human (held-out, same driver)"),
    ("population", "human (held-out, population)"),
)
"""The Human (held-out) rows: the ``ceiling/<set>_`` metrics of the Human runs, and their label."""
_PAPER_COL = dict(METRICS)
_POLICY = {"nn": "NN", "mpc": "MPC", "nnmpc": "NN-MPC", "human": "Human"}
HUMAN_LABEL = "rH Human"
"""The Human row's run name: after ``r1`` ... ``r8`` when names are sorted."""
_ACTION = {"delta": "δ", "delta_rate": "δ̇"}
GROUP_KEYS = ("budget", "plant", "backend")
"""Params that split the runs into tables that must not be mixed (and ``condition``)."""
BASELINE = "baseline"
"""The ``condition`` of runs with the default choices (docs/findings.md)."""


def run_label(params: Mapping[str, Any]) -> str:
    """A short, distinct run name that reads as Table 1: ``r6 NN-MPC SL+BC δ̇ 9.72``.

    Built from a row's params (``row``, ``policy``, ``algo``, ``action``, ``d_la``, ``seed``):
    the paper's row number for a preset, the policy, the algorithm's stages, the action and
    the look-ahead in metres (none for the NN, which has no horizon); ``s<seed>`` if not 0.
    The Human row is ``rH Human``, so that sorting the names (the MLflow UI's "Run Name"
    column) gives the paper's order: ``r1`` ... ``r8``, then ``rH`` (digits sort before
    letters in every collation).

    Args:
        params: the row's params.

    Returns:
        The run name.
    """
    policy = str(params.get("policy", ""))
    parts = []
    if policy == "human":
        parts.append(HUMAN_LABEL)
    else:
        key = PRESET_ROWS.get(str(params.get("row", "")))
        if key is not None:
            parts.append(f"r{key}")
        parts.append(_POLICY.get(policy, policy))
        algo = str(params.get("algo", ""))
        if algo and algo != "none":
            parts.append("+".join(a.upper() for a in algo.split("_")))
        action = str(params.get("action", ""))
        parts.append(_ACTION.get(action, action))
        d_la = params.get("d_la")
        if policy != "nn" and d_la not in (None, ""):
            try:
                parts.append(f"{float(d_la):g}")
            except (TypeError, ValueError):
                parts.append(str(d_la))
    seed = params.get("seed")
    if seed not in (None, "", 0, "0"):
        parts.append(f"s{seed}")
    return " ".join(p for p in parts if p)


@dataclass
class RunRecord:
    run_id: str
    row: str
    params: dict[str, str]
    metrics: dict[str, float]
    start_time: int
    end_time: int = 0


@dataclass
class RowStats:
    """One table row: its configuration and our metrics aggregated over seeds."""

    row: str
    params: dict[str, str]
    run_ids: list[str]
    mean: dict[str, float]
    std: dict[str, float]
    seeds: list[str] = field(default_factory=list)

    @property
    def paper_key(self) -> str | None:
        return PRESET_ROWS.get(self.row)

    @property
    def n_seeds(self) -> int:
        return len(self.run_ids)


# --------------------------------------------------------------------------- reading
def record_of(r: Any) -> RunRecord:
    """The :class:`RunRecord` of an MLflow run (its row tag, or its name when untagged)."""
    row = r.data.tags.get(TAG_ROW) or r.info.run_name
    return RunRecord(
        r.info.run_id,
        row,
        dict(r.data.params),
        dict(r.data.metrics),
        r.info.start_time or 0,
        r.info.end_time or 0,
    )


def param_matches(params: dict[str, str], key: str, value: str) -> bool:
    """Whether a run's ``params[key]`` is ``value`` (``--where key=value``)."""
    got = params.get(key, "")
    if key == "backend":  # rows without an MPC (NN, Human) belong to every backend's table
        return got in (str(value), "none", "")
    if key == "condition" and got in ("", "none", "None"):  # older runs: the baseline's
        return str(value) == BASELINE
    return got == str(value)


def collect(tracker: Tracker, where: dict[str, str] | None = None) -> list[RunRecord]:
    """FINISHED row runs of the experiment whose params match ``where``.

    ``backend=X`` keeps the runs of backend X and the rows without an MPC (backend ``none``).

    Args:
        tracker: the experiment's tracker.
        where: param -> value filters (``--where``; None: all runs).

    Returns:
        The matching runs' records.

    Raises:
        ValueError: a filter names a param no run has, or the filters keep no run
            (:func:`mpcil.config.where.check_where`: one line naming what is accepted).
    """
    runs = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}' and attributes.status = 'FINISHED'")
    records = [record_of(r) for r in runs]
    where = where or {}
    check_where(where, [r.params for r in records], param_matches)
    return [r for r in records if all(param_matches(r.params, k, v) for k, v in where.items())]


def _backend(rec: RunRecord) -> str:
    return rec.params.get("backend", "none") or "none"


def groups(records: Sequence[RunRecord]) -> dict[tuple[str, str, str], list[RunRecord]]:
    """Runs by (budget, plant, backend), the runs of different tables never mixed.

    Rows without an MPC (backend ``none``: NN, Human) join every backend's group of their
    budget and plant, as in the paper's table.
    """
    by_bp: dict[tuple[str, str], list[RunRecord]] = {}
    for rec in records:
        by_bp.setdefault((rec.params.get("budget", ""), rec.params.get("plant", "")), []).append(
            rec
        )
    out: dict[tuple[str, str, str], list[RunRecord]] = {}
    for (budget, plant), recs in by_bp.items():
        backends = sorted({_backend(r) for r in recs} - {"none"})
        for be in backends or ["none"]:
            out[(budget, plant, be)] = [r for r in recs if _backend(r) in (be, "none")]
    return out


def group_text(key: tuple[str, str, str]) -> str:
    return " ".join(f"{k}={v or '?'}" for k, v in zip(GROUP_KEYS, key))


def pick_group(
    records: Sequence[RunRecord],
) -> tuple[tuple[str, str, str] | None, list[RunRecord], str]:
    """The group to show (the one with the newest run) and a line saying which, and the others.

    Returns ``(key, records, message)``; the message names the other groups and the
    ``--where`` options that pick them.
    """
    found = groups(records)
    if not found:
        return None, [], ""
    key = max(found, key=lambda k: (max(r.start_time for r in found[k]), len(found[k])))
    rows = {r.row for r in found[key]}
    msg = f"mpcil.table: {group_text(key)}: {len(rows)} row(s) from {len(found[key])} run(s)"
    others = [k for k in found if k != key]
    if others:
        listed = "; ".join(f"{group_text(k)} ({len(found[k])} runs)" for k in others)
        pick = " ".join(f"--where {k}={v}" for k, v in zip(GROUP_KEYS, others[0]))
        msg += f". Other groups, not mixed in: {listed}. Pick one with e.g. {pick}"
    return key, found[key], msg


def condition_of(rec: RunRecord) -> str:
    """A run's ``condition`` param (the sensitivity study's factor); older runs are baseline."""
    value = rec.params.get("condition", "")
    return value if value not in ("", "none", "None") else BASELINE


def by_condition(records: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Runs per condition, the baseline first (conditions are never mixed in one table)."""
    out: dict[str, list[RunRecord]] = {}
    for rec in records:
        out.setdefault(condition_of(rec), []).append(rec)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] != BASELINE, kv[0])))


def pick_condition(records: Sequence[RunRecord]) -> tuple[list[RunRecord], str]:
    """The runs of one condition: the baseline's if any, else the only or the newest one; and a
    line naming the others and how to pick them (empty if there is one condition)."""
    found = by_condition(records)
    if len(found) <= 1:
        return list(records), ""
    name = (
        BASELINE
        if BASELINE in found
        else max(found, key=lambda c: max(r.start_time for r in found[c]))
    )
    others = ", ".join(f"{c} ({len(v)} runs)" for c, v in found.items() if c != name)
    return found[name], (
        f"mpcil.table: condition={name}; other conditions, not mixed in: {others}. "
        "Pick one with --where condition=NAME"
    )


def _order(rows: Iterable[str]) -> list[str]:
    presets = list(PRESET_ROWS)
    return sorted(set(rows), key=lambda r: (presets.index(r) if r in presets else len(presets), r))


def aggregate(records: Sequence[RunRecord], rows: Sequence[str] | None = None) -> list[RowStats]:
    """Group by row; the newest run per seed; mean and std (ddof=1, 0 for one seed) over seeds.

    A seed is the pair (training seed, demonstration seed): runs of several ``demos.seed`` all
    count, and their seeds read ``<seed>/d<demos seed>``.

    A row asked for in ``rows`` but without runs raises a ValueError naming what exists.
    """
    by_row: dict[str, dict[tuple[str, str], RunRecord]] = {}
    for rec in sorted(records, key=lambda r: (r.start_time, r.end_time)):
        key = (rec.params.get("seed", "0"), rec.params.get("demos_seed", ""))
        by_row.setdefault(rec.row, {})[key] = rec  # newest wins
    wanted = list(rows) if rows else _order(by_row)
    missing = [r for r in wanted if r not in by_row]
    if missing:
        raise ValueError(
            f"no FINISHED runs for row(s) {', '.join(missing)}; rows with runs: "
            f"{', '.join(_order(by_row)) or 'none'}"
        )
    out = []
    for row in wanted:
        keys = sorted(by_row[row], key=lambda k: (len(k[0]), k[0], len(k[1]), k[1]))
        recs = [by_row[row][k] for k in keys]
        one_demos = len({d for _, d in keys}) == 1
        seeds = [s if one_demos else f"{s}/d{d}" for s, d in keys]
        names = sorted({k for r in recs for k in r.metrics})
        mean: dict[str, float] = {}
        std: dict[str, float] = {}
        for k in names:
            vals = np.array([r.metrics.get(k, math.nan) for r in recs], dtype=float)
            mean[k] = float(np.mean(vals))
            std[k] = float(np.std(vals, ddof=1)) if vals.size > 1 else 0.0
        params = dict(recs[-1].params)
        params.pop("seed", None)
        out.append(RowStats(row, params, [r.run_id for r in recs], mean, std, seeds))
    return out


ROADS = ("train", "heldout")
"""``--track``: each run's metrics on the road it was trained on, or on its held-out road."""
HELDOUT = "heldout/"
"""Prefix of the held-out road's metrics (:mod:`mpcil.experiment.heldout`)."""
_PAPER_ROAD = {
    "track": "paper",
    "track_seed": "0",
    "track.length": "1200.0",
    "track.lane_width": "3.5",
}
"""The training-road params of a run recorded before roads were a config group."""


def _road(params: Mapping[str, str], key: str) -> tuple[tuple[str, str], ...]:
    """A road's identity in a run's params: its option (``key``) and its ``key.*`` values."""
    if key == "track" and "track" not in params:
        params = {**_PAPER_ROAD, **params}
    return tuple(
        sorted(
            (k, str(v))
            for k, v in params.items()
            if k in (key, f"{key}_seed") or k.startswith(f"{key}.")
        )
    )


def pick_road(records: Sequence[RunRecord], track: str = "train") -> tuple[list[RunRecord], str]:
    """The runs of one road, their metrics on it (``--track``).

    ``train``: every run's own metrics, of the runs trained on one road (params ``track``,
    ``track_seed`` and ``track.*``; runs before roads were a config group: the paper's). ``heldout``: the runs
    with ``heldout/`` metrics, those metrics under their plain names (so the table reads them
    as Table 1's), of one training road and one held-out road (params ``eval_track``,
    ``eval_track_seed``, ``eval_track.*``).
    Several roads are never mixed: the one with the newest run is shown.

    Args:
        records: the runs.
        track: ``train`` or ``heldout``.

    Returns:
        ``(records, message)``: the message (for stderr) names the road shown and the others,
        empty when there is nothing to say.

    Raises:
        ValueError: an unknown ``track``, or ``heldout`` without runs evaluated on a held-out
            road (one line saying how to make them).
    """
    if track not in ROADS:
        raise ValueError(f"--track {track!r} is unknown; accepted: {', '.join(ROADS)}")
    keys = ("track",) if track == "train" else ("track", "eval_track")
    recs = list(records)
    if track == "heldout":
        recs = [
            RunRecord(
                r.run_id,
                r.row,
                r.params,
                {k[len(HELDOUT) :]: v for k, v in r.metrics.items() if k.startswith(HELDOUT)},
                r.start_time,
                r.end_time,
            )
            for r in recs
            if any(k.startswith(HELDOUT) for k in r.metrics)
        ]
        if not recs:
            raise ValueError(
                "--track heldout: no run has heldout/ metrics; run the rows with a held-out "
                "road, e.g. python -m mpcil.run track@eval_track=generated (docs/track.md)"
            )
    found: dict[tuple[Any, ...], list[RunRecord]] = {}
    for r in recs:
        found.setdefault(tuple(_road(r.params, k) for k in keys), []).append(r)
    if len(found) <= 1 and track == "train":
        return recs, ""
    key = max(found, key=lambda k: max(r.start_time for r in found[k]))

    def text(road: tuple[Any, ...]) -> str:
        return " / ".join(
            ", ".join(f"{k}={v}" for k, v in part if k in ("track", "eval_track") or "seed" in k)
            for part in road
        )

    msg = f"mpcil.table: --track {track}: {text(key)}"
    if track == "heldout":
        msg += " (the paper's columns are the paper's road's)"
    others = [k for k in found if k != key]
    if others:
        listed = "; ".join(f"{text(k)} ({len(found[k])} runs)" for k in others)
        msg += (
            f". Other roads, not mixed in: {listed}. Pick one with --where, e.g. --where track=NAME"
        )
    return found[key], msg


# --------------------------------------------------------------------------- formatting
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
    """Machine-readable table: config, then per metric ours, seed std and the paper's value."""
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
    """``stats`` with the Human (held-out) rows (:func:`ceiling_rows`) after each Human row."""
    out: list[RowStats] = []
    for st in stats:
        out.append(st)
        if st.params.get("policy") == "human" and st.paper_key is not None:
            out += ceiling_rows(st)
    return out


def format_table(stats: Sequence[RowStats], fmt: str = "markdown") -> str:
    """Table 1 as ``markdown``, ``latex``, ``csv`` or ``html`` text, with the Human
    (held-out) rows after the Human row (:func:`with_ceilings`)."""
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


# --------------------------------------------------------------------------- figure
def _artifact_csv(tracker: Tracker, run_id: str, name: str, dst: str) -> pd.DataFrame | None:
    try:
        path = with_retry(tracker.client.download_artifacts, run_id, name, dst)
    except Exception:  # noqa: BLE001 - artifact missing (an older run)
        return None
    import pandas as pd

    return pd.read_csv(path)


_FIGURE_ACTION = {"delta": r"$\delta$", "delta_rate": r"$\dot{\delta}$"}
"""The actions as matplotlib mathtext (a combining dot over δ renders poorly in a PNG)."""


def figure_label(st: RowStats) -> str:
    """A Figure 3 panel's label: ``row 4: NN-MPC SL $\\dot{\\delta}$, $d_{la}$ = 30 m (CL 1.32)``.

    Args:
        st: the row (its params and metrics).

    Returns:
        The paper's row number (or the row key), the policy, stages, action and look-ahead, and
        the row's CL likelihood when it has one.
    """
    if st.params.get("policy") == "human":
        return "Human"
    _, policy, algo, _, d_la = _config_cells(st, latex=False)
    action = _FIGURE_ACTION.get(st.params.get("action", ""), st.params.get("action", ""))
    head = f"row {st.paper_key}" if st.paper_key is not None else st.row
    text = f"{head}: " + " ".join(p for p in (policy, algo.replace(" + ", "+"), action) if p)
    if d_la != "/":
        text += f", $d_{{la}}$ = {d_la} m"
    cl = st.mean.get("cl_likelihood")
    if cl is not None and math.isfinite(cl):
        text += f" (CL {cl:.2f})"
    return text


def figure3(
    tracker: Tracker,
    stats: Sequence[RowStats],
    rows: Sequence[str] | None = None,
    artifacts: str = "",
):
    """Figure 3: the closed-loop d over sigma of ``rows``, one panel each, against the human band.

    The panels are stacked and share their axes (:func:`mpcil.report.figures.plot_rows`), so rows whose
    curves overlap (4, 5 and 8) are each seen against the band. Uses each run's ``rollout.csv``
    and ``human_band.csv`` artifacts (first seed of a row).

    Args:
        tracker: the store of the runs.
        stats: the table's rows.
        rows: the rows to plot, top to bottom (default: 4, 5 and 8 when present, else the first
            three rows that are not the Human row).
        artifacts: the runs' artifact directory of the laps (``heldout/``: the held-out road's).

    Returns:
        The matplotlib Figure, one Axes per row.
    """
    from mpcil.report.figures import HumanBand, plot_rows

    by_row = {st.row: st for st in stats}
    wanted = list(rows) if rows else [r for r in FIGURE_ROWS if r in by_row]
    if not wanted:
        wanted = [r for r in by_row if r != "human"][:3]
    missing = [r for r in wanted if r not in by_row]
    if missing:
        raise ValueError(
            f"figure rows without runs: {', '.join(missing)}; accepted: {', '.join(by_row)}"
        )
    band, lane_width, curves = None, None, {}
    with tempfile.TemporaryDirectory() as tmp:
        for row in wanted:
            run_id = by_row[row].run_ids[0]
            dst = Path(tmp) / run_id
            dst.mkdir()
            if band is None:
                b = _artifact_csv(tracker, run_id, f"{artifacts}human_band.csv", str(dst))
                band = HumanBand.from_columns(b) if b is not None else None
            roll = _artifact_csv(tracker, run_id, f"{artifacts}rollout.csv", str(dst))
            if roll is None:
                raise ValueError(f"run {run_id} of row {row} has no rollout.csv artifact")
            if "lap" in roll:
                roll = roll[roll["lap"] == roll["lap"].min()]
            lane_width = float(roll["lane_width"].iloc[0]) if "lane_width" in roll else lane_width
            curves[figure_label(by_row[row])] = (roll["sigma"].to_numpy(), roll["d"].to_numpy())
        if band is None:
            raise ValueError("none of the figure's runs has a human_band.csv artifact")
    return plot_rows(
        band,
        curves,
        lane_width=lane_width,
        title="Lateral deviation $d$ over $\\sigma$ against the human mean ± 2 std (cf. paper Fig. 3)",
    )


def figure_ceiling(stats: Sequence[RowStats]):
    """The rows' CL and W1 against the Human (held-out) rows: one dot per row, the ceilings shaded.

    Args:
        stats: the table's rows (from :func:`aggregate`); the Human row must have logged the
            noise ceiling (:mod:`mpcil.metrics.ceiling`).

    Returns:
        A matplotlib Figure with two Axes, CL (1/m) and ``cl_w1`` (m, log scale), a row per
        line; each Axes shades, per ceiling, the mean over its laps +- their spread.

    Raises:
        ValueError: no Human row with a ceiling, or no other row.
    """
    import matplotlib.pyplot as plt

    human = next((st for st in stats if st.params.get("policy") == "human"), None)
    ceilings = ceiling_rows(human) if human is not None else []
    rows = [st for st in stats if st.params.get("policy") != "human"]
    if not ceilings or not rows:
        raise ValueError(
            "the ceiling figure needs a Human row that logged the noise ceiling (python -m "
            "mpcil.recompute --ceiling) and at least one other row"
        )
    labels = [f"row {st.paper_key}" if st.paper_key is not None else st.row for st in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 1.6 + 0.42 * len(rows)), dpi=120, sharey=True)
    y = np.arange(len(rows))
    shades = ("tab:green", "tab:blue")
    for ax, (key, unit) in zip(axes, (("cl_likelihood", "1/m"), ("cl_w1", "m"))):
        for (name, _), ceiling, color in zip(CEILING_ROWS, ceilings, shades):
            mid = ceiling.mean.get(key, math.nan)
            half = ceiling.mean.get(f"{key}_lap_std", 0.0)
            if math.isfinite(mid):
                label = f"one held-out lap, {name.replace('_', ' ')} (mean ± std over laps)"
                ax.axvspan(max(mid - half, 1e-3), mid + half, color=color, alpha=0.15, label=label)
                ax.axvline(mid, color=color, lw=1.0)
        values = [st.mean.get(key, math.nan) for st in rows]
        ax.plot(values, y, "o", color="black", label="the row's closed-loop lap")
        ax.set_xlabel(f"{'CL' if key == 'cl_likelihood' else 'W1'} ({unit})")
        ax.grid(axis="x", alpha=0.3)
        if key == "cl_w1":
            from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
    axes[0].set_yticks(y, labels)
    axes[0].invert_yaxis()
    axes[0].set_title("CL: higher = nearer the human mean", fontsize=9)
    axes[1].set_title("W1: lower = nearer the human laps", fontsize=9)
    axes[1].legend(loc="lower right", fontsize=7)
    fig.suptitle("Closed loop against the noise ceiling: what one unseen human lap scores")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- app
def log_to_parent(tracker: Tracker, parent_run_id: str, run_ids: Sequence[str]) -> str:
    """Log a sweep's Table 1 and Figure 3 to its parent run; returns what was logged.

    ``table1.html`` (the page the UI's artifact view shows whole: :func:`html_table`),
    ``table1.md``, ``table1.csv`` and ``table1.json`` (``mlflow.log_table``: the UI's
    artifact view shows it as a table) from the FINISHED runs ``run_ids``, and
    ``figure3.png`` if at least one of them is not the Human row. A sweep over several
    budgets, plants or backends gets one table per group, suffixed with the group.
    """
    records = [record_of(with_retry(tracker.client.get_run, rid)) for rid in dict.fromkeys(run_ids)]
    found: dict[tuple[str, ...], Any] = {}
    conditions = by_condition(records)
    for cond, recs_of in conditions.items():
        for key, recs in groups(recs_of).items():
            found[(*key, cond) if len(conditions) > 1 else key] = recs
    run = tracker.open_run(parent_run_id)
    logged = []
    for group, recs in found.items():
        suffix = "" if len(found) == 1 else "_" + "_".join(v or "none" for v in group)
        stats = aggregate(recs)
        caption = " ".join(f"{k}={v or '?'}" for k, v in zip((*GROUP_KEYS, "condition"), group))
        caption += f": {len(stats)} row(s) from {len(recs)} run(s)"
        run.log_text(html_table(stats, caption), f"table1{suffix}.html")
        run.log_text(format_table(stats, "markdown"), f"table1{suffix}.md")
        run.log_text(format_table(stats, "csv"), f"table1{suffix}.csv")
        with_retry(tracker.client.log_table, parent_run_id, to_frame(stats), f"table1{suffix}.json")
        logged.append(f"table1{suffix}.html/.md/.csv/.json ({len(stats)} rows)")
        if any(st.row != "human" for st in stats):
            import matplotlib.pyplot as plt

            fig = figure3(tracker, stats)
            run.log_figure(fig, f"figure3{suffix}.png")
            plt.close(fig)
            logged.append(f"figure3{suffix}.png")
            if any(ceiling_rows(st) for st in stats if st.params.get("policy") == "human"):
                fig = figure_ceiling(stats)
                run.log_figure(fig, f"ceiling{suffix}.png")
                plt.close(fig)
                logged.append(f"ceiling{suffix}.png")
    return "logged " + ", ".join(logged)


def _log_report(tracker: Tracker, texts: dict[str, str], figure_path: Path | None) -> str:
    found = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_REPORT}'", max_results=1)
    if found:
        run = tracker.open_run(found[0].info.run_id)
        tracker.set_status(run.run_id, "RUNNING")
    else:
        run = tracker.start_run("table1", {TAG_KIND: KIND_REPORT})
    for name, text in texts.items():
        run.log_text(text, name)
    if figure_path is not None:
        run.log_file(figure_path)
    run.finish("FINISHED")
    return run.run_id


def parse_where(items: Sequence[str]) -> dict[str, str]:
    """``--where PARAM=VALUE`` items as a dict (ValueError on an item without ``=``)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--where {item!r}: expected PARAM=VALUE, e.g. budget=paper")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mpcil.table", description=__doc__.split("\n")[0])
    p.add_argument("--format", choices=("markdown", "latex", "csv", "html"), default="markdown")
    p.add_argument("--experiment", default="mpcil", help="MLflow experiment (default: mpcil)")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    p.add_argument(
        "--rows",
        nargs="+",
        default=None,
        help="rows (run names) to include, in order (default: all found)",
    )
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="keep runs whose param matches, e.g. --where budget=paper (repeatable)",
    )
    p.add_argument(
        "--track",
        choices=ROADS,
        default="train",
        help="train: the metrics on the road each run was trained on (default); heldout: on its "
        "held-out road (metrics heldout/*, docs/track.md)",
    )
    p.add_argument("--figure", default=None, metavar="PATH", help="write Figure 3 (png/pdf/svg)")
    p.add_argument(
        "--figure-rows",
        nargs="+",
        default=None,
        help=f"rows of the figure (default: {', '.join(FIGURE_ROWS)})",
    )
    p.add_argument(
        "--ceiling-figure",
        default=None,
        metavar="PATH",
        help="write the rows' CL and W1 against the noise ceiling (png/pdf/svg)",
    )
    p.add_argument("--output", default=None, metavar="PATH", help="also write the table here")
    p.add_argument(
        "--log",
        action="store_true",
        help="also log the table (and figure) to a report run of the experiment",
    )
    p.add_argument(
        "--no-log",
        action="store_true",
        help="do not log anything (the default; kept for old scripts)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    import os

    args = build_parser().parse_args(argv)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    quiet_run_urls()
    try:
        tracker = open_store(args.tracking_uri, args.experiment)
        records = collect(tracker, parse_where(args.where))
        records, message = pick_road(records, args.track)
        if message:
            print(message, file=sys.stderr, flush=True)
        records, message = pick_condition(records)
        if message:
            print(message, file=sys.stderr, flush=True)
        _, records, message = pick_group(records)
        if message:
            print(message, file=sys.stderr, flush=True)
        stats = aggregate(records, args.rows)
        text = format_table(stats, args.format)
        figure_path = None
        if args.figure:
            where = HELDOUT if args.track == "heldout" else ""
            fig = figure3(tracker, stats, args.figure_rows, artifacts=where)
            figure_path = Path(args.figure)
            figure_path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(figure_path)
        if args.ceiling_figure:
            path = Path(args.ceiling_figure)
            path.parent.mkdir(parents=True, exist_ok=True)
            figure_ceiling(stats).savefig(path)
            print(f"ceiling figure written to {path}", file=sys.stderr)
        if args.output:
            Path(args.output).write_text(text)
        if args.log and not args.no_log:
            ext = {"markdown": "md", "latex": "tex", "csv": "csv", "html": "html"}[args.format]
            try:
                _log_report(tracker, {f"table1.{ext}": text}, figure_path)
            except Exception as exc:  # noqa: BLE001 - a read-only store still gets its table
                print(
                    f"mpcil.table: warning: the report run was not logged ({_short(exc)})",
                    file=sys.stderr,
                    flush=True,
                )
    except (ValueError, TrackingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    if figure_path is not None:
        print(f"figure written to {figure_path}", file=sys.stderr)
    return 0


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:300] + "..."


def cli() -> None:
    """Console-script entry point (``mpcil-table``)."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
