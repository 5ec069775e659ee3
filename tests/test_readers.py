"""The reading apps (``mpcil.table``, ``mpcil.findings``, ``mpcil.recompute``) as a new user
meets them, in-process: a ``--where`` filter on a param no run has, or one that keeps no run,
is one ``error:`` line naming what is accepted and exit code 2 (the table used to print its
header and exit 0); a missing store is the same line and exit code 2 in all three, and none of
them creates a store file (recompute used to create ``mlflow.db`` and exit 1)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mpcil import findings, recompute, table
from mpcil.config.where import check_where
from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker, TrackingError
from mpcil.tracking.store import reader_uri, results_commands

APPS = {"table": table.main, "findings": findings.main, "recompute": recompute.main}
PARAMS = {
    "policy": "nn",
    "algo": "bc",
    "action": "delta",
    "plant": "pacejka",
    "backend": "none",
    "seed": "0",
    "demos_seed": "0",
    "budget.ol_epochs": "2",
}


def _row(tracker: Tracker, row: str, **params: str) -> str:
    run = tracker.start_run(row, {TAG_KIND: KIND_ROW, TAG_ROW: row})
    run.log_params({**PARAMS, **params})
    run.log_metrics({"cl_likelihood": 1.0, "off_road": 0.0})
    run.finish("FINISHED")
    return run.run_id


@pytest.fixture
def store(mlflow_uri: str) -> list[str]:
    """Two finished rows at budget smoke on pacejka, one at budget paper on bicycle."""
    tracker = Tracker(mlflow_uri, "readers")
    _row(tracker, "row1_nn_bc", budget="smoke")
    _row(tracker, "human", budget="smoke", policy="human", algo="none")
    _row(tracker, "row1_nn_bc", budget="paper", plant="bicycle")
    return ["--tracking-uri", mlflow_uri, "--experiment", "readers"]


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    captured = capsys.readouterr()
    assert captured.out == ""  # no header-only table, no empty report
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.parametrize("app", ["table", "findings"])
def test_an_unknown_where_key_is_one_line_and_exit_2(app, store, capsys) -> None:
    assert APPS[app]([*store, "--where", "budgte=smoke"]) == 2
    line = _error(capsys)
    assert line.startswith("error: --where budgte=smoke: no run has a param 'budgte'")
    assert "(did you mean budget?)" in line
    accepted = line.split("accepted: ", 1)[1]
    for key in ("action", "algo", "budget", "condition", "plant", "policy", "seed"):
        assert key in accepted.split(", ")
    assert "config keys such as budget.ol_epochs" in accepted


@pytest.mark.parametrize("app", ["table", "findings"])
def test_a_filter_that_keeps_no_run_is_one_line_and_exit_2(app, store, capsys) -> None:
    assert APPS[app]([*store, "--where", "budget=smok"]) == 2
    line = _error(capsys)
    assert line == (
        "error: --where budget=smok: no FINISHED row run matches (did you mean smoke?); "
        "accepted values of budget: paper, smoke"
    )
    # each filter alone keeps runs, both together none
    assert APPS[app]([*store, "--where", "budget=paper", "--where", "plant=pacejka"]) == 2
    line = _error(capsys)
    assert line.startswith("error: --where budget=paper --where plant=pacejka: each matches runs")
    assert line.endswith(
        "accepted combinations: budget=paper plant=bicycle, budget=smoke plant=pacejka"
    )


def test_filters_that_keep_runs_still_work(store, capsys) -> None:
    assert table.main([*store, "--where", "budget=paper", "--format", "csv"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 2 and "row1_nn_bc" in out  # the header and one row
    # a condition is known even to runs that did not log one: they are the baseline
    assert table.main([*store, "--where", "condition=baseline", "--format", "csv"]) == 0
    assert "row1_nn_bc" in capsys.readouterr().out


def test_check_where_uses_the_apps_matcher() -> None:
    runs = [{"backend": "qp", "budget": "paper"}, {"backend": "none", "budget": "paper"}]
    check_where({}, [], table.param_matches)  # no filter, no runs: nothing to say
    check_where({"backend": "casadi"}, runs, table.param_matches)  # the NN row matches any
    with pytest.raises(ValueError, match="accepted values of budget: paper$"):
        check_where({"budget": "smoke"}, runs, table.param_matches)


@pytest.mark.parametrize("app", sorted(APPS))
@pytest.mark.parametrize("how", ["default", "flag", "env"])
def test_no_store_is_one_line_exit_2_and_creates_nothing(
    app, how, tmp_path: Path, monkeypatch, capsys
) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.chdir(empty)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    argv: list[str] = []
    where = empty / "mlflow.db"
    if how == "flag":
        where = empty / "sub" / "runs.db"
        argv = ["--tracking-uri", "sqlite:///sub/runs.db"]
    elif how == "env":
        where = tmp_path / "env.db"
        monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{where}")
    assert APPS[app](argv) == 2
    line = _error(capsys)
    assert line == (
        f"error: no MLflow store at {where}; run python -m mpcil.run -m experiment=table1 "
        "first, or pass --tracking-uri"
    )
    assert list(empty.iterdir()) == [] and not where.exists()


def test_recompute_names_an_unknown_run(store, capsys) -> None:
    assert recompute.main([*store, "--run", "0123456789abcdef"]) == 2
    line = _error(capsys)
    assert line.startswith("error: run '0123456789abcdef': no such run in the store; accepted:")


def test_reader_uri_resolves_like_the_app(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    (tmp_path / "mlflow.db").write_bytes(b"")
    assert reader_uri(None, tmp_path) == f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert reader_uri("http://mlflow.example.org:5000") == "http://mlflow.example.org:5000"
    with pytest.raises(TrackingError, match="MLflow 3 refuses file stores"):
        reader_uri("file:///tmp/mlruns")


def test_results_commands_name_the_table_and_the_ui(tmp_path: Path) -> None:
    default = f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert results_commands(default, "mpcil", tmp_path) == [
        "mpcil: the table: python -m mpcil.table",
        "mpcil: the runs: mlflow ui --backend-store-uri sqlite:///mlflow.db",
    ]
    other = f"sqlite:///{tmp_path / 'my runs.db'}"
    assert results_commands(other, "study", tmp_path) == [
        f"mpcil: the table: python -m mpcil.table --tracking-uri '{other}' --experiment study",
        f"mpcil: the runs: mlflow ui --backend-store-uri '{other}'",
    ]
    server = "http://mlflow.example.org:5000"
    assert results_commands(server, "mpcil", tmp_path) == [
        f"mpcil: the table: python -m mpcil.table --tracking-uri {server}",
        f"mpcil: the runs: open {server} (the tracking server's UI)",
    ]
    database = "postgresql://me:secret@db.example.org/mlflow"
    lines = results_commands(database, "mpcil", tmp_path)
    assert "secret" not in " ".join(lines) and "postgresql://me:***@db.example.org" in lines[1]
