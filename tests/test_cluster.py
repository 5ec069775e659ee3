"""The study on a real scheduler: a single-node SLURM cluster and a Ray cluster on 127.0.0.1,
jobs tracked by an ``mlflow server`` with a PostgreSQL backend and a proxied artifact store.

The daemons start once per session (tests/_services.py) and stop by their PIDs; without their
binaries (``.ci/run`` installs Debian's slurm-wlm, munge and postgresql, and the Ray
environment ``.venv-ray``) a test is skipped with the reason. Each cluster runs one 3-job smoke
sweep (row 1, seeds 0-2). On SLURM one job is requeued (``scontrol requeue``, what preemption
does) while its run is live: the same launch checks the sweep and the requeue.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from _services import (
    SLURM_BINARIES,
    free_port,
    missing,
    mlflow_server,
    postgres,
    postgres_problem,
    ray_cluster,
    slurm_cluster,
)
from conftest import REPO, app_env

from mpcil.config.check import ConfigError
from mpcil.config.launchcheck import Partition, check_ray, check_slurm, slurm_partitions
from mpcil.config.preflight import check_launcher
from mpcil.tracking import TAG_HASH, TAG_KIND, TAG_PARENT, Tracker, TrackingError

pytestmark = pytest.mark.slow

SWEEP = ["experiment=row1_nn_bc", "seed=0,1,2", "budget=smoke", "demos.n_laps=4", "progress=false"]
SLURM_LAUNCHER = [
    "hydra/launcher=slurm",
    "hydra.launcher.partition=debug",
    "hydra.launcher.timeout_min=20",
    "hydra.launcher.mem_gb=2",
    "hydra.launcher.array_parallelism=2",
]
RAY_PYTHON = Path(os.environ.get("MPCIL_RAY_PYTHON", REPO / ".venv-ray" / "bin" / "python"))


# --------------------------------------------------------------------------- services
@pytest.fixture(scope="session")
def slurm(tmp_path_factory):
    """A single-node SLURM cluster for the session (partition ``debug``, 60 min limit)."""
    absent = missing(SLURM_BINARIES)
    if absent:
        pytest.skip(
            f"SLURM not installed ({', '.join(absent)} missing); on Debian: apt-get install -y "
            "slurm-wlm munge"
        )
    with slurm_cluster(tmp_path_factory.mktemp("slurm")) as cluster:
        yield cluster


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """``mlflow server`` for the session: a PostgreSQL backend, artifacts proxied by the
    server to a directory only it writes (``--artifacts-destination``)."""
    problem = postgres_problem()
    if problem:
        pytest.skip(problem)
    root = tmp_path_factory.mktemp("server")
    with postgres() as pg, mlflow_server(pg, root / "artifacts", root / "server.log") as url:
        yield url, root / "artifacts", root / "server.log"


def _launch(python: str, cwd: Path, env: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [python, "-m", "mpcil.run", "-m", *SWEEP, f"hydra.sweep.dir={cwd / 'ms'}", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _env(extra: dict[str, str], cache: Path) -> dict[str, str]:
    env = {k: v for k, v in app_env(cache).items() if not k.startswith("MLFLOW_")}
    return {**env, **extra}


# --------------------------------------------------------------------------- SLURM sweep
def _live_row_run(tracker: Tracker, seed: str) -> object | None:
    for r in tracker.search("attributes.status = 'RUNNING'"):
        if r.data.tags.get(TAG_KIND) == "row" and r.data.params.get("seed") == seed:
            return r
    return None


def _status(tracker: Tracker, run_id: str) -> str:
    return str(tracker.client.get_run(run_id).info.status)


def _slurm_job_of(pid: int) -> str:
    """The SLURM job id (``<array>_<task>``) of a job's process, from its environment."""
    env = dict(
        kv.split("=", 1) for kv in Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in kv
    )
    return f"{env['SLURM_ARRAY_JOB_ID']}_{env['SLURM_ARRAY_TASK_ID']}"


@pytest.fixture(scope="module")
def slurm_sweep(slurm, server, tmp_path_factory, mpcil_cache):
    """The 3-job sweep through ``hydra/launcher=slurm``; the job of seed 1 is requeued once
    its run is live (its training started: the run exists, with its heartbeat).

    The jobs hold inside training (tests/hooks/sitecustomize.py, ``sleep`` until a release
    file exists) until the requeued run has ended KILLED: a smoke job trains in under a second,
    and would otherwise finish before SLURM's SIGTERM reaches it."""
    url = server[0]
    cwd = tmp_path_factory.mktemp("slurm-sweep")
    release = cwd / "release"
    env = _env(slurm.env, mpcil_cache)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "tests" / "hooks"), env["PYTHONPATH"]])
    env.update(MPCIL_TEST_FIT="sleep:300", MPCIL_TEST_FIT_RELEASE=str(release))
    start = time.monotonic()
    proc = _launch(
        sys.executable,
        cwd,
        env,
        *SLURM_LAUNCHER,
        f"tracking.uri={url}",
        "tracking.experiment=slurm",
    )
    requeued: dict[str, object] = {}
    try:
        deadline = time.monotonic() + 600
        tracker = None
        while proc.poll() is None and not requeued and time.monotonic() < deadline:
            time.sleep(0.3)
            if tracker is None:
                try:
                    tracker = Tracker(url, "slurm", create=False)
                except Exception:  # noqa: BLE001 - the launch has not created it yet
                    continue
            run = _live_row_run(tracker, "1")
            if run is None:
                continue
            pid = int(str(run.data.tags["mpcil.owner"]).rpartition(":")[2])
            job = _slurm_job_of(pid)
            out = slurm.run("scontrol", "requeue", job)
            assert out.returncode == 0, out.stderr + slurm.daemons.tails()
            requeued.update(job=job, run_id=run.info.run_id)
            ended = time.monotonic() + 120  # until SIGTERM has ended the held run
            while time.monotonic() < ended and _status(tracker, run.info.run_id) == "RUNNING":
                time.sleep(0.3)
        release.touch()  # the held jobs go on; the requeued one trains without holding
        stdout, stderr = proc.communicate(timeout=max(1, deadline - time.monotonic()))
    except BaseException:
        release.touch()
        proc.kill()
        proc.communicate()
        raise
    elapsed = time.monotonic() - start
    tails = f"{stdout[-3000:]}\n{stderr[-3000:]}\n{slurm.daemons.tails()}"
    return {
        "proc": proc,
        "stdout": stdout,
        "stderr": stderr,
        "tails": tails,
        "requeued": requeued,
        "elapsed": elapsed,
        "cwd": cwd,
        "url": url,
        "env": env,
    }


def _check_sweep(url: str, experiment: str, artifacts: Path) -> tuple[object, list]:
    """One parent FINISHED; each of the 3 configs one FINISHED child; artifacts through the
    server (``mlflow-artifacts:``), stored only in the server's destination."""
    tracker = Tracker(url, experiment, create=False)
    location = tracker.client.get_experiment(tracker.experiment_id).artifact_location
    assert location.startswith("mlflow-artifacts:"), location
    runs = tracker.search()
    parents = [r for r in runs if r.data.tags.get(TAG_KIND) == "sweep"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    children = [r for r in runs if r.data.tags.get(TAG_PARENT) == parents[0].info.run_id]
    finished = [r for r in children if r.info.status == "FINISHED"]
    assert sorted(r.data.params["seed"] for r in finished) == ["0", "1", "2"]
    assert len({r.data.tags[TAG_HASH] for r in finished}) == 3
    for r in finished:  # read back through the server, as the UI does
        local = tracker.client.download_artifacts(
            r.info.run_id, "policy.json", str(artifacts.parent / "dl" / r.info.run_id)
        )
        assert Path(local).read_text().strip().startswith("{")
        assert r.info.artifact_uri.startswith("mlflow-artifacts:")
        assert list(artifacts.rglob(f"{r.info.run_id}/artifacts/rollout.csv"))
    arts = {a.path for a in tracker.client.list_artifacts(parents[0].info.run_id)}
    assert {"table1.md", "table1.csv", "findings.md", "figure3.png"} <= arts
    return parents[0], children


def _table(python: str, url: str, experiment: str, cwd: Path, env: dict) -> pd.DataFrame:
    args = ["--format", "csv", "--tracking-uri", url, "--experiment", experiment]
    out = subprocess.run(
        [python, "-m", "mpcil.table", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return pd.read_csv(io.StringIO(out.stdout))


def test_a_slurm_sweep_tracks_its_jobs_and_artifacts_through_the_server(slurm_sweep, server):
    s = slurm_sweep
    print(f"slurm sweep: {s['elapsed']:.1f} s")
    assert s["proc"].returncode == 0, s["tails"]
    _check_sweep(s["url"], "slurm", server[1])
    frame = _table(sys.executable, s["url"], "slurm", s["cwd"], s["env"])
    assert list(frame["row"]) == ["row1_nn_bc"] and list(frame["n_seeds"]) == [3], frame
    assert re.search(r"FINISHED: 3 finished \(0 reused\), 0 failed, 0 killed", s["stdout"])
    rows = [ln for ln in s["stdout"].splitlines() if ln.startswith("mpcil: [job ")]
    assert len(rows) == 3 and all(  # the recap: one line per job with its row and summary
        "r1 NN BC δ" in ln and ": FINISHED run " in ln and "cl_likelihood=" in ln for ln in rows
    ), s["stdout"][-3000:]


def test_a_requeued_slurm_job_resumes_and_is_counted_once(slurm_sweep, slurm):
    s = slurm_sweep
    assert s["requeued"], "no run of seed 1 was seen live: nothing requeued\n" + s["tails"]
    assert s["proc"].returncode == 0, s["tails"]
    job = str(s["requeued"]["job"])
    shown = slurm.run("scontrol", "show", "job", job).stdout
    assert re.search(r"\bRestarts=1\b", shown), shown  # SLURM ran it twice
    tracker = Tracker(s["url"], "slurm", create=False)
    first = tracker.client.get_run(str(s["requeued"]["run_id"]))
    assert first.info.status == "KILLED"  # the requeue's SIGTERM ended the live run
    same = tracker.search(f"tags.`{TAG_HASH}` = '{first.data.tags[TAG_HASH]}'")
    assert sorted(r.info.status for r in same) == ["FINISHED", "KILLED"]
    frame = _table(sys.executable, s["url"], "slurm", s["cwd"], s["env"])
    assert frame["seeds"].tolist() == ["0 1 2"], frame  # seed 1 once


# --------------------------------------------------------------------------- Ray sweep
@pytest.fixture(scope="module")
def ray(tmp_path_factory, mpcil_cache):
    if not RAY_PYTHON.is_file():
        pytest.skip(
            f"no Ray environment at {RAY_PYTHON} (the ray extra's own pins: .ci/run builds "
            ".venv-ray; or set MPCIL_RAY_PYTHON)"
        )
    env = _env({}, mpcil_cache)
    with ray_cluster(str(RAY_PYTHON), env, tmp_path_factory.mktemp("ray")) as cluster:
        yield cluster


def test_a_ray_sweep_tracks_its_jobs_and_artifacts_through_the_server(
    ray, server, tmp_path, mpcil_cache
):
    url = server[0]
    env = _env(ray.env, mpcil_cache)
    start = time.monotonic()
    proc = _launch(
        ray.python,
        tmp_path,
        env,
        "hydra/launcher=ray_cluster",
        f"hydra.launcher.ray.init.address={ray.address}",
        f"tracking.uri={url}",
        "tracking.experiment=ray",
    )
    try:
        stdout, stderr = proc.communicate(timeout=600)
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    print(f"ray sweep: {time.monotonic() - start:.1f} s")
    assert proc.returncode == 0, f"{stdout[-3000:]}\n{stderr[-3000:]}\n{ray.daemons.tails()}"
    _check_sweep(url, "ray", server[1])
    frame = _table(ray.python, url, "ray", tmp_path, env)
    assert frame["seeds"].tolist() == ["0 1 2"], frame


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("launcher", "line"),
    [
        (
            {"partition": "debgu"},
            "hydra.launcher.partition=debgu: no such SLURM partition (did you mean debug?); "
            "accepted: debug",
        ),
        (
            {"partition": None, "timeout_min": 90},
            "hydra.launcher.timeout_min=90 is over the time limit of partition debug (60 min): "
            "SLURM would keep the jobs pending; accepted: at most 60",
        ),
        (
            {"partition": "debug", "timeout_min": 1, "signal_delay_s": 120},
            "hydra.launcher.signal_delay_s=120 is not below hydra.launcher.timeout_min=1 (60 s): "
            "submitit's time-limit signal would come at each job's start; accepted: "
            "signal_delay_s < 60 * timeout_min",
        ),
    ],
)
def test_a_slurm_launch_that_cannot_run_is_one_line(slurm, launcher, line, monkeypatch):
    monkeypatch.setenv("SLURM_CONF", slurm.env["SLURM_CONF"])
    with pytest.raises(ConfigError) as err:
        check_slurm(launcher, "http://127.0.0.1:5000")  # sinfo of the running cluster
    assert str(err.value) == line
    check_slurm({"partition": "debug", "timeout_min": 60}, "http://127.0.0.1:5000")


def test_the_launch_stops_before_submitting_to_a_missing_partition(slurm, monkeypatch, tmp_path):
    monkeypatch.setenv("SLURM_CONF", slurm.env["SLURM_CONF"])
    args = ["-m", *SWEEP, *SLURM_LAUNCHER, f"tracking.uri=sqlite:///{tmp_path / 'm.db'}"]
    check_launcher(args, tmp_path)  # the preset, as the sweep above uses it, passes
    with pytest.raises(ConfigError, match=r"^hydra.launcher.partition=gpu: no such SLURM "):
        check_launcher([*args, "hydra.launcher.partition=gpu"], tmp_path)
    assert slurm.run("squeue", "-h").stdout.strip() == ""  # nothing was submitted


def test_a_store_that_does_not_answer_is_one_line_before_any_job(tmp_path):
    url = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(ConfigError) as err:
        check_launcher(["-m", *SWEEP, f"tracking.uri={url}"], tmp_path)
    assert str(err.value).startswith(
        f"tracking.uri={url}: cannot reach the tracking server {url}: "
    ), err.value


def test_the_store_on_loopback_is_refused_for_a_partition_of_other_nodes():
    parts = [Partition("cpu", True, 120.0, ("node01", "node02"))]
    launcher = {"partition": "cpu", "timeout_min": 30, "signal_delay_s": 120}
    with pytest.raises(
        ConfigError,
        match=r"^tracking.uri=http://127.0.0.1:5000 is this machine's loopback: the nodes of partition cpu \(node01, node02\) would not reach it",
    ):
        check_slurm(launcher, "http://127.0.0.1:5000", parts)
    check_slurm(launcher, "http://mlflow.example.org:5000", parts)
    check_slurm(launcher, "http://127.0.0.1:5000", [Partition("cpu", True, None, ("localhost",))])


def test_an_unreachable_ray_address_is_one_line():
    address = f"127.0.0.1:{free_port()}"
    init = {"address": address, "object_store_memory": None}
    with pytest.raises(ConfigError) as err:
        check_ray({"ray": {"init": init}})
    assert str(err.value).startswith(
        f"hydra.launcher.ray.init.address={address}: no Ray cluster answers there ("
    ), err.value
    with pytest.raises(ConfigError, match=r"object_store_memory=null"):
        check_ray({"ray": {"init": {"address": address}}})
    check_ray({"ray": {"init": {"address": None}}})  # a cluster of this machine: nothing to reach


def test_a_job_whose_node_cannot_reach_the_server_fails_before_mlflow_retries():
    # before: MLflow's client retried the connection for about 4 minutes (7 tries with
    # back-off) before the job's first error; the probe's line is the first and only one
    url = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(TrackingError, match=rf"^cannot reach the tracking server {url}: "):
        Tracker(url, "slurm")


def test_sinfo_lines_are_read_as_partitions():
    lines = "debug*|1:00:00|localhost\ngpu|2-00:30:00|n1\ngpu|2-00:30:00|n2\nlong|infinite|n3\n"
    parts = slurm_partitions(run=lambda cmd: lines)
    assert parts == [
        Partition("debug", True, 60.0, ("localhost",)),
        Partition("gpu", False, 2 * 1440 + 30.0, ("n1", "n2")),
        Partition("long", False, None, ("n3",)),
    ]
    with pytest.raises(ConfigError, match=r"over the time limit of partition gpu \(2910 min\)"):
        check_slurm({"partition": "gpu", "timeout_min": 3000}, "sqlite:////x.db", parts)
