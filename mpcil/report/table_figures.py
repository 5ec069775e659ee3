"""Figure 3 (the closed-loop lateral deviation against the human band) and the ceiling figure.

Both read the table's rows (:class:`mpcil.report.table_rows.RowStats`); Figure 3 also the runs'
``rollout.csv`` and ``human_band.csv`` artifacts from the store.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpcil.report.table_format import _config_cells, ceiling_rows
from mpcil.report.table_rows import CEILING_ROWS, FIGURE_ROWS, RowStats
from mpcil.tracking import with_retry

if TYPE_CHECKING:
    import pandas as pd

    from mpcil.tracking import Tracker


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
