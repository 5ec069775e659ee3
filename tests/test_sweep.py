"""``-m`` sweeps: one parent run with a child per job; a killed sweep resumes; a rerun adds nothing.

One test in three launches of the app (each subprocess pays the start-up, so they are shared):
a sweep of two cheap rows (the Human row and NN + BC at ``budget=smoke``) killed with SIGKILL
while its second job runs, resumed with the joblib launcher (two processes on one SQLite store,
as ``experiment=table1`` runs), both real ``python -m mpcil.run`` processes, then run once more
by ``mpcil.run.main()`` in this process (the rerun only reads the store). ``experiment=table1``
itself is checked by composition in test_config.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from _app import run_main

from mpcil.tracking import TAG_KIND, TAG_PARENT, TAG_ROW, Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]
ROWS = "experiment=human,row1_nn_bc"


def _args(uri: str, sweep_dir: Path, *extra: str) -> list[str]:
    return [
        "-m",
        ROWS,
        *SMOKE,
        f"tracking.uri={uri}",
        "tracking.experiment=sweep",
        f"hydra.sweep.dir={sweep_dir}",
        *extra,
    ]


def _sweep(
    python: str, env: dict, cwd: Path, uri: str, sweep_dir: Path, *extra: str, timeout: float = 400
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [python, "-m", "mpcil.run", *_args(uri, sweep_dir, *extra)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _runs(tracker: Tracker) -> dict[str, list]:
    out: dict[str, list] = {}
    for r in tracker.search():
        out.setdefault(r.data.tags.get(TAG_KIND, "?"), []).append(r)
    return out


def _kill_during_second_job(
    python: str, fault_env: dict, cwd: Path, uri: str, sweep_dir: Path
) -> Tracker:
    """SIGKILL the sweep's process group while its second job trains. The job is held inside
    its training (``MPCIL_TEST_FIT=sleep``, tests/hooks/sitecustomize.py) until the kill, so
    the test does not have to catch a smoke job that trains in a second or two."""
    mark = cwd / "in-training"
    env = {**fault_env, "MPCIL_TEST_FIT": "sleep:300", "MPCIL_TEST_FIT_MARK": str(mark)}
    proc = subprocess.Popen(
        [python, "-m", "mpcil.run", *_args(uri, sweep_dir)],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    tracker = None
    deadline = time.monotonic() + 400
    try:
        while time.monotonic() < deadline:
            assert proc.poll() is None, "the sweep ended before it could be interrupted"
            if tracker is None:
                try:
                    tracker = Tracker(uri, "sweep", create=False)
                except Exception:  # noqa: BLE001 - the experiment does not exist yet
                    tracker = None
            if tracker is not None and mark.exists():
                status = {
                    r.data.tags[TAG_ROW]: r.info.status for r in _runs(tracker).get("row", [])
                }
                if status == {"human": "FINISHED", "row1_nn_bc": "RUNNING"}:
                    return tracker
            time.sleep(0.1)
        raise AssertionError("the sweep never reached its second job")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def test_killed_sweep_resumes_then_a_rerun_adds_no_runs(
    python, python_env, fault_env, workdir, mlflow_uri, capsys
):
    # 1. kill -9 while the second job (row1_nn_bc) is running: parent and child stay RUNNING
    tracker = _kill_during_second_job(python, fault_env, workdir, mlflow_uri, workdir / "ms1")
    runs = _runs(tracker)
    assert len(runs["sweep"]) == 1 and runs["sweep"][0].info.status == "RUNNING"
    parent_id = runs["sweep"][0].info.run_id
    assert (workdir / "ms1" / "mlflow_parent_run.json").is_file()

    # 2. the same sweep again, two parallel jobs: the parent is found by its sweep key, the
    #    finished Human row is reused, the killed row is marked KILLED and runs again
    resumed = _sweep(
        python,
        python_env,
        workdir,
        mlflow_uri,
        workdir / "ms2",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
    )
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert f"sweep parent run {parent_id} (resuming)" in resumed.stdout
    assert "mpcil: [job 0] rH Human: reused run" in resumed.stdout
    runs = _runs(tracker)
    assert set(runs) == {"sweep", "row"}
    assert [r.info.run_id for r in runs["sweep"]] == [parent_id]
    assert runs["sweep"][0].info.status == "FINISHED"
    status = sorted((r.data.tags[TAG_ROW], r.info.status) for r in runs["row"])
    assert status == [("human", "FINISHED"), ("row1_nn_bc", "FINISHED"), ("row1_nn_bc", "KILLED")]
    assert all(r.data.tags[TAG_PARENT] == parent_id for r in runs["row"])
    human = next(r for r in runs["row"] if r.data.tags[TAG_ROW] == "human")
    assert human.data.params["policy"] == "human" and "srr" in human.data.metrics
    nn = next(
        r
        for r in runs["row"]
        if r.data.tags[TAG_ROW] == "row1_nn_bc" and r.info.status == "FINISHED"
    )
    assert nn.data.params["policy"] == "nn" and "ol_error_mean" in nn.data.metrics

    # 3. a rerun of the finished sweep creates no run at all (in this process: the two launches
    #    above were the real command lines; this one only has to find both rows finished)
    import mpcil.run

    capsys.readouterr()
    code = run_main(mpcil.run.main, "mpcil.run", _args(mlflow_uri, workdir / "ms3"))
    again = capsys.readouterr()
    assert code == 0, again.err[-3000:]
    assert again.out.count("reused run") == 2
    assert tracker.run_count() == 4
    assert tracker.client.get_run(parent_id).info.status == "FINISHED"
