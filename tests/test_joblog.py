"""A job's fixed cost and its log: the skip of a finished row before training's imports
(:mod:`mpcil.tracking.resume`), each job's console and traceback in its ``run.log`` and as an MLflow
artifact (:mod:`mpcil.app.joblog`), and the launcher's line per ended job (``JobWatcher``).

Before: a finished row paid torch, Lightning and MLflow (about 14 s) to be skipped, and every
job's ``run.log`` was empty. The jobs that "train" here have ``run_row`` replaced by a stub
(in-process, ``run_main``): what is checked is the log and the store, not a result.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from _app import run_main

import mpcil.run
from mpcil.app.callbacks import JobWatcher
from mpcil.app.joblog import JobLog, log_traceback
from mpcil.config.build import resume_key
from mpcil.config.preflight import compose_job
from mpcil.tracking import TAG_HASH, TAG_KIND, TAG_ROW, Tracker, write_job_file
from mpcil.tracking.resume import sqlite_finished

ROW = ["budget=smoke", "demos.n_laps=4", "progress=false"]


def _finished(tracker: Tracker, key: str, name: str = "r", **metrics: float) -> str:
    run = tracker.start_run(name, {TAG_HASH: key, TAG_KIND: "row", TAG_ROW: "row_x"})
    run.log_metrics(metrics)
    run.finish("FINISHED")
    return run.run_id


def test_the_sqlite_lookup_answers_as_mlflow_does(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "e")
    assert sqlite_finished(mlflow_uri, "e", "k1") is None
    old = _finished(tracker, "k1", a=1.0)
    time.sleep(0.01)
    new = _finished(tracker, "k1", "newer", a=2.0, b=float("nan"))
    failed = tracker.start_run("f", {TAG_HASH: "k1"})
    failed.finish("FAILED")
    deleted = _finished(tracker, "k2")
    tracker.delete(deleted)
    found = sqlite_finished(mlflow_uri, "e", "k1")
    assert found is not None and found.run_id == new == tracker.find_finished("k1").info.run_id
    assert found.name == "newer" and found.row == "row_x" and found.metrics["a"] == 2.0
    assert found.metrics.keys() == {"a", "b"} and found.metrics["b"] != found.metrics["b"]
    assert old != new and sqlite_finished(mlflow_uri, "e", "k2") is None  # deleted: not reused
    for uri, experiment in ((mlflow_uri, "absent"), ("http://127.0.0.1:1", "e")):
        with pytest.raises(LookupError):  # the caller asks MLflow
            sqlite_finished(uri, experiment, "k1")


def test_a_finished_row_is_skipped_without_importing_torch(
    python: str, python_env: dict, workdir: Path, mlflow_uri: str
) -> None:
    args = [*ROW, f"tracking.uri={mlflow_uri}", "tracking.experiment=e"]
    key = resume_key(compose_job(args), workdir)
    run_id = _finished(Tracker(mlflow_uri, "e"), key, "NN-MPC SL δ̇ 30", cl_likelihood=0.5)
    probe = (
        "import sys, runpy; sys.argv = ['mpcil.run', *sys.argv[1:]]\n"
        "try:\n    runpy.run_module('mpcil.run', run_name='__main__')\n"
        "finally:\n    print('loaded:', sorted(m for m in ('torch', 'lightning', 'mlflow', "
        "'casadi_layers', 'pandas') if m in sys.modules))"
    )
    out = subprocess.run(
        [python, "-c", probe, *args, "hydra.run.dir=job"],
        cwd=workdir,
        env=python_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"reused run {run_id} (FINISHED, same config hash {key[:12]})" in out.stdout
    assert "loaded: []" in out.stdout, out.stdout  # no torch, Lightning, MLflow nor pandas
    assert f"reused run {run_id}" in (workdir / "job" / "run.log").read_text()


def _stub_training(monkeypatch: pytest.MonkeyPatch, fail: bool) -> None:
    def run_row(row, run, prepared):
        print(f"training {row.name}", flush=True)
        if fail:
            raise RuntimeError("the solver diverged")
        run.log_metrics({"cl_likelihood": 0.25})
        return SimpleNamespace(metrics={"cl_likelihood": 0.25})

    monkeypatch.setattr(mpcil.run, "run_row", run_row)
    monkeypatch.setattr(mpcil.run, "prepare", lambda row: None)


def _artifact(tracker: Tracker, run_id: str, dst: Path) -> str:
    return Path(tracker.client.download_artifacts(run_id, "run.log", str(dst))).read_text()


def test_each_jobs_run_log_has_its_lines_and_traceback_and_is_logged(
    capsys, monkeypatch, workdir: Path, mlflow_uri: str
) -> None:
    _stub_training(monkeypatch, fail=False)
    base = [*ROW, f"tracking.uri={mlflow_uri}", "tracking.experiment=e"]
    assert run_main(mpcil.run.main, "mpcil.run", [*base, "hydra.run.dir=one"]) == 0
    tracker = Tracker(mlflow_uri, "e")
    (good,) = tracker.search()
    text = (workdir / "one" / "run.log").read_text()
    assert "training nnmpc_sl_delta_rate_d30" in text and "finished run" in text
    assert "mpcil: the table: python -m mpcil.table" in text  # the last console line too
    assert "finished run" in _artifact(tracker, good.info.run_id, workdir / "a1")

    _stub_training(monkeypatch, fail=True)  # a sweep's failing job (basic launcher)
    code = run_main(mpcil.run.main, "mpcil.run", ["-m", *base, "seed=1", "hydra.sweep.dir=ms"])
    assert code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error: [job 0]" in err  # the console keeps one line
    text = (workdir / "ms" / "0" / "run.log").read_text()
    assert "[job 0]" in text and "started run" in text and "error: [job 0]" in text
    assert "Traceback (most recent call last)" in text
    assert text.count("RuntimeError: the solver diverged") == 1, text
    run_id = json.loads((workdir / "ms" / "0" / "mpcil_job.json").read_text())["run_id"]
    assert tracker.client.get_run(run_id).info.status == "FAILED"
    assert "RuntimeError: the solver diverged" in _artifact(tracker, run_id, workdir / "a2")


def test_the_console_copy_keeps_lines_and_a_bars_last_state(tmp_path: Path) -> None:
    with JobLog(tmp_path / "run.log"):
        print("one")
        sys.stderr.write("bar 10%\rbar 50%\rbar 100%\r")
        sys.stderr.write("\n")
        try:
            raise ValueError("bad")
        except ValueError as exc:
            log_traceback(exc)
            log_traceback(exc)  # once
        sys.stdout.write("unterminated")
    log_traceback(ValueError("no job"))  # outside a job: nothing, no error
    lines = (tmp_path / "run.log").read_text().splitlines()
    assert lines[:2] == ["one", "bar 100%"] and lines[-1] == "unterminated"
    assert sum(ln.startswith("Traceback") for ln in lines) == 1 and "ValueError: bad" in lines


def test_the_launcher_prints_a_line_per_ended_job_and_the_count(tmp_path: Path, capsys) -> None:
    watcher = JobWatcher(str(tmp_path), total=3)
    assert watcher.scan() == []
    write_job_file(tmp_path / "0", job=0, label="rH Human", run_id="a", status="FINISHED",
                   summary="srr=9")  # fmt: skip
    write_job_file(tmp_path / "2", job=2, label="r1 NN BC δ", run_id="b", status="FAILED",
                   error="boom")  # fmt: skip
    assert watcher.scan() == [
        "mpcil: finished 1 / 3: [job 0] rH Human: FINISHED run a: srr=9",
        "mpcil: finished 2 / 3: [job 2] r1 NN BC δ: FAILED run b: boom",
    ]
    write_job_file(tmp_path / "1", job=1, row="row2", run_id="c", status="FINISHED", reused=True)
    assert watcher.scan() == ["mpcil: finished 3 / 3: [job 1] row2: FINISHED (reused) run c"]
    assert watcher.scan() == [] and "finished 3 / 3" in capsys.readouterr().out
