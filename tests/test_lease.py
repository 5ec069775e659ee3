"""The lease on a config hash: a live run is never taken for stale, concurrent identical jobs
run once, a worker whose launcher died ends its run KILLED (plain Tracker calls, threads and
processes; the sweep-level cases are in test_sweep.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

from mpcil.tracking import (
    KIND_ROW,
    TAG_HASH,
    TAG_HEARTBEAT,
    TAG_KIND,
    TAG_OWNER,
    Heartbeat,
    Tracker,
    claim_row,
    heartbeat_of,
    is_stale,
)


def _fake_job(uri: str, key: str, seconds: float, out: list, timeout: float = 60.0) -> None:
    """A job: claim ``key``, 'train' for ``seconds`` under a fast heartbeat, finish."""
    tracker = Tracker(uri, "lease")
    run, done = claim_row(tracker, key, "job", {TAG_KIND: KIND_ROW}, timeout=timeout, poll=0.1)
    if done is not None:
        out.append(("reused", done.info.run_id))
        return
    with Heartbeat(run, interval=0.2) as beat:
        time.sleep(seconds)
        beat.finish("FINISHED")
    out.append(("ran", run.run_id))


def _by_status(tracker: Tracker, key: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for r in tracker.search(f"tags.`{TAG_HASH}` = '{key}'"):
        out.setdefault(r.info.status, []).append(r.info.run_id)
    return out


def test_a_live_run_outlasting_the_timeout_is_not_taken_for_stale(mlflow_uri: str) -> None:
    # job A trains 6 s; B starts 0.5 s later with a 4 s staleness timeout: only A's heartbeat
    # (every 0.2 s) keeps A live. Before the lease, B marked A KILLED and ran the row again.
    # The timeout is 20 heartbeats (it was 7.5): a loaded host (a parallel session) may delay a
    # heartbeat's write by seconds, which is not what this test is about.
    out: list = []
    a = threading.Thread(target=_fake_job, args=(mlflow_uri, "k", 6.0, out, 4.0))
    a.start()
    time.sleep(0.5)
    _fake_job(mlflow_uri, "k", 0.0, out, timeout=4.0)
    a.join()
    assert sorted(kind for kind, _ in out) == ["ran", "reused"]
    assert out[0][1] == out[1][1]  # B reused A's run
    status = _by_status(Tracker(mlflow_uri, "lease"), "k")
    assert status == {"FINISHED": [out[0][1]]}


def test_concurrent_identical_jobs_leave_one_finished_run_per_hash(mlflow_uri: str) -> None:
    # three launches of the same two-job sweep at once: every hash runs once, the others wait
    out: list = []
    threads = [
        threading.Thread(target=_fake_job, args=(mlflow_uri, key, 1.0, out))
        for key in ("row_a", "row_b")
        for _ in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    tracker = Tracker(mlflow_uri, "lease")
    for key in ("row_a", "row_b"):
        status = _by_status(tracker, key)
        assert list(status) == ["FINISHED"] and len(status["FINISHED"]) == 1, status
    assert sorted(kind for kind, _ in out) == ["ran"] * 2 + ["reused"] * 4


def test_a_stale_run_is_killed_and_its_job_taken_over(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "lease")
    old = tracker.start_run("job", {TAG_KIND: KIND_ROW, TAG_HASH: "s", TAG_HEARTBEAT: "1000.0"})
    run, done = claim_row(tracker, "s", "job", {TAG_KIND: KIND_ROW})
    assert done is None and run.run_id != old.run_id
    assert tracker.client.get_run(old.run_id).info.status == "KILLED"
    got = tracker.client.get_run(run.run_id)
    assert got.info.status == "RUNNING" and not is_stale(got)
    assert abs(heartbeat_of(got) - time.time()) < 30


def test_a_run_whose_local_owner_died_is_stale_at_once(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "lease")
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    import socket

    run = tracker.start_run(
        "job",
        {
            TAG_HASH: "o",
            TAG_HEARTBEAT: f"{time.time():.3f}",
            TAG_OWNER: f"{socket.gethostname()}:{dead}",
        },
    )
    assert is_stale(tracker.client.get_run(run.run_id))
    mine = tracker.start_run(
        "job",
        {
            TAG_HASH: "o",
            TAG_HEARTBEAT: f"{time.time():.3f}",
            TAG_OWNER: f"{socket.gethostname()}:{os.getpid()}",
        },
    )
    assert not is_stale(tracker.client.get_run(mine.run_id))
    remote = tracker.start_run(
        "job", {TAG_HASH: "o", TAG_HEARTBEAT: f"{time.time():.3f}", TAG_OWNER: "another-host:1"}
    )
    assert not is_stale(tracker.client.get_run(remote.run_id))


def test_heartbeat_refreshes_and_ends_the_run_once(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "lease")
    run, _ = claim_row(tracker, "hb", "job")
    first = heartbeat_of(tracker.client.get_run(run.run_id))
    with Heartbeat(run, interval=0.2) as beat:
        time.sleep(1.0)
        assert heartbeat_of(tracker.client.get_run(run.run_id)) > first
        assert beat.finish("KILLED") and not beat.finish("FINISHED")
    assert tracker.client.get_run(run.run_id).info.status == "KILLED"


WORKER = textwrap.dedent("""
    import sys, time
    from mpcil.tracking import Heartbeat, Tracker, claim_row
    uri, out = sys.argv[1], sys.argv[2]
    run, _ = claim_row(Tracker(uri, "lease"), "orphan", "job")
    with Heartbeat(run, interval=0.5, watch_parent=True, check=0.2):
        import os
        open(out, "w").write(f"{os.getpid()} {run.run_id}")
        time.sleep(300)
""")
LAUNCHER = textwrap.dedent("""
    import subprocess, sys, time
    subprocess.Popen([sys.executable, "-c", sys.argv[1], *sys.argv[2:]])
    time.sleep(300)
""")


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


def test_a_worker_whose_launcher_dies_ends_its_run_killed_and_exits(
    mlflow_uri: str, tmp_path: Path
) -> None:
    out = tmp_path / "worker.txt"
    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER, WORKER, mlflow_uri, str(out)])
    try:
        deadline = time.monotonic() + 120
        while not (out.is_file() and out.read_text()):
            assert time.monotonic() < deadline and launcher.poll() is None
            time.sleep(0.1)
        pid, run_id = out.read_text().split()
        tracker = Tracker(mlflow_uri, "lease")
        assert tracker.client.get_run(run_id).info.status == "RUNNING"
        os.kill(launcher.pid, signal.SIGKILL)  # only the launcher
        launcher.wait(30)
        deadline = time.monotonic() + 30
        while not _gone(int(pid)):
            assert time.monotonic() < deadline, "the orphaned worker kept running"
            time.sleep(0.1)
        assert tracker.client.get_run(run_id).info.status == "KILLED"
    finally:
        if launcher.poll() is None:
            launcher.kill()
