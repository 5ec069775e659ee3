"""Leases on rows: a RUNNING run's heartbeat and owner, stale runs, and the claim of a row by one job at a time."""

from __future__ import annotations

import json
import logging
import os
import random
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mpcil.tracking.retry import with_retry
from mpcil.tracking.tags import (
    HEARTBEAT_INTERVAL,
    HEARTBEAT_TIMEOUT,
    JOB_FILE,
    TAG_HASH,
    TAG_HEARTBEAT,
    TAG_OWNER,
)

if TYPE_CHECKING:  # annotations only: runs imports this module
    from mlflow.entities import Run

    from mpcil.tracking.runs import TrackedRun, Tracker

__all__ = [
    "Heartbeat",
    "claim_row",
    "heartbeat_of",
    "is_stale",
    "latest_attempts",
    "owner_gone",
    "owner_tag",
    "read_job_files",
    "write_job_file",
]

log = logging.getLogger("mpcil.tracking")


def _age_key(run: Run) -> tuple[int, str]:
    return (int(run.info.start_time or 0), str(run.info.run_id))


def heartbeat_of(run: Run) -> float:
    """Unix time of a run's last heartbeat.

    Args:
        run: the run.

    Returns:
        Its ``mpcil.heartbeat`` tag (s), else its start time (s).
    """
    value = run.data.tags.get(TAG_HEARTBEAT)
    try:
        if value is not None:
            return float(value)
    except ValueError:
        pass
    return (run.info.start_time or 0) / 1000.0


def owner_tag() -> str:
    """The tag ``mpcil.owner`` of the runs this process holds.

    Returns:
        ``host:pid``.
    """
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"


def _pid_dead(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:  # a zombie (exited, not yet reaped) is dead too
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def owner_gone(run: Run) -> bool:
    """Whether the run's owner (tag ``mpcil.owner``) is a process of this host that has ended.

    Args:
        run: the run.

    Returns:
        True for an ended (or zombie) process of this host; False for another host's, this
        process or a run without the tag.
    """
    import socket

    host, _, pid = str(run.data.tags.get(TAG_OWNER, "")).rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    return int(pid) != os.getpid() and _pid_dead(int(pid))


def is_stale(run: Run, timeout: float = HEARTBEAT_TIMEOUT, now: float | None = None) -> bool:
    """Whether a RUNNING run is no longer held by a live job.

    Either its heartbeat is older than ``timeout`` seconds (any machine), or its owner is a process
    of this machine that has ended (a SIGKILLed job is taken over at once).

    Args:
        run: the run.
        timeout: heartbeat age (s) beyond which the run is stale.
        now: the current Unix time (s); None: the clock's.

    Returns:
        True when another job may take the run's place.
    """
    if (time.time() if now is None else now) - heartbeat_of(run) > timeout:
        return True
    return owner_gone(run)


def claim_row(
    tracker: Tracker,
    key: str,
    name: str,
    tags: Mapping[str, Any] | None = None,
    parent_run_id: str | None = None,
    *,
    resume: bool = True,
    timeout: float = HEARTBEAT_TIMEOUT,
    poll: float = HEARTBEAT_INTERVAL,
    on_wait: Callable[[Run], None] | None = None,
) -> tuple[TrackedRun | None, Run | None]:
    """Claim the job with config hash ``key``: at most one live run per hash, anywhere.

    The lease: create a run, then look at every live RUNNING run with this hash; if there is none,
    this run owns the job; otherwise it is deleted and its job waits for the oldest other
    (``on_wait(owner)`` is called once), polling every ``poll`` seconds until that run ends
    (FINISHED: reused; FAILED, KILLED, deleted because it yielded too, or a heartbeat older than
    ``timeout``: claim again after a jittered back-off). Runs with a stale heartbeat are marked
    KILLED first. This needs only a store that sees its own writes (SQLite, a server, a
    database), no lock service.

    Args:
        tracker: the experiment.
        key: the row's config hash.
        name: the run name of a new run.
        tags: more tags of a new run.
        parent_run_id: the sweep's parent run, or None.
        resume: reuse a FINISHED run with this hash.
        timeout: heartbeat age (s) beyond which a run is stale.
        poll: seconds between looks while waiting.
        on_wait: called once with the run this job waits for.

    Returns:
        ``(run, None)`` with a new RUNNING run (tag ``mpcil.heartbeat`` set; keep it alive with
        :class:`Heartbeat`), or ``(None, finished)`` when a FINISHED run with this hash exists
        (``resume``) or appears while waiting.
    """
    hash_filter = f"tags.`{TAG_HASH}` = '{key}'"
    waited_for: set[str] = set()
    attempt = 0
    while True:
        if resume:
            done = tracker.find_finished(key)
            if done is not None:
                return None, done
        tracker.kill_stale(hash_filter, timeout=timeout)
        all_tags = {
            **(tags or {}),
            TAG_HASH: key,
            TAG_HEARTBEAT: f"{time.time():.3f}",
            TAG_OWNER: owner_tag(),
        }
        run = tracker.start_run(name, all_tags, parent_run_id=parent_run_id)
        # Write, then read: of two jobs racing, at least the later reader sees the other's run
        # (the store serialises writes), so "no other live run seen" makes one owner at most.
        others = [
            r
            for r in tracker.search(f"{hash_filter} and attributes.status = 'RUNNING'")
            if r.info.run_id != run.run_id and not is_stale(r, timeout)
        ]
        if not others:
            return run, None
        tracker.delete(run.run_id)
        owner = min(others, key=_age_key)
        if on_wait is not None and owner.info.run_id not in waited_for:
            on_wait(owner)
        waited_for.add(owner.info.run_id)
        while True:
            time.sleep(poll)
            now = with_retry(tracker.client.get_run, owner.info.run_id)
            if now.info.lifecycle_stage == "deleted":  # it yielded too: try again, jittered
                break
            if now.info.status == "FINISHED" and resume:
                return None, now
            if now.info.status != "RUNNING" or is_stale(now, timeout):
                break
        attempt += 1
        time.sleep(random.uniform(0.0, min(5.0, 0.2 * 2**attempt)))


class Heartbeat:
    """A job's lease on its run: a daemon thread refreshes ``mpcil.heartbeat`` every few seconds.

    With ``watch_parent=True`` it is also the orphan watchdog of a worker process (joblib/loky,
    submitit_local): when the launcher dies (a worker it started is re-parented; another process
    of this machine sees its pid gone), the run is marked KILLED and the worker exits with code
    130, instead of running on unsupervised. The launcher is ``launcher_pid``, which the sweep
    hands to its jobs before the first starts, so a job that starts after the launcher died
    sees it gone at once; without it, the worker's parent at construction.

    :meth:`finish` ends the run once: the first of the job and the watchdog wins.

    Args:
        run: the RUNNING run (from :func:`claim_row`).
        interval: seconds between heartbeats.
        watch_parent: exit when the launcher dies.
        check: seconds between two launcher checks.
        label: the job's name in the watchdog's line.
        launcher_pid: the launcher's pid (default: this process's parent now).
    """

    def __init__(
        self,
        run: TrackedRun,
        interval: float = HEARTBEAT_INTERVAL,
        watch_parent: bool = False,
        check: float = 1.0,
        label: str = "",
        launcher_pid: int | None = None,
    ) -> None:
        import threading

        self.run, self.interval, self.check, self.label = run, interval, check, label
        self._ppid = (launcher_pid or os.getppid()) if watch_parent else None
        self._child = self._ppid is not None and os.getppid() == self._ppid
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.status: str | None = None
        self._thread = threading.Thread(target=self._loop, name="mpcil-heartbeat", daemon=True)

    def __enter__(self) -> "Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def finish(self, status: str) -> bool:
        """End the run as ``status`` unless it already ended.

        Args:
            status: ``FINISHED``, ``FAILED`` or ``KILLED``.

        Returns:
            True if this call ended it.
        """
        with self._lock:
            if self.status is not None:
                return False
            self.run.finish(status)
            self.status = status
            return True

    def orphaned(self) -> bool:
        """Whether the launcher is gone: this process was re-parented (a child of the launcher), or
        the launcher's pid is no process of this machine's (any other).

        Returns:
            True once the job has no launcher to report to.
        """
        if self._ppid is None:
            return False
        if self._child:
            return os.getppid() != self._ppid
        return _pid_dead(self._ppid)

    def _beat(self) -> None:
        with self._lock:
            if self.status is None:
                self.run.set_tags({TAG_HEARTBEAT: f"{time.time():.3f}"})

    def _loop(self) -> None:
        last = time.monotonic()
        if self.orphaned():  # the launcher died before this job started
            self._orphan_exit()
        while not self._stop.wait(self.check if self._ppid is not None else self.interval):
            if self.orphaned():
                self._orphan_exit()
            if time.monotonic() - last >= self.interval - 1e-3:
                last = time.monotonic()
                try:
                    self._beat()
                except Exception as exc:  # noqa: BLE001 - a missed beat is retried next time
                    log.warning("mpcil: heartbeat of run %s failed: %s", self.run.run_id, exc)

    def _orphan_exit(self) -> None:
        import sys

        try:
            ended = self.finish("KILLED")
        except Exception:  # noqa: BLE001 - exiting matters more; the next launch cleans up
            ended = False
        if ended:
            print(
                f"mpcil: {self.label or self.run.run_id}: the launcher (pid {self._ppid}) is "
                f"gone; run {self.run.run_id} marked KILLED, worker exits",
                file=sys.stderr,
                flush=True,
            )
        os._exit(130)


def latest_attempts(runs: Iterable[Any]) -> dict[str, Any]:
    """The newest run per config hash (``mpcil.config_hash``) among ``runs``.

    Args:
        runs: MLflow runs.

    Returns:
        ``{config hash (or run id when untagged): run}``.
    """
    out: dict[str, Any] = {}
    for r in sorted(runs, key=_age_key):
        out[r.data.tags.get(TAG_HASH, r.info.run_id)] = r
    return out


def write_job_file(output_dir: str | os.PathLike, **record: Any) -> Path:
    """Record what one sweep job did in its output directory (``mpcil_job.json``).

    Args:
        output_dir: the job's Hydra output directory.
        **record: the row, run_id, status, error, ... (JSON; other values as strings).

    Returns:
        The file's path.
    """
    path = Path(output_dir) / JOB_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, default=str))
    return path


def read_job_files(sweep_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Every job record of a sweep directory (``<sweep>/<num>/mpcil_job.json``).

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        The records in job order, each with its ``job`` (the subdirectory); unreadable files are
        left out.
    """
    out = []
    for path in Path(sweep_dir).rglob(JOB_FILE):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        rec.setdefault("job", str(path.parent.relative_to(sweep_dir)))
        out.append(rec)
    return sorted(out, key=lambda r: (len(str(r["job"])), str(r["job"])))
