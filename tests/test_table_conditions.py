"""Table 1 over a sensitivity study: every demonstration seed counts, conditions never mix,
``--where condition=X`` picks one; driver families (``demos.driver``) never mix either. Before this, the newest run per training
seed hid the other demonstration seeds, and the conditions' runs were mixed by age."""

from __future__ import annotations

import time

import pandas as pd
import pytest

from mpcil import table
from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker

MPC = {
    "policy": "mpc",
    "algo": "bc",
    "action": "delta",
    "d_la": 30.0,
    "budget": "paper",
    "plant": "pacejka",
    "backend": "qp",
}


def _log(
    tracker: Tracker,
    seed: int,
    demos: int,
    cl: float,
    condition: str | None,
    row="row2_mpc_bc",
    driver: str | None = None,
) -> str:
    run = tracker.start_run(row, {TAG_KIND: KIND_ROW, TAG_ROW: row})
    params = {**MPC, "seed": seed, "demos_seed": demos}
    if row == "human":
        params.update(policy="human", algo="none", backend="none")
    if condition is not None:
        params["condition"] = condition
    if driver is not None:
        params["demos.driver"] = driver
    run.log_params(params)
    run.log_metrics({"cl_likelihood": cl, "off_road": 0.0})
    run.finish("FINISHED")
    time.sleep(0.002)
    return run.run_id


@pytest.fixture
def tracker(mlflow_uri: str) -> Tracker:
    return Tracker(mlflow_uri, "cond")


def _csv(capsys, uri: str, *where: str) -> tuple[pd.DataFrame, str]:
    args = ["--experiment", "cond", "--tracking-uri", uri, "--format", "csv"]
    for w in where:
        args += ["--where", w]
    assert table.main(args) == 0
    out, err = capsys.readouterr()
    return pd.read_csv(pd.io.common.StringIO(out), dtype={"seeds": str}), err


def test_every_demos_seed_counts_and_conditions_are_not_mixed(tracker, capsys):
    cls = {}
    for s in range(3):
        for d in range(3):
            cls[(s, d)] = 0.5 + 0.1 * s + 0.01 * d
            _log(tracker, s, d, cls[(s, d)], "baseline")
    for s in range(3):
        _log(tracker, s, 0, 5.0, "sc_raw")  # newer, another condition
    frame, err = _csv(capsys, tracker.uri)
    assert frame["n_seeds"][0] == 9
    assert frame["cl_likelihood"][0] == pytest.approx(sum(cls.values()) / 9)
    assert frame["seeds"][0].split() == [f"{s}/d{d}" for s in range(3) for d in range(3)]
    assert "condition=baseline; other conditions, not mixed in: sc_raw (3 runs)" in err
    frame, err = _csv(capsys, tracker.uri, "condition=sc_raw")
    assert frame["n_seeds"][0] == 3 and frame["cl_likelihood"][0] == 5.0
    assert frame["seeds"][0].split() == ["0", "1", "2"] and "other conditions" not in err


def test_runs_without_a_condition_param_are_the_baseline(tracker, capsys):
    _log(tracker, 0, 0, 0.7, None)
    _log(tracker, 1, 0, 0.9, "baseline")
    frame, err = _csv(capsys, tracker.uri)
    assert frame["n_seeds"][0] == 2 and frame["cl_likelihood"][0] == pytest.approx(0.8)
    assert "other conditions" not in err


def test_a_sweep_of_several_conditions_logs_one_table_per_condition(tracker):
    ids = [
        _log(tracker, 0, 0, 1.2, "baseline", row="human"),
        _log(tracker, 0, 0, 0.9, "long_preview", row="human"),
    ]
    parent = tracker.start_run("sweep", {TAG_KIND: "sweep"})
    text = table.log_to_parent(tracker, parent.run_id, ids)
    arts = {a.path for a in tracker.client.list_artifacts(parent.run_id)}
    assert "table1_paper_pacejka_none_baseline.csv" in arts, arts
    assert "table1_paper_pacejka_none_long_preview.csv" in arts and "(1 rows)" in text


def test_driver_families_are_not_mixed_and_the_default_family_is_shown(tracker, capsys):
    """A generalisation study holds both families' runs of every row: a mean over both would be
    a number of neither. Runs without the param (before the second family) are Donges's."""
    _log(tracker, 0, 0, 0.6, None)
    _log(tracker, 1, 0, 0.8, None, driver="donges")
    for s in range(3):
        _log(tracker, s, 0, 2.0, None, driver="two_point")  # newer: still not the default
    frame, err = _csv(capsys, tracker.uri)
    assert frame["n_seeds"][0] == 2 and frame["cl_likelihood"][0] == pytest.approx(0.7)
    assert (
        "demos.driver=donges; other driver families, not mixed in: two_point (3 runs). "
        "Pick one with --where demos.driver=NAME" in err
    )
    frame, err = _csv(capsys, tracker.uri, "demos.driver=two_point")
    assert frame["n_seeds"][0] == 3 and frame["cl_likelihood"][0] == 2.0
    assert "other driver families" not in err
    frame, _ = _csv(capsys, tracker.uri, "demos.driver=donges")  # the run without the param too
    assert frame["n_seeds"][0] == 2


def test_a_sweep_of_two_driver_families_logs_one_table_per_family(tracker):
    ids = [
        _log(tracker, 0, 0, 1.2, None, row="human"),
        _log(tracker, 0, 0, 0.9, None, row="human", driver="two_point"),
    ]
    parent = tracker.start_run("sweep", {TAG_KIND: "sweep"})
    table.log_to_parent(tracker, parent.run_id, ids)
    arts = {a.path for a in tracker.client.list_artifacts(parent.run_id)}
    assert {"table1_paper_pacejka_none_donges.csv", "table1_paper_pacejka_none_two_point.csv"} <= (
        arts
    ), arts
