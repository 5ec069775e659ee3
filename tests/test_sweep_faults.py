"""Faults of real ``python -m mpcil.run`` launches: a job failing at run time, an interrupt
during training, a launcher killed under its joblib workers, the same sweep started twice at
once. Faults are injected by ``tests/hooks/sitecustomize.py`` (``MPCIL_TEST_FIT``), never by
library code; every sweep is two cheap rows at ``budget=smoke``. A launch that only has to run
after a faulty one (the good resume) calls ``mpcil.run.main()`` in this process."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from _app import run_main

from mpcil.tracking import TAG_KIND, TAG_OWNER, TAG_PARENT, TAG_ROW, Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]


def _args(uri: str, sweep_dir: Path, *extra: str) -> list[str]:
    """``python``'s arguments for a sweep: ``-m mpcil.run`` and :func:`_cli`."""
    return ["-m", "mpcil.run", *_cli(uri, sweep_dir, *extra)]


def _cli(uri: str, sweep_dir: Path, *extra: str) -> list[str]:
    """``mpcil.run``'s command line of a sweep at the smoke budget."""
    return [
        "-m",
        *SMOKE,
        f"tracking.uri={uri}",
        "tracking.experiment=f",
        f"hydra.sweep.dir={sweep_dir}",
        *extra,
    ]


def _rows(tracker: Tracker) -> list[tuple[str, str]]:
    return sorted(
        (r.data.tags.get(TAG_ROW, "?"), r.info.status)
        for r in tracker.search()
        if r.data.tags.get(TAG_KIND) == "row"
    )


def _parents(tracker: Tracker) -> list:
    return [r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "sweep"]


def _wait(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert proc is None or proc.poll() is None, f"the process ended before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def _tracker_when_ready(uri: str) -> Tracker | None:
    try:
        return Tracker(uri, "f", create=False)
    except Exception:  # noqa: BLE001 - the experiment does not exist yet
        return None


def test_a_failed_job_does_not_stop_the_sweep_and_a_good_resume_finishes_the_parent(
    python, fault_env, workdir, mlflow_uri, capsys
):
    # NN training raises a ValueError after its run exists (before: SystemExit stopped the
    # sweep at that job and left the parent RUNNING or FAILED)
    env = {**fault_env, "MPCIL_TEST_FIT": "fail:nn:ValueError"}
    first = subprocess.run(
        [python, *_args(mlflow_uri, workdir / "s1", "experiment=row1_nn_bc,human")],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert first.returncode == 1, first.stdout[-3000:] + first.stderr[-3000:]
    assert "Traceback" not in first.stderr + first.stdout
    errors = [line for line in first.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(
        "error: [job 0] row1_nn_bc: injected training failure of the nn policy"
    ), errors
    assert (
        "FAILED: 1 finished (0 reused), 1 failed, 0 killed; failed: job 0 r1 NN BC δ"
        in first.stdout
    )
    tracker = Tracker(mlflow_uri, "f", create=False)
    assert _rows(tracker) == [("human", "FINISHED"), ("row1_nn_bc", "FAILED")]
    (parent,) = _parents(tracker)
    assert parent.info.status == "FAILED" and "job 0" in parent.data.tags["mpcil.failed_jobs"]

    # the same sweep without the fault: the parent's status is that of each job's latest try
    # (in this process: the faulty launch above was the real command line)
    import mpcil.run

    capsys.readouterr()
    code = run_main(
        mpcil.run.main, "mpcil.run", _cli(mlflow_uri, workdir / "s2", "experiment=row1_nn_bc,human")
    )
    second = capsys.readouterr()
    assert code == 0, second.out[-3000:] + second.err[-3000:]
    assert "mpcil: [job 1] rH Human: reused run" in second.out
    assert _rows(tracker) == [
        ("human", "FINISHED"),
        ("row1_nn_bc", "FAILED"),
        ("row1_nn_bc", "FINISHED"),
    ]
    (parent,) = _parents(tracker)
    assert parent.info.status == "FINISHED"
    arts = {a.path for a in tracker.client.list_artifacts(parent.info.run_id)}
    assert {"table1.md", "table1.csv", "table1.json", "figure3.png"} <= arts


@pytest.mark.parametrize("signum", [signal.SIGTERM])
def test_an_interrupt_during_training_records_killed_and_exits_128_plus_the_signal(
    python, fault_env, workdir, mlflow_uri, signum
):
    # the interrupt lands inside Lightning's Trainer.fit, which catches KeyboardInterrupt and
    # calls sys.exit(1): before, the run ended FAILED and the process exited 1 with no message
    mark = workdir / "in-trainer-fit"
    env = {**fault_env, "MPCIL_TEST_FIT": "trainer-sleep:120", "MPCIL_TEST_FIT_MARK": str(mark)}
    log = workdir / "out.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [
                python,
                "-m",
                "mpcil.run",
                "experiment=row1_nn_bc",
                *SMOKE,
                f"tracking.uri={mlflow_uri}",
                "tracking.experiment=f",
            ],
            cwd=workdir,
            env=env,
            stdout=out,
            stderr=subprocess.PIPE,
            text=True,
        )
    try:
        _wait(mark.exists, 300, "the job to sleep inside Trainer.fit", proc)
        assert "started run" in log.read_text()
        proc.send_signal(signum)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err[-3000:]  # 143 for SIGTERM, 130 for SIGINT
    assert [line for line in err.splitlines() if line.startswith("error:")] == [
        f"error: interrupted ({signal.Signals(signum).name}); an unfinished run is marked KILLED "
        "and reruns on the next launch"
    ], err[-3000:]
    assert "Traceback" not in err
    assert _rows(Tracker(mlflow_uri, "f", create=False)) == [("row1_nn_bc", "KILLED")]


def _pid_gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


def _family(pid: int) -> list[int]:
    """The processes ``pid`` started: loky workers and the two resource trackers."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM])
def test_killing_only_the_launcher_ends_its_workers_and_their_runs_killed(
    python, fault_env, workdir, mlflow_uri, signum
):
    """SIGKILL: each worker's watchdog ends its run KILLED. SIGTERM: before, exit -15 with no
    line, the parent left RUNNING, a loky worker and two resource trackers alive for
    minutes; now the launcher closes everything, one line, exit 143."""
    env = {**fault_env, "MPCIL_TEST_FIT": "sleep:300"}
    proc = subprocess.Popen(
        [
            python,
            *_args(
                mlflow_uri,
                workdir / "s",
                "experiment=row1_nn_bc",
                "seed=0,1",
                "hydra/launcher=joblib",
                "hydra.launcher.n_jobs=2",
            ),
        ],
        cwd=workdir,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        box: dict = {}

        def two_running() -> bool:
            box["t"] = box.get("t") or _tracker_when_ready(mlflow_uri)
            return box["t"] is not None and _rows(box["t"]) == [("row1_nn_bc", "RUNNING")] * 2

        _wait(two_running, 300, "two RUNNING jobs", proc)
        tracker = box["t"]
        owners = [
            int(r.data.tags[TAG_OWNER].rsplit(":", 1)[1])
            for r in tracker.search()
            if r.data.tags.get(TAG_KIND) == "row"
        ]
        assert proc.pid not in owners  # the jobs run in worker processes
        family = _family(proc.pid)
        assert set(owners) <= set(family) and len(family) >= 4  # + the resource trackers
        os.kill(proc.pid, signum)  # only the launcher, not its process group
        err = proc.communicate(timeout=60)[1]
        _wait(lambda: all(_pid_gone(p) for p in family), 60, "the launcher's processes to end")
        assert _rows(tracker) == [("row1_nn_bc", "KILLED")] * 2
        if signum == signal.SIGTERM:
            assert proc.returncode == 143, err[-3000:]
            (line,) = [ln for ln in err.splitlines() if ln.startswith("error:")]
            assert line.startswith("error: interrupted (SIGTERM); sweep parent run ")
            assert "Traceback" not in err
            (parent,) = _parents(tracker)
            assert parent.info.status == "KILLED"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_same_sweep_started_twice_at_once_runs_each_row_once(
    python, python_env, workdir, mlflow_uri
):
    procs = [
        subprocess.Popen(
            [python, *_args(mlflow_uri, workdir / f"s{i}", "experiment=human,row1_nn_bc")],
            cwd=workdir,
            env=python_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, out[-3000:] + err[-3000:]
    tracker = Tracker(mlflow_uri, "f", create=False)
    # before: each launch took the other's live run for stale (16 child runs for 9 rows)
    assert _rows(tracker) == [("human", "FINISHED"), ("row1_nn_bc", "FINISHED")]
    (parent,) = _parents(tracker)
    assert parent.info.status == "FINISHED"
    assert all(
        r.data.tags[TAG_PARENT] == parent.info.run_id
        for r in tracker.search()
        if r.data.tags.get(TAG_KIND) == "row"
    )
    both = outs[0][0] + outs[1][0]
    assert both.count("started run") == 2 and both.count("reused run") == 2
