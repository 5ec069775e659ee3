"""Which runs make a table, and their statistics: groups, conditions, roads, seeds.

Runs of different budgets, plants or MPC backends (:func:`groups`), study conditions
(:func:`by_condition`), driver families (:func:`by_driver`) or roads (:func:`pick_road`) are
never mixed; :func:`aggregate` takes the
newest run per seed and the mean and spread over seeds of each row (paper sec. 4: Table 1).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mpcil.report.table_rows import (
    BASELINE,
    DEFAULT_DRIVER,
    DRIVER_PARAM,
    GROUP_KEYS,
    PRESET_ROWS,
    RowStats,
    RunRecord,
)


def _backend(rec: RunRecord) -> str:
    return rec.params.get("backend", "none") or "none"


def groups(records: Sequence[RunRecord]) -> dict[tuple[str, str, str], list[RunRecord]]:
    """Runs by (budget, plant, backend), the runs of different tables never mixed.

    Rows without an MPC (backend ``none``: NN, Human) join every backend's group of their budget
    and plant, as in the paper's table.

    Args:
        records: the runs.

    Returns:
        ``{(budget, plant, backend): records}``.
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
    """A group key as ``budget=... plant=... backend=...`` (``?`` for an empty value).

    Args:
        key: ``(budget, plant, backend)``.

    Returns:
        The text.
    """
    return " ".join(f"{k}={v or '?'}" for k, v in zip(GROUP_KEYS, key))


def pick_group(
    records: Sequence[RunRecord],
) -> tuple[tuple[str, str, str] | None, list[RunRecord], str]:
    """The group to show (the one with the newest run) and a line saying which, and the others.

    Args:
        records: the runs.

    Returns:
        ``(key, records, message)``: the group's key (None without runs) and runs, and a line for
        stderr naming the other groups and the ``--where`` options that pick them.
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
    """A run's ``condition`` param (the sensitivity study's factor).

    Args:
        rec: the run.

    Returns:
        The condition; :data:`BASELINE` for runs without one (older runs).
    """
    value = rec.params.get("condition", "")
    return value if value not in ("", "none", "None") else BASELINE


def by_condition(records: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Runs per condition, the baseline first (conditions are never mixed in one table).

    Args:
        records: the runs.

    Returns:
        ``{condition: records}``, the baseline first, then by name.
    """
    out: dict[str, list[RunRecord]] = {}
    for rec in records:
        out.setdefault(condition_of(rec), []).append(rec)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] != BASELINE, kv[0])))


def pick_condition(records: Sequence[RunRecord]) -> tuple[list[RunRecord], str]:
    """The runs of one condition: the baseline's if any, else the newest one's.

    Args:
        records: the runs.

    Returns:
        ``(records, message)``: the message names the others and how to pick them (empty if
        there is one condition).
    """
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


def driver_of(rec: RunRecord) -> str:
    """The driver family of a run (:data:`DRIVER_PARAM`, default :data:`DEFAULT_DRIVER`).

    Args:
        rec: a tracked row run.

    Returns:
        The family name, e.g. ``donges`` or ``two_point``.
    """
    return str(rec.params.get(DRIVER_PARAM, "") or DEFAULT_DRIVER)


def by_driver(records: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Runs per driver family, the default family first (families are never mixed in a table:
    a row's mean over two families would be a number of neither).

    Args:
        records: the runs.

    Returns:
        ``{family: records}``, :data:`DEFAULT_DRIVER` first, then by name.
    """
    out: dict[str, list[RunRecord]] = {}
    for rec in records:
        out.setdefault(driver_of(rec), []).append(rec)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] != DEFAULT_DRIVER, kv[0])))


def main_driver(found: Mapping[str, Sequence[RunRecord]]) -> str:
    """The family a report reads: :data:`DEFAULT_DRIVER` if it has runs, else the newest run's.

    Args:
        found: runs per family (:func:`by_driver`), not empty.

    Returns:
        The family's name.
    """
    if DEFAULT_DRIVER in found:
        return DEFAULT_DRIVER
    return max(found, key=lambda f: max(r.start_time for r in found[f]))


def pick_driver(records: Sequence[RunRecord]) -> tuple[list[RunRecord], str]:
    """The runs of one driver family (:func:`main_driver`) and a line naming the others.

    Args:
        records: the runs.

    Returns:
        ``(records, message)``: the message names the other families and how to pick one
        (empty if there is one family).
    """
    found = by_driver(records)
    if len(found) <= 1:
        return list(records), ""
    name = main_driver(found)
    others = ", ".join(f"{f} ({len(v)} runs)" for f, v in found.items() if f != name)
    return found[name], (
        f"mpcil.table: {DRIVER_PARAM}={name}; other driver families, not mixed in: {others}. "
        f"Pick one with --where {DRIVER_PARAM}=NAME"
    )


def _order(rows: Iterable[str]) -> list[str]:
    presets = list(PRESET_ROWS)
    return sorted(set(rows), key=lambda r: (presets.index(r) if r in presets else len(presets), r))


def aggregate(records: Sequence[RunRecord], rows: Sequence[str] | None = None) -> list[RowStats]:
    """Group by row; the newest run per seed; mean and std (ddof=1, 0 for one seed) over seeds
    (our columns' ``± std`` or brackets).

    A seed is the pair (training seed, demonstration seed): runs of several ``demos.seed`` all
    count, and their seeds read ``<seed>/d<demos seed>``.

    Args:
        records: the runs of one table.
        rows: the rows to show, in order (default: every row found, the presets in the paper's
            order first).

    Returns:
        One :class:`RowStats` per row.

    Raises:
        ValueError: a row asked for in ``rows`` has no runs (the message names those that do).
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
