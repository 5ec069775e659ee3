"""Beyond one SQLite file: a real ``mlflow server``, a PostgreSQL store, the submitit_local
launcher, and the store failing at the sweep's start. Every sweep is two cheap rows at
``budget=smoke``; each server is started on 127.0.0.1 at a free port and stopped by its PID."""

from __future__ import annotations

import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pandas as pd
import pytest
from _services import SLURM_BINARIES, missing, postgres_problem
from _services import postgres as start_postgres

from mpcil.table import main as table_main
from mpcil.tracking import TAG_KIND, TAG_PARENT, TAG_ROW, Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]
ROWS = "experiment=human,row1_nn_bc"
PREFIXES = ("train/", "time/", "learned/", "rollout/")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sweep(
    python: str, env: dict, cwd: Path, *args: str, timeout: float = 500
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            python,
            "-m",
            "mpcil.run",
            "-m",
            ROWS,
            *SMOKE,
            "tracking.experiment=srv",
            f"hydra.sweep.dir={cwd / 'ms'}",
            *args,
        ],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _check_sweep(tracker: Tracker) -> None:
    from mpcil.metrics import names

    runs = tracker.search()
    parents = [r for r in runs if r.data.tags.get(TAG_KIND) == "sweep"]
    rows = [r for r in runs if r.data.tags.get(TAG_KIND) == "row"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert sorted((r.info.run_name, r.data.tags[TAG_ROW], r.info.status) for r in rows) == [
        ("r1 NN BC δ", "row1_nn_bc", "FINISHED"),
        ("rH Human", "human", "FINISHED"),
    ]
    assert all(r.data.tags[TAG_PARENT] == parents[0].info.run_id for r in rows)
    # the UI reads as Table 1: plain metric names are the registered metrics; the rest prefixed
    plain = set(names())
    for r in rows:
        odd = [
            k
            for k in r.data.metrics
            if not (
                k.startswith(PREFIXES) or k in plain or any(k.startswith(f"{n}_") for n in plain)
            )
        ]
        assert not odd, odd
    nn = next(r for r in rows if r.data.tags[TAG_ROW] == "row1_nn_bc")
    assert "train/bc/train_loss" in nn.data.metrics and "time/train_s" in nn.data.metrics
    arts = {a.path for a in tracker.client.list_artifacts(parents[0].info.run_id)}
    assert {"table1.md", "table1.csv", "table1.json", "figure3.png"} <= arts


@pytest.fixture
def mlflow_server(tmp_path: Path, _empty_mlflow_db: Path):
    """``mlflow server`` (SQLite backend, served artifacts) on 127.0.0.1:<free port>.

    Its database is a copy of the session's migrated empty one (the server skips the
    migration), and it runs without its job runner (``MLFLOW_SERVER_ENABLE_JOB_EXECUTION``:
    the GenAI scorer and trace-archival scheduler, a second process that imports for half a
    minute on a loaded host while the sweep starts, and that mpcil's tracking never calls)."""
    port = _free_port()
    db = tmp_path / "server.db"
    shutil.copyfile(_empty_mlflow_db, db)
    cmd = [
        sys.executable,
        "-m",
        "mlflow",
        "server",
        "--backend-store-uri",
        f"sqlite:///{db}",
        "--artifacts-destination",
        str(tmp_path / "server-artifacts"),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    log = open(tmp_path / "server.log", "w")
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2) as resp:
                    if resp.status == 200:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, "mlflow server did not come up"
            time.sleep(0.5)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the server's own process group, by its PID
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)
        log.close()


@pytest.mark.skipif(
    not missing(SLURM_BINARIES),
    reason="test_cluster.py's sweep runs against a real mlflow server (PostgreSQL, proxied "
    "artifacts) and reads its CSV table; this one runs where SLURM is absent",
)
def test_a_sweep_against_a_real_mlflow_server_and_a_csv_table_pandas_reads(
    python, python_env, workdir, mlflow_server, capsys
):
    env = {k: v for k, v in python_env.items() if not k.startswith("MLFLOW_")}
    sweep = _sweep(python, env, workdir, f"tracking.uri={mlflow_server}")
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    assert "View run" not in sweep.stdout  # MLflow's run URLs do not pollute stdout
    _check_sweep(Tracker(mlflow_server, "srv", create=False))
    # before: MLflow printed "View run ..." lines into the CSV on stdout (when the table is
    # logged to the parent run, which ends a run): that launch is the real command line; the
    # table without --log is read by mpcil.table.main() in this process
    args = ["--format", "csv", "--tracking-uri", mlflow_server, "--experiment", "srv"]
    table = subprocess.run(
        [python, "-m", "mpcil.table", *args, "--log"],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert table.returncode == 0, table.stderr[-3000:]
    capsys.readouterr()
    assert table_main(args) == 0
    plain = capsys.readouterr()
    for out, err in ((table.stdout, table.stderr), (plain.out, plain.err)):
        frame = pd.read_csv(io.StringIO(out))
        assert sorted(frame["row"]) == ["human", "row1_nn_bc"]
        assert "budget=smoke" in err  # which group the table shows


@pytest.mark.skipif(
    not missing(SLURM_BINARIES),
    reason="the same launcher plugin's real-scheduler sweep (submitit_slurm) runs in "
    "test_cluster.py with these checks; submitit_local is tested where SLURM is absent",
)
def test_submitit_local_sweep_links_children_and_prints_each_rows_summary(
    python, python_env, workdir, mlflow_uri
):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = _sweep(
        python,
        python_env,
        workdir,
        f"tracking.uri={mlflow_uri}",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=20",
    )
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    _check_sweep(Tracker(mlflow_uri, "srv", create=False))
    lines = [ln for ln in sweep.stdout.splitlines() if ln.startswith("mpcil: [job ")]
    assert any(
        ln.startswith("mpcil: [job 0] rH Human: FINISHED run ") and "srr=" in ln for ln in lines
    ), sweep.stdout[-3000:]
    assert any(
        ln.startswith("mpcil: [job 1] r1 NN BC δ: FINISHED run ") and "cl_likelihood=" in ln
        for ln in lines
    ), sweep.stdout[-3000:]


def test_an_unreachable_store_stops_the_sweep_with_one_line(python, python_env, workdir):
    # before: the callback's failure was a warning, then every job died with a traceback
    sweep = _sweep(
        python,
        python_env,
        workdir,
        "tracking.uri=postgresql://mpcil@127.0.0.1:1/x",
        f"tracking.artifact_location={workdir / 'art'}",
        timeout=300,
    )
    assert sweep.returncode == 1
    assert "Traceback" not in sweep.stderr + sweep.stdout
    errors = [ln for ln in sweep.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(
        "error: tracking: cannot open the sweep's parent run at postgresql://"
    ), sweep.stderr
    assert "Launching" not in sweep.stdout + sweep.stderr  # no job started
    assert [ln for ln in sweep.stderr.splitlines() if ln.strip()] == errors  # nothing else


def test_a_database_store_needs_an_artifact_location(python, python_env, workdir):
    sweep = _sweep(
        python, python_env, workdir, "tracking.uri=postgresql://u:secret@db/x", timeout=300
    )
    assert sweep.returncode == 1 and "Traceback" not in sweep.stderr
    assert "set tracking.artifact_location" in sweep.stderr and "secret" not in sweep.stderr


# --------------------------------------------------------------------------- PostgreSQL
@pytest.fixture
def postgres():
    """A throw-away PostgreSQL cluster on 127.0.0.1:<free port>, stopped by its PID
    (:func:`_services.postgres`, which tests/test_cluster.py's server uses too)."""
    problem = postgres_problem()
    if problem:
        pytest.skip(problem)
    with start_postgres() as uri:
        yield uri


def test_a_sweep_against_a_postgresql_store(python, python_env, workdir, postgres):
    env = {k: v for k, v in python_env.items() if not k.startswith("MLFLOW_")}
    art = workdir / "shared-artifacts"
    sweep = _sweep(
        python, env, workdir, f"tracking.uri={postgres}", f"tracking.artifact_location={art}"
    )
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    _check_sweep(Tracker(postgres, "srv", create=False))
    assert list(art.rglob("rollout.csv")) and not (workdir / "mlruns").exists()
