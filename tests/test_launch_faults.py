"""Store, disk, path and signal faults of a launch: one ``error:`` line, no traceback.

Faults are made for real where that is cheap and needs no privilege (a directory or a truncated
file as the store, an output directory under a file) and injected in this process otherwise:
a read-only or full file system is what ``os.statvfs`` reports, a full disk during a run is
the error MLflow raises from SQLite at the write. Signals are sent to real launches only where
the signal's arrival is the point (before the parent run exists; a joblib launcher: see
``tests/test_sweep_faults.py``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from _app import run_main

import mpcil.run
from mpcil import tracking
from mpcil.app import callbacks
from mpcil.experiment.pipeline import (
    MAX_MPC_FAILURE_SHARE,
    MPCFailureError,
    Row,
    check_mpc_failures,
)
from mpcil.tracking import (
    TAG_HASH,
    TAG_HEARTBEAT,
    TAG_KIND,
    TAG_OWNER,
    TAG_PARENT,
    Tracker,
    store_fault,
    write_parent_file,
)

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]
HUMAN = ["experiment=human", *SMOKE]
ACCEPTED = "accepted: a SQLite file (an MLflow store, or a new one) in a directory this user"


def _one_error_line(capfd: pytest.CaptureFixture[str]) -> str:
    captured = capfd.readouterr()
    err = captured.err.strip().splitlines()
    assert "Traceback" not in captured.err + captured.out
    assert len(err) == 1, err
    assert err[0].startswith("error: "), err
    return err[0]


class _StatVFS:
    """What ``os.statvfs`` of a read-only or a full file system reports."""

    def __init__(self, real: Any, read_only: bool = False, full: bool = False) -> None:
        self.f_flag = real.f_flag | (os.ST_RDONLY if read_only else 0)
        self.f_bavail = 0 if full else real.f_bavail
        self.f_blocks = real.f_blocks


def _fake_fs(monkeypatch: pytest.MonkeyPatch, under: Path, **state: bool) -> None:
    real = os.statvfs

    def statvfs(path: Any) -> Any:
        result = real(path)
        inside = Path(path).resolve().is_relative_to(under.resolve())
        return _StatVFS(result, **state) if inside else result

    monkeypatch.setattr(os, "statvfs", statvfs)


# --------------------------------------------------------------------- the store, before a run
@pytest.mark.parametrize(
    "case",
    ["a directory", "truncated", "not SQLite", "read-only", "full disk", "under a file"],
)
def test_a_store_that_cannot_record_is_one_line_before_any_run(
    case: str,
    workdir: Path,
    mlflow_uri: str,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Before: a directory retried for 100 s, then a traceback; truncated: a traceback; a
    read-only or full store: a multi-line SQL dump after the job started."""
    good = Path(mlflow_uri[len("sqlite:///") :])
    store = workdir / "store" / "mlflow.db"
    store.parent.mkdir()
    expected = {
        "a directory": f"{store} is a directory, not a SQLite file",
        "truncated": f"{store} is truncated (50000 bytes of the {good.stat().st_size} its header",
        "not SQLite": f"{store} is not a SQLite database",
        "read-only": f"{store} is on a read-only file system",
        "full disk": f"the store's directory {store.parent} is on a full file system",
        "under a file": f"{store.parent / 'x'} is not a directory, so the store cannot be made",
    }[case]
    if case == "a directory":
        store.mkdir()
    elif case == "truncated":
        store.write_bytes(good.read_bytes()[:50000])
    elif case == "not SQLite":
        store.write_text("lap,t,d\n")
    elif case == "under a file":
        (store.parent / "x").write_text("")
        store = store.parent / "x" / "mlflow.db"
    else:
        store.write_bytes(good.read_bytes())
        _fake_fs(monkeypatch, store.parent, read_only=case == "read-only", full=case != "read-only")
    before = sorted(p.name for p in store.parent.parent.rglob("*"))
    code = run_main(mpcil.run.main, "mpcil.run", [*HUMAN, f"tracking.uri=sqlite:///{store}"])
    line = _one_error_line(capfd)
    assert code == 1
    assert line.startswith(f"error: tracking.uri=sqlite:///{store}: {expected}"), line
    assert ACCEPTED in line
    assert sorted(p.name for p in store.parent.parent.rglob("*")) == before  # nothing written


def test_an_empty_or_new_store_passes_the_check(workdir: Path) -> None:
    (workdir / "empty.db").write_bytes(b"")
    assert tracking.store_problem(f"sqlite:///{workdir / 'empty.db'}") is None
    assert tracking.store_problem(f"sqlite:///{workdir / 'new' / 'deep' / 'x.db'}") is None
    assert not (workdir / "new").exists()


# --------------------------------------------------------------------- the output directory
@pytest.mark.parametrize("case", ["under a file", "read-only", "full disk"])
def test_an_output_directory_nothing_can_be_written_to_is_one_line(
    case: str,
    workdir: Path,
    mlflow_uri: str,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Before: Hydra's traceback (NotADirectoryError, OSError: Read-only file system)."""
    blocked = workdir / "blocked"
    if case == "under a file":
        blocked.write_text("")
        why = f"{blocked} is not a directory"
    else:
        blocked.mkdir()
        _fake_fs(monkeypatch, blocked, read_only=case == "read-only", full=case == "full disk")
        if case == "read-only":  # the probe's mkdir is refused as on a read-only mount
            monkeypatch.setattr(
                "tempfile.mkdtemp",
                lambda **kw: (_ for _ in ()).throw(OSError(30, "Read-only file system")),
            )
            why = f"nothing can be written in {blocked} (Read-only file system)"
        else:
            why = f"{blocked} is on a full file system"
    out = blocked / "out"
    code = run_main(mpcil.run.main, "mpcil.run", [*HUMAN, f"hydra.run.dir={out}"])
    line = _one_error_line(capfd)
    assert code == 1
    assert line.startswith(f"error: hydra.run.dir={out}: {why}; accepted: a directory "), line
    assert Tracker(mlflow_uri, "mpcil").run_count() == 0
    sweep = run_main(mpcil.run.main, "mpcil.run", ["-m", *HUMAN, f"hydra.sweep.dir={out}"])
    assert sweep == 1
    assert _one_error_line(capfd).startswith(f"error: hydra.sweep.dir={out}: {why}")


# --------------------------------------------------------------------- the store, during a run
def _sqlite_error(message: str) -> Exception:
    """The chain MLflow raises for a failed SQLite write (its message is a multi-line dump)."""
    import sqlite3

    import sqlalchemy.exc
    from mlflow.exceptions import MlflowException

    orig = sqlite3.OperationalError(message)
    wrapped = sqlalchemy.exc.OperationalError("INSERT INTO metrics ...", {"k": 1}, orig)
    try:
        raise MlflowException(f"{wrapped}") from wrapped
    except MlflowException as exc:
        return exc


def test_a_store_fault_during_a_run_is_one_line_with_the_traceback_kept(
    workdir: Path,
    mlflow_uri: str,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The disk fills while the run logs its metrics (injected at the write). Before: the
    ``error:`` line was MLflow's dump of the SQL statement and its parameters."""
    message, what = "database or disk is full", "the disk holding the store is full"

    def log_metrics(self: Any, metrics: Any, step: Any = None) -> None:
        raise _sqlite_error(message)

    monkeypatch.setattr(tracking.TrackedRun, "log_metrics", log_metrics)
    out = workdir / "out"
    code = run_main(mpcil.run.main, "mpcil.run", [*HUMAN, f"hydra.run.dir={out}"])
    line = _one_error_line(capfd)
    assert code == 1
    assert line.startswith(f"error: tracking.uri={mlflow_uri}: {what} ({message}); "), line
    assert line.endswith(f" (traceback: {out / 'error.txt'})")
    assert "Traceback" in (out / "error.txt").read_text()
    (run,) = Tracker(mlflow_uri, "mpcil").search()
    assert run.info.status == "FAILED"


@pytest.mark.parametrize(
    ("message", "what"),
    [
        ("attempt to write a readonly database", "the store is read-only"),
        ("database disk image is malformed", "the store is damaged (truncated or overwritten)"),
        ("file is not a database", "the store is not a SQLite database"),
    ],
)
def test_store_fault_names_sqlites_errors_in_one_line(message: str, what: str) -> None:
    assert store_fault(_sqlite_error(message), "sqlite:////s/mlflow.db") == (
        f"tracking.uri=sqlite:////s/mlflow.db: {what} ({message}); {tracking.faults._STORE_ACCEPTED}"
    )


def test_store_fault_names_os_errors_and_leaves_others_alone() -> None:
    full = OSError(28, "No space left on device")
    full.filename = "/store/mlartifacts/x/table.png"
    assert store_fault(full, "sqlite:////store/mlflow.db") == (
        "tracking.uri=sqlite:////store/mlflow.db: the disk holding the store is full (No space "
        "left on device: /store/mlartifacts/x/table.png); " + tracking.faults._STORE_ACCEPTED
    )
    assert store_fault(OSError(30, "Read-only file system")).startswith(
        "the store is on a read-only file system (Read-only file system); accepted: "
    )
    assert store_fault(ValueError("lr must be > 0")) is None
    assert store_fault(OSError(2, "No such file or directory")) is None


# --------------------------------------------------------------------- signals and launchers
def _launch_human_sweep(
    python: str, env: dict[str, str], workdir: Path, mlflow_uri: str
) -> subprocess.Popen[str]:
    """``python -m mpcil.run -m experiment=human`` at the smoke budget, as a user starts it."""
    return subprocess.Popen(
        [python, "-m", "mpcil.run", "-m", *HUMAN, f"tracking.uri={mlflow_uri}"],
        cwd=workdir,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_the_start_handler(proc: subprocess.Popen[str], timeout: float = 60) -> None:
    """Wait until ``mpcil.run`` has set its start-up handlers: the kernel then reports SIGTERM
    caught (``SigCgt`` in ``/proc/<pid>/status``), which CPython itself never catches. A signal
    sent earlier lands in the interpreter's own start (a fixed sleep did, on a loaded host)."""
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, "the app ended before it started"
        fields = dict(
            line.split(":", 1)
            for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
            if ":" in line
        )
        if int(fields["SigCgt"], 16) >> (signal.SIGTERM - 1) & 1:
            return
        assert time.monotonic() < deadline, "timed out waiting for the app's start-up handlers"
        time.sleep(0.01)


def test_an_interrupt_before_the_parent_run_exists_is_one_line_and_exit_130(
    python: str, python_env: dict[str, str], workdir: Path, mlflow_uri: str
) -> None:
    """Before: 118 lines of traceback and exit -2 (the process died of the signal)."""
    proc = _launch_human_sweep(python, python_env, workdir, mlflow_uri)
    _wait_for_the_start_handler(proc)  # then the app imports: seconds before the preflight
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, f"stderr: {err[-3000:]}\nstdout: {out[-3000:]}"
    assert (
        err.strip().splitlines() == ["error: interrupted (SIGINT) while starting; no run was made"]
        or err.strip() == "error: interrupted (SIGINT); no run was made"
    ), err[-3000:]
    assert Tracker(mlflow_uri, "mpcil").run_count() == 0


def test_an_interrupt_inside_a_string_exec_still_exits_130(
    python: str, fault_env: dict[str, str], workdir: Path, mlflow_uri: str
) -> None:
    """Ctrl-C while code made by ``exec`` runs (dataclasses, namedtuples at import). Before:
    the one line, then exit -2: CPython's ``-m`` runner killed the process with the signal."""
    mark = workdir / "in-exec"
    env = {
        **fault_env,
        "MPCIL_TEST_FIT": "preflight-exec-sleep:60",
        "MPCIL_TEST_FIT_MARK": str(mark),
    }
    proc = _launch_human_sweep(python, env, workdir, mlflow_uri)
    try:
        deadline = time.monotonic() + 120
        while not mark.exists():
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "timed out waiting for the preflight"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-3000:]
    assert err.strip() == "error: interrupted (SIGINT); no run was made", err[-3000:]
    assert Tracker(mlflow_uri, "mpcil").run_count() == 0


def test_an_interrupt_while_a_sweep_closes_leaves_no_parent_running(
    workdir: Path,
    mlflow_uri: str,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Ctrl-C in the basic launcher after its last job, while it closes the sweep. Before:
    exit 130 and the parent left RUNNING."""

    monkeypatch.setattr(callbacks, "close_sweep", _interrupt_first(callbacks.close_sweep))
    code = run_main(mpcil.run.main, "mpcil.run", ["-m", *HUMAN, f"hydra.sweep.dir={workdir / 's'}"])
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 130
    assert len(err) == 1 and err[0].startswith("error: interrupted (SIGINT); sweep parent run ")
    assert " KILLED, 0 unfinished job run(s) KILLED; " in err[0]
    tracker = Tracker(mlflow_uri, "mpcil")
    (parent,) = [r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "sweep"]
    assert parent.info.status == "KILLED"
    (row,) = [r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "row"]
    assert row.info.status == "FINISHED"  # what was done is kept


def _interrupt_first(close_sweep: Any) -> Any:
    """``close_sweep``, interrupted on its first call (the launcher closing the sweep)."""
    calls: list[int] = []

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return close_sweep(*args, **kwargs)

    return wrapped


def test_an_interrupted_launcher_kills_the_runs_its_dead_workers_left(
    workdir: Path, mlflow_uri: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """joblib kills its workers when the launcher is interrupted: their runs, left RUNNING by a
    dead process, end KILLED with the parent; a live run of another launch is left alone."""
    tracker = Tracker(mlflow_uri, "f")
    parent, _ = tracker.open_sweep("key", "sweep")
    dead = subprocess.Popen([sys.executable, "-c", ""])
    dead.wait()
    host = tracking.owner_tag().rsplit(":", 1)[0]
    runs = {}
    for name, pid in (("dead worker", dead.pid), ("live", os.getpid())):
        runs[name] = tracker.start_run(
            name,
            {TAG_HASH: name, TAG_HEARTBEAT: f"{time.time():.3f}", TAG_OWNER: f"{host}:{pid}"},
            parent_run_id=parent.run_id,
        )
    write_parent_file(workdir, parent.run_id, mlflow_uri, "f")
    monkeypatch.setitem(callbacks.SWEEP_STATE, "sweep_dir", str(workdir))
    monkeypatch.setitem(callbacks.SWEEP_STATE, "closed", False)
    line = callbacks.close_open_sweep()
    assert line == f"sweep parent run {parent.run_id} KILLED, 1 unfinished job run(s) KILLED"
    status = {n: tracker.client.get_run(r.run_id).info.status for n, r in runs.items()}
    assert status == {"dead worker": "KILLED", "live": "RUNNING"}
    assert tracker.client.get_run(parent.run_id).info.status == "KILLED"
    assert all(r.data.tags[TAG_PARENT] == parent.run_id for r in tracker.children(parent.run_id))
    assert callbacks.close_open_sweep() is None  # closed once


LATE_WORKER = """
import os, sys, time
from mpcil.tracking import Heartbeat, Tracker, claim_row
uri, launcher = sys.argv[1], int(sys.argv[2])
while os.getppid() == launcher:  # the launcher is gone before the job starts
    time.sleep(0.01)
run, _ = claim_row(Tracker(uri, "lease"), "late", "job")
print(run.run_id, flush=True)
with Heartbeat(run, interval=0.5, watch_parent=True, check=0.2, launcher_pid=launcher):
    time.sleep(60)
print("ran unwatched", flush=True)
"""


def test_a_job_starting_after_its_launcher_died_is_killed_at_once(
    mlflow_uri: str, tmp_path: Path
) -> None:
    """Before: the watchdog took the worker's parent at the job's start, which was already
    the re-parenting process, so the job ran to its end unwatched."""
    out = tmp_path / "worker.txt"
    launcher = (
        "import subprocess, sys, os\n"
        "with open(sys.argv[3], 'w') as out:\n"
        "    subprocess.Popen([sys.executable, '-c', sys.argv[1], sys.argv[2], str(os.getpid())],"
        " stdout=out, stderr=subprocess.STDOUT)\n"
    )
    subprocess.run([sys.executable, "-c", launcher, LATE_WORKER, mlflow_uri, str(out)], check=True)
    deadline = time.monotonic() + 120
    tracker = Tracker(mlflow_uri, "lease")
    while True:
        runs = tracker.search()
        if runs and runs[0].info.status != "RUNNING":
            break
        assert time.monotonic() < deadline, out.read_text()
        time.sleep(0.2)
    assert runs[0].info.status == "KILLED"
    time.sleep(0.5)
    text = out.read_text()
    assert "the launcher (pid" in text and "ran unwatched" not in text, text


# --------------------------------------------------------------------- MPC failures in training
def _row(share: float | None = MAX_MPC_FAILURE_SHARE) -> Row:
    return Row(name="r5 test", policy=object, plant=None, demos=None, max_mpc_failure_share=share)


def test_mpc_failures_in_training_are_held_to_the_same_share() -> None:
    with pytest.raises(MPCFailureError) as err:
        check_mpc_failures(_row(), [], training=(900, 1000))
    assert str(err.value).startswith(
        "r5 test: 900 of 1000 MPC solves in training failed (90.0%, over "
        "tracking.max_mpc_failure_share=0.05): the run is FAILED"
    )
    check_mpc_failures(_row(), [], training=(50, 1000))  # 5.0 %: not over
    check_mpc_failures(_row(None), [], training=(1000, 1000))  # no limit
    check_mpc_failures(_row(), [], training=(0, 0))  # no MPC solve in training
