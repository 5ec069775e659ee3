"""Table 1's rows: the presets and columns, a run's label and record, a row's statistics.

What the other table modules share: which experiment presets are the paper's rows
(:data:`PRESET_ROWS`), the metric columns beside the paper's (:data:`METRICS`, :data:`GROUPS`), the
run name that reads as Table 1 (:func:`run_label`), one MLflow run as a :class:`RunRecord` and one
table row as a :class:`RowStats`. Used by :mod:`mpcil.table` (the app) and
:mod:`mpcil.report.table_select`, :mod:`mpcil.report.table_format`,
:mod:`mpcil.report.table_figures`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from mpcil.tracking import TAG_ROW

if TYPE_CHECKING:
    from mlflow.entities import Run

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

DRIVER_PARAM = "demos.driver"
"""The param naming a run's driver family (the config key ``demos.driver``, docs/human.md)."""

DEFAULT_DRIVER = "donges"
"""The driver family of a run without that param: the two-level Donges model (docs/human.md)."""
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
    """One FINISHED row run as the table reads it: its id, row, params, metrics and times (ms since
    the epoch; the newest run per seed counts).
    """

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
        """The paper's Table 1 row key of a preset row (``"1"`` ... ``"8"``, ``"human"``), else None."""
        return PRESET_ROWS.get(self.row)

    @property
    def n_seeds(self) -> int:
        """Number of seeds (runs) the row aggregates."""
        return len(self.run_ids)


def record_of(r: Run) -> RunRecord:
    """The :class:`RunRecord` of an MLflow run.

    Args:
        r: the run (its info, params, metrics and tags).

    Returns:
        The record; its row is the run's ``mpcil.row`` tag, or its name when untagged.
    """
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
    """Whether a run's ``params[key]`` is ``value`` (``--where key=value``).

    Rows without an MPC (backend ``none``: NN, Human) match every ``backend``; runs without a
    ``condition`` param (older runs) are the baseline's, runs without a ``demos.driver`` param
    the default family's (:data:`DEFAULT_DRIVER`).

    Args:
        params: the run's params.
        key: the param.
        value: the value asked for.

    Returns:
        True when the run matches.
    """
    got = params.get(key, "")
    if key == "backend":  # rows without an MPC (NN, Human) belong to every backend's table
        return got in (str(value), "none", "")
    if key == "condition" and got in ("", "none", "None"):  # older runs: the baseline's
        return str(value) == BASELINE
    if key == DRIVER_PARAM and got == "":  # runs from before the second family: Donges's
        return str(value) == DEFAULT_DRIVER
    return got == str(value)
