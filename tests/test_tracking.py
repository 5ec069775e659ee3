"""Tracking helpers: URIs, resume keys, retries, and what lands in a SQLite MLflow store."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mpcil.tracking import (
    KIND_ROW,
    TAG_HASH,
    TAG_HEARTBEAT,
    TAG_KIND,
    TAG_PARENT,
    Tracker,
    TrackingError,
    config_hash,
    git_info,
    library_versions,
    read_parent_file,
    resolve_uri,
    sweep_key,
    with_retry,
    write_parent_file,
)
from mpcil.tracking.curves import CurveLogger


# --------------------------------------------------------------------------- URIs
def test_relative_sqlite_uri_resolves_against_the_launch_dir(tmp_path: Path) -> None:
    assert resolve_uri("sqlite:///mlflow.db", tmp_path) == f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert resolve_uri(None, tmp_path) == f"sqlite:///{tmp_path / 'mlflow.db'}"
    nested = resolve_uri("sqlite:///runs/x.db", tmp_path)
    assert nested == f"sqlite:///{tmp_path / 'runs' / 'x.db'}" and (tmp_path / "runs").is_dir()
    absolute = f"sqlite:///{tmp_path / 'abs.db'}"  # sqlite:////abs/path
    assert resolve_uri(absolute, "/somewhere/else") == absolute


def test_server_uris_pass_and_file_stores_are_refused(tmp_path: Path) -> None:
    assert resolve_uri("http://mlflow.lab:5000", tmp_path) == "http://mlflow.lab:5000"
    assert resolve_uri("postgresql+psycopg2://u@h/db", tmp_path).startswith("postgresql")
    for bad in ("./mlruns", "file:///tmp/mlruns", "sqlite:///:memory:", "sqlite://x.db"):
        with pytest.raises(TrackingError) as err:
            resolve_uri(bad, tmp_path)
        assert repr(bad) in str(err.value) and "sqlite:///" in str(err.value)


# --------------------------------------------------------------------------- keys
BASE = {
    "policy": {"kind": "nn"},
    "algo": {"name": "bc"},
    "seed": 0,
    "row": "r",
    "tracking": {"uri": "sqlite:///a.db"},
    "threads": 1,
    "progress": True,
    "info": None,
}


def test_config_hash_ignores_tracking_resources_and_display_only() -> None:
    h = config_hash(BASE)
    assert len(h) == 64
    same = {
        **BASE,
        "tracking": {"uri": "http://x"},
        "threads": 4,
        "progress": False,
        "hydra": {"launcher": "joblib"},
    }
    assert config_hash(same) == h
    assert config_hash(dict(reversed(list(BASE.items())))) == h  # key order does not matter
    assert config_hash({**BASE, "seed": 1}) != h
    assert config_hash({**BASE, "policy": {"kind": "mpc"}}) != h
    assert config_hash(BASE, extra={"demos_file_sha256": "ab"}) != h


def test_sweep_key_ignores_launcher_and_tracking_overrides() -> None:
    k = sweep_key(["experiment=table1", "budget=smoke"], {"+experiment@_global_": "a,b"})
    assert (
        sweep_key(
            [
                "budget=smoke",
                "experiment=table1",
                "hydra/launcher=joblib",
                "hydra.launcher.n_jobs=4",
                "tracking.uri=http://x",
                "threads=2",
            ],
            {"+experiment@_global_": "a,b"},
        )
        == k
    )
    assert sweep_key(["experiment=table1", "budget=paper"], {"+experiment@_global_": "a,b"}) != k
    assert sweep_key(["experiment=table1", "budget=smoke"], {"+experiment@_global_": "a"}) != k


# --------------------------------------------------------------------------- retries
def test_with_retry_retries_only_locked_database_errors() -> None:
    calls = []

    def flaky() -> str:
        calls.append(1)
        if len(calls) < 3:
            raise RuntimeError("(sqlite3.OperationalError) database is locked")
        return "ok"

    assert with_retry(flaky, delay=0.001) == "ok" and len(calls) == 3

    def broken() -> None:
        calls.append(1)
        raise RuntimeError("no such table: runs")

    calls.clear()
    with pytest.raises(RuntimeError, match="no such table"):
        with_retry(broken, delay=0.001)
    assert len(calls) == 1

    def always_locked() -> None:
        calls.append(1)
        raise RuntimeError("database is locked")

    calls.clear()
    with pytest.raises(RuntimeError, match="locked"):
        with_retry(always_locked, attempts=4, delay=0.001)
    assert len(calls) == 4


# --------------------------------------------------------------------------- provenance
def test_git_info_tolerates_a_directory_without_git(tmp_path: Path) -> None:
    assert git_info(tmp_path) == {"commit": None, "dirty": None}
    here = git_info()
    assert here["commit"] is None or (len(here["commit"]) == 40 and isinstance(here["dirty"], bool))


def test_library_versions() -> None:
    import torch

    versions = library_versions()
    assert versions["torch"] in (torch.__version__, torch.__version__.split("+")[0])
    assert versions["mlflow"] and versions["hydra-core"].startswith("1.3")
    assert library_versions(["surely-not-installed-xyz"]) == {"surely-not-installed-xyz": None}


# --------------------------------------------------------------------------- the store
def test_params_metrics_curves_and_artifacts_land(mlflow_uri: str, tmp_path: Path) -> None:
    tracker = Tracker(mlflow_uri, "unit")
    run = tracker.start_run("row2_mpc_bc", {TAG_KIND: KIND_ROW, TAG_HASH: "h1"})
    run.log_params({"policy": "mpc", "d_la": 30.0, "backend": None})
    run.log_metrics({"cl_likelihood": 0.93, "off_road": 0.0, "ol_error_mean": float("nan")})
    run.log_curve("bc/train_loss", [3.0, 2.0, 1.5])
    run.log_dict({"a": 1, "b": [1, 2]}, "config.yaml")
    f = tmp_path / "rollout.csv"
    f.write_text("sigma,d\n0,0\n1,0.1\n")
    run.log_file(f)
    run.finish()

    client = tracker.client
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED" and got.info.run_name == "row2_mpc_bc"
    assert got.data.params == {"policy": "mpc", "d_la": "30.0", "backend": "none"}
    assert got.data.metrics["cl_likelihood"] == pytest.approx(0.93)
    assert got.data.metrics["ol_error_mean"] != got.data.metrics["ol_error_mean"]  # NaN kept
    hist = client.get_metric_history(run.run_id, "bc/train_loss")
    assert [(m.step, m.value) for m in sorted(hist, key=lambda m: m.step)] == [
        (0, 3.0),
        (1, 2.0),
        (2, 1.5),
    ]
    names = {a.path for a in client.list_artifacts(run.run_id)}
    assert names == {"config.yaml", "rollout.csv"}
    cfg = Path(client.download_artifacts(run.run_id, "config.yaml", str(tmp_path)))
    assert cfg.read_text().startswith("a: 1")
    # artifacts sit beside the database, not in the current directory
    db_dir = Path(mlflow_uri[len("sqlite:///") :]).parent
    assert (db_dir / "mlartifacts" / "unit").is_dir()


def test_resume_finds_only_finished_runs_with_the_same_hash(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "resume")
    assert tracker.find_finished("h") is None
    failed = tracker.start_run("r", {TAG_KIND: KIND_ROW, TAG_HASH: "h"})
    failed.finish("FAILED")
    running = tracker.start_run("r", {TAG_KIND: KIND_ROW, TAG_HASH: "h"})
    assert tracker.find_finished("h") is None
    done = tracker.start_run("r", {TAG_KIND: KIND_ROW, TAG_HASH: "h"})
    done.finish()
    other = tracker.start_run("r", {TAG_KIND: KIND_ROW, TAG_HASH: "other"})
    other.finish()
    assert tracker.find_finished("h").info.run_id == done.run_id
    # a RUNNING run that just started is live: kept; once its heartbeat is stale it is a
    # leftover of an interrupted job: marked KILLED, never counted
    assert tracker.kill_stale(f"tags.`{TAG_HASH}` = 'h'") == []
    assert tracker.kill_stale(f"tags.`{TAG_HASH}` = 'h'", timeout=0.0) == [running.run_id]
    assert tracker.client.get_run(running.run_id).info.status == "KILLED"
    assert tracker.kill_stale(f"tags.`{TAG_HASH}` = 'h'", timeout=0.0) == []


def test_sweep_parent_is_reused_and_its_unfinished_children_killed(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "sweeps")
    parent, reused = tracker.open_sweep("key1", "sweep experiment=table1")
    assert not reused
    child_done = tracker.start_run("human", {TAG_KIND: KIND_ROW}, parent_run_id=parent.run_id)
    child_done.finish()
    child_cut = tracker.start_run(
        "row1_nn_bc", {TAG_KIND: KIND_ROW, TAG_HEARTBEAT: "1000.0"}, parent_run_id=parent.run_id
    )
    child_live = tracker.start_run(
        "row2_mpc_bc",
        {TAG_KIND: KIND_ROW, TAG_HEARTBEAT: f"{time.time():.3f}"},
        parent_run_id=parent.run_id,
    )
    # the process dies: parent and one child stay RUNNING (its heartbeat long stale); another
    # launch's child is live; the same sweep is started again
    again, reused = tracker.open_sweep("key1", "sweep experiment=table1")
    assert reused and again.run_id == parent.run_id
    status = {r.info.run_id: r.info.status for r in tracker.children(parent.run_id)}
    assert status == {
        child_done.run_id: "FINISHED",
        child_cut.run_id: "KILLED",
        child_live.run_id: "RUNNING",
    }
    assert tracker.client.get_run(parent.run_id).info.status == "RUNNING"
    assert tracker.client.get_run(child_done.run_id).data.tags[TAG_PARENT] == parent.run_id
    other, reused = tracker.open_sweep("key2", "another sweep")
    assert not reused and other.run_id != parent.run_id
    assert tracker.run_count() == 5


def test_missing_experiment_is_an_error_for_readers(mlflow_uri: str) -> None:
    Tracker(mlflow_uri, "exists")
    with pytest.raises(TrackingError, match="no MLflow experiment 'nope'.*exists"):
        Tracker(mlflow_uri, "nope", create=False)


def test_parent_file_round_trip(tmp_path: Path) -> None:
    assert read_parent_file(tmp_path) is None
    path = write_parent_file(tmp_path / "sweep", "abc", "sqlite:///x.db", "mpcil")
    assert json.loads(path.read_text())["run_id"] == "abc"
    assert read_parent_file(tmp_path / "sweep") == {
        "run_id": "abc",
        "uri": "sqlite:///x.db",
        "experiment": "mpcil",
    }
    write_parent_file(tmp_path / "sweep", "abc", "sqlite:///x.db", "mpcil", launcher_pid=7)
    assert read_parent_file(tmp_path / "sweep")["launcher_pid"] == 7


def test_curve_logger_uses_epochs_as_steps(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "curves")
    run = tracker.start_run("r")
    logger = CurveLogger(run)
    logger.log_metrics({"sl/train_loss": 2.0, "epoch": 0}, step=7)
    logger.log_metrics({"sl/train_loss": 1.0, "epoch": 1}, step=15)
    logger.log_metrics({"sl/val_loss": 1.5}, step=3)
    # curves sit under train/ in the UI, apart from Table 1's plain metric names
    hist = tracker.client.get_metric_history(run.run_id, "train/sl/train_loss")
    assert sorted((m.step, m.value) for m in hist) == [(0, 2.0), (1, 1.0)]
    assert [m.step for m in tracker.client.get_metric_history(run.run_id, "train/sl/val_loss")] == [
        3
    ]
    assert set(tracker.client.get_run(run.run_id).data.metrics) == {
        "train/sl/train_loss",
        "train/sl/val_loss",
    }


def _open_tracker(uri: str) -> None:
    from mpcil.tracking import Tracker

    Tracker(uri, "mpcil")


@pytest.mark.slow
def test_concurrent_first_use_of_a_new_sqlite_store(tmp_path):
    """Jobs that start together on a fresh database must not race on its schema migration."""
    import multiprocessing as mp

    uri = f"sqlite:///{tmp_path / 'fresh.db'}"
    procs = [mp.get_context("spawn").Process(target=_open_tracker, args=(uri,)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]


# --------------------------------------------------------------------------- the UI's kind
def test_experiments_are_tagged_as_model_training_new_or_existing(mlflow_uri: str) -> None:
    """MLflow's UI reads ``mlflow.experimentKind``; without it an experiment opens as GenAI.
    A new experiment gets the tag, an existing one (a store made before) gets it on first
    use, by a writer or a reader, and a kind someone chose is kept."""
    from mlflow.tracking import MlflowClient

    from mpcil.tracking import EXPERIMENT_KIND_TRAINING, TAG_EXPERIMENT_KIND

    assert (TAG_EXPERIMENT_KIND, EXPERIMENT_KIND_TRAINING) == (
        "mlflow.experimentKind",
        "custom_model_development",
    )
    client = MlflowClient(tracking_uri=mlflow_uri)

    def kind(name: str) -> str | None:
        return client.get_experiment_by_name(name).tags.get(TAG_EXPERIMENT_KIND)

    Tracker(mlflow_uri, "new")
    assert kind("new") == EXPERIMENT_KIND_TRAINING
    client.create_experiment("old")  # as mpcil made them before the tag
    client.create_experiment("read")
    assert kind("old") is None
    Tracker(mlflow_uri, "old")
    Tracker(mlflow_uri, "read", create=False)
    assert kind("old") == kind("read") == EXPERIMENT_KIND_TRAINING
    client.set_experiment_tag(
        client.get_experiment_by_name("new").experiment_id, TAG_EXPERIMENT_KIND, "finetuning"
    )
    Tracker(mlflow_uri, "new")
    assert kind("new") == "finetuning"
