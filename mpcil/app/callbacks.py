"""Hydra side of tracking: the sweep's parent run, and how one job claims, runs and ends its run.

The library never imports Hydra; this module is the app's (``mpcil.run``).

:class:`MLflowSweepCallback` makes a ``-m`` sweep one MLflow parent run: it opens the parent
(or reuses the one a previous run of the same sweep left, found by its sweep key) before the
first job, hands its id, the tracking URI and the launcher's pid to the jobs through
``<sweep dir>/mlflow_parent_run.json`` (and ``MPCIL_PARENT_RUN_ID`` for local workers), and
after the last job sets the parent's status from what each job of this launch did (every job
writes ``<job dir>/mpcil_job.json``), logs Table 1, Figure 3 and the findings report
(:mod:`mpcil.findings`) to the parent and prints one line. A failure to reach the store there is fatal with one ``error:`` line.
A sweeper's search (Optuna) also gets its best trial tagged on the parent and printed, and
Table 1 and the findings only when it sampled the row presets (:mod:`mpcil.app.search`). With a
launcher whose jobs run in other processes or on other machines (submitit, ray), a
:class:`JobWatcher` in the launcher prints a line per job as it ends, with the count
``finished N / M``.

:class:`JobContext` and :func:`run_job` are one job's part: claim the config hash (a lease with
a heartbeat, so a concurrent identical job waits instead of duplicating it), print a labelled
start and finish line, watch the launcher (a worker whose launcher died marks its run KILLED
and exits), turn SIGINT/SIGTERM into KILLED, record any failure as the job's FAILED run, and
log the job's ``run.log`` (:mod:`mpcil.app.joblog`) to its run when it ends.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from mpcil.app.joblog import active_log, log_traceback
from mpcil.app.search import Search, best_line, best_trial, search_of, tag_best
from mpcil.tracking import (
    JOB_FILE,
    PARENT_ENV,
    TAG_PARENT,
    Tracker,
    claim_row,
    read_job_files,
    read_parent_file,
    redact_uri,
    resolve_uri,
    store_fault,
    sweep_key,
    sweep_overrides,
    with_retry,
    write_job_file,
    write_parent_file,
)
from mpcil.tracking.store import results_commands

if TYPE_CHECKING:
    from types import FrameType

    from mlflow.entities import Run

    from mpcil.tracking.runs import TrackedRun

__all__ = [
    "MLflowSweepCallback",
    "JobContext",
    "run_job",
    "reuse_run",
    "job_failed",
    "sweep_key_of",
    "sweep_failed",
    "fatal",
    "close_open_sweep",
    "write_traceback",
]

SWEEP_STATE: dict[str, Any] = {"failed": [], "closed": False, "sweep_dir": None, "runs": []}
"""The launcher's sweep: its directory once the parent run is open (``sweep_dir``), whether it
was closed, the jobs that failed (set by :meth:`MLflowSweepCallback.on_multirun_end`), the
runs this process started (``runs``)."""
WATCHERS: dict[str, "JobWatcher"] = {}
"""The launcher's :class:`JobWatcher` of each running sweep, by sweep directory."""


def fatal(message: str) -> None:
    """One ``error:`` line, then exit 1 (SystemExit: Hydra turns a callback's Exception into a
    warning and goes on, so that every job would then fail on its own).

    Args:
        message: the line, without ``error:``.

    Raises:
        SystemExit: always, with status 1.
    """
    sys.stdout.flush()
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(1)


def sweep_failed() -> list[str]:
    """The failed jobs of the sweep this process launched.

    Returns:
        Their names; empty if none, or no sweep.
    """
    return list(SWEEP_STATE["failed"])


def sweep_key_of(config: DictConfig) -> tuple[str, list[str]]:
    """The sweep key and the overrides it is made of, from a multirun's primary config.

    Args:
        config: the launcher's config (its ``hydra.overrides.task`` and sweeper params).

    Returns:
        ``(key, overrides)`` (:func:`mpcil.tracking.keys.sweep_key`).
    """
    overrides = list(config.hydra.overrides.task)
    node = OmegaConf.select(config, "hydra.sweeper.params")
    params = OmegaConf.to_container(node, resolve=True) if node is not None else {}
    return sweep_key(overrides, cast(dict[str, Any], params)), overrides  # a DictConfig node


def _one_line(exc: BaseException) -> str:
    fault = store_fault(exc)  # a full disk, a read-only or damaged store
    text = fault or " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, ModuleNotFoundError) and exc.name in ("psycopg", "psycopg2"):
        text += " (the PostgreSQL driver: pip install 'mpcil[postgres]')"
    return text if len(text) < 400 else text[:400] + "..."


class MLflowSweepCallback(Callback):
    """Parent MLflow run of a sweep; children are the jobs (tag ``mlflow.parentRunId``)."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Open the sweep's parent run (reused when the same sweep ran before), hand its id to the
        jobs through the sweep directory, and watch a launcher's jobs as they end.

        Args:
            config: the launcher's composed config.
            **kwargs: Hydra's (unused).
        """
        if config.get("info"):
            return
        uri = str(config.tracking.uri)
        try:
            uri = resolve_uri(config.tracking.uri, config.hydra.runtime.cwd)
            artifacts = config.tracking.get("artifact_location")
            tracker = Tracker(uri, config.tracking.experiment, artifact_location=artifacts)
            key, overrides = sweep_key_of(config)
            kept = sweep_overrides(overrides)
            name = "sweep " + (" ".join(kept) if kept else "(defaults)")
            run, reused = tracker.open_sweep(
                key, name[:250], {"mpcil.sweep_overrides": " ".join(overrides)}
            )
        except Exception as exc:  # noqa: BLE001 - store unreachable, driver missing, bad URI
            fatal(
                f"tracking: cannot open the sweep's parent run at {redact_uri(uri)}: "
                f"{_one_line(exc)}"
            )
        sweep_dir = str(config.hydra.sweep.dir)
        for stale in Path(sweep_dir).rglob(JOB_FILE):  # records of an earlier launch here
            stale.unlink(missing_ok=True)
        write_parent_file(
            sweep_dir,
            run.run_id,
            uri,
            config.tracking.experiment,
            launcher_pid=os.getpid(),
            host=socket.gethostname(),
            artifact_location=artifacts,
        )
        os.environ[PARENT_ENV] = run.run_id
        SWEEP_STATE.update(failed=[], closed=False, sweep_dir=sweep_dir)
        verb = "resuming" if reused else "created"
        print(
            f"mpcil: sweep parent run {run.run_id} ({verb}); tracking {redact_uri(uri)}", flush=True
        )
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
        if any(name in launcher for name in WATCHED_LAUNCHERS):
            watcher = JobWatcher(sweep_dir, _job_count(config))
            WATCHERS[sweep_dir] = watcher  # not on self: the launcher pickles its callbacks
            watcher.start()

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Close the sweep: the parent's status from the jobs' records, Table 1, Figure 3 and the
        findings logged to it, the recap printed (:func:`close_sweep`).

        Args:
            config: the launcher's composed config.
            **kwargs: Hydra's (unused).
        """
        if config.get("info"):
            return
        sweep_dir = str(config.hydra.sweep.dir)
        watcher = WATCHERS.pop(sweep_dir, None)
        if watcher is not None:
            watcher.stop()
        info = read_parent_file(sweep_dir)
        if info is None:
            return
        launcher = str(OmegaConf.select(config, "hydra.launcher._target_") or "")
        try:
            search = search_of(config)
        except Exception as exc:  # noqa: BLE001 - the parent must still be closed
            print(
                f"mpcil: warning: the sweeper's search not read: {_one_line(exc)}",
                file=sys.stderr,
                flush=True,
            )
            search = None
        node = config.get("findings")
        findings = OmegaConf.to_container(node, resolve=True) if node is not None else None
        close_sweep(
            info,
            sweep_dir,
            recap="BasicLauncher" not in launcher,
            search=search,
            findings=cast("dict[str, Any]", findings) if isinstance(findings, dict) else None,
        )
        for line in results_commands(info["uri"], info["experiment"], config.hydra.runtime.cwd):
            print(line, flush=True)


WATCHED_LAUNCHERS = ("submitit", "ray")
"""Launchers whose jobs' consoles are not the launcher's (files of a cluster's jobs): the
launcher prints a line per job as it ends (:class:`JobWatcher`)."""


def _job_count(config: DictConfig) -> int | None:
    """The number of jobs of the sweep: a sampler's trials, else its grid (None if unknown)."""
    trials = OmegaConf.select(config, "hydra.sweeper.n_trials")
    if trials is not None:
        return int(trials)
    try:
        from mpcil.config.preflight import job_overrides

        return len(job_overrides(list(config.hydra.overrides.task), multirun=True))
    except Exception:  # noqa: BLE001 - the count is extra; the lines go on without it
        return None


class JobWatcher:
    """Print, in the launcher, one line per job of the sweep as its ``mpcil_job.json`` appears
    (what it did, its run and its summary) and the count ``finished N / M``.

    Args:
        sweep_dir: the sweep's directory.
        total: the number of jobs (None: the count alone).
        poll: seconds between two looks at the directory.
    """

    def __init__(self, sweep_dir: str, total: int | None, poll: float = 1.0) -> None:
        self.sweep_dir, self.total, self.poll = sweep_dir, total, poll
        self.seen: set[Path] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="mpcil-jobs", daemon=True)

    def start(self) -> None:
        """Look at the directory every ``poll`` seconds, in a daemon thread."""
        self._thread.start()

    def stop(self) -> None:
        """Stop watching, after a last look (the jobs that ended since the previous one)."""
        self._stop.set()
        self._thread.join(timeout=10)
        self.scan()

    def _loop(self) -> None:
        while not self._stop.wait(self.poll):
            self.scan()

    def scan(self) -> list[str]:
        """Print the lines of the jobs that ended since the last scan.

        Returns:
            The lines printed.
        """
        lines = []
        for path in sorted(Path(self.sweep_dir).rglob(JOB_FILE)):
            if path in self.seen:
                continue
            try:
                job = json.loads(path.read_text())
            except (OSError, ValueError):  # being written: read it next time
                continue
            self.seen.add(path)
            job.setdefault("job", str(path.parent.relative_to(self.sweep_dir)))
            what = job.get("summary") or job.get("error") or ""
            count = f"{len(self.seen)} / {self.total}" if self.total else str(len(self.seen))
            lines.append(
                f"mpcil: finished {count}: [job {job.get('job')}] "
                f"{job.get('label') or job.get('row')}: {job.get('status')}"
                f"{' (reused)' if job.get('reused') else ''} run {job.get('run_id')}"
                f"{': ' + what if what else ''}"
            )
        for line in lines:
            print(line, flush=True)
        return lines


def close_sweep(
    info: Mapping[str, Any],
    sweep_dir: str,
    interrupted: bool = False,
    recap: bool = False,
    search: Search | None = None,
    findings: Mapping[str, Any] | None = None,
) -> str:
    """Set the parent's status from this launch's jobs, log Table 1, Figure 3 and the findings,
    and describe the experiment and the parent with links to them (:mod:`mpcil.report.mlflow_ui`).

    Each job's latest attempt is what its ``mpcil_job.json`` says: FAILED if any job failed (the
    line lists them), KILLED if interrupted or a job left no record, else FINISHED. A sweeper's
    ``search`` gets its best trial tagged and printed (:mod:`mpcil.app.search`), and Table 1 and
    the findings only if it sampled the experiment presets.

    Args:
        info: the sweep's parent file (``run_id``, ``uri``, ``experiment``, ...).
        sweep_dir: the sweep's directory (the jobs' records).
        interrupted: the launch was interrupted.
        recap: print the closing recap.
        search: the sweeper's search, or None for a grid sweep.
        findings: the sweep config's ``findings`` node (the report's statistics; None: the
            defaults).

    Returns:
        The parent's status: ``FINISHED``, ``FAILED`` or ``KILLED``.
    """
    jobs = read_job_files(sweep_dir)
    failed = [j for j in jobs if j.get("status") == "FAILED"]
    killed = [j for j in jobs if j.get("status") == "KILLED"]
    done = [j for j in jobs if j.get("status") == "FINISHED"]
    status = "FAILED" if failed else ("KILLED" if interrupted or killed else "FINISHED")
    try:
        tracker = Tracker(
            info["uri"], info["experiment"], artifact_location=info.get("artifact_location")
        )
        with_retry(tracker.set_status, info["run_id"], status)
        if failed:
            tracker.open_run(info["run_id"]).set_tags(
                {"mpcil.failed_jobs": "; ".join(_job_name(j) for j in failed)[:5000]}
            )
    except Exception as exc:  # noqa: BLE001
        fatal(
            f"tracking: cannot close the sweep's parent run {info['run_id']} at "
            f"{redact_uri(info['uri'])}: {_one_line(exc)}"
        )
    SWEEP_STATE.update(failed=[_job_name(j) for j in failed], closed=True)
    rows = True  # the jobs are Table 1 rows: a grid sweep, or a search over the presets
    if search is not None and not interrupted:
        _report_best(tracker, info["run_id"], done, search)
        rows = search.rows_swept
        if done and not rows:
            print(
                f"mpcil: sweep parent run {info['run_id']}: no Table 1 or findings: the trials "
                f"of a search over {', '.join(search.space) or 'no key'} are not Table 1's rows",
                flush=True,
            )
    if done and not interrupted and rows:
        try:
            from mpcil.table import log_to_parent

            where = log_to_parent(tracker, info["run_id"], [j["run_id"] for j in done])
            print(f"mpcil: sweep parent run {info['run_id']}: {where}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the rows are recorded; the summary is extra
            print(
                f"mpcil: warning: Table 1 not logged to the parent run: {_one_line(exc)}",
                file=sys.stderr,
                flush=True,
            )
        try:
            from mpcil.findings import log_to_parent as log_findings

            ids = [j["run_id"] for j in jobs if j.get("run_id")]
            where = log_findings(tracker, info["run_id"], ids, findings)
            print(f"mpcil: sweep parent run {info['run_id']}: findings {where}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the rows are recorded; the report is extra
            print(
                f"mpcil: warning: the findings not logged to the parent run: {_one_line(exc)}",
                file=sys.stderr,
                flush=True,
            )
        try:  # the MLflow UI's way in: descriptions linking to Table 1 and the rows
            from mpcil.report.mlflow_ui import describe_sweep, table1_page

            describe_sweep(tracker, info["run_id"])
            page = table1_page(tracker, info["run_id"], str(info["uri"]))
            if page is not None:
                print(f"mpcil: Table 1 in the MLflow UI: {page}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the record is complete without them
            print(
                f"mpcil: warning: the sweep's description not written: {_one_line(exc)}",
                file=sys.stderr,
                flush=True,
            )
    if recap:  # jobs ran in other processes (joblib, submitit, ray): one line per job here
        for j in jobs:
            what = j.get("summary") or j.get("error") or ""
            print(
                f"mpcil: [job {j.get('job')}] {j.get('label') or j.get('row')}: "
                f"{j.get('status')}{' (reused)' if j.get('reused') else ''} run "
                f"{j.get('run_id')}{': ' + what if what else ''}",
                flush=True,
            )
    reused = sum(bool(j.get("reused")) for j in done)
    line = (
        f"mpcil: sweep parent run {info['run_id']} {status}: {len(done)} finished "
        f"({reused} reused), {len(failed)} failed, {len(killed)} killed"
    )
    if failed:
        line += "; failed: " + "; ".join(_job_name(j) for j in failed)
    print(line, flush=True)
    return status


def close_open_sweep() -> str | None:
    """After an interrupt of the launcher: close the parent run it opened and did not close.

    Whenever the signal came (between jobs, in a joblib sweep whose workers the launcher
    killed, while the sweep was being closed), the children left RUNNING by a process that is
    gone are marked KILLED and the parent ends KILLED (FAILED if a job failed); a parent
    already closed is left as it is.

    Returns:
        What was done, for the interrupt's line, or None (no open parent).
    """
    sweep_dir = SWEEP_STATE.get("sweep_dir")
    if not sweep_dir or SWEEP_STATE.get("closed"):
        return None
    try:
        info = read_parent_file(sweep_dir)
        if info is None:
            return None
        tracker = Tracker(
            info["uri"], info["experiment"], artifact_location=info.get("artifact_location")
        )
        killed = tracker.kill_stale(f"tags.`{TAG_PARENT}` = '{info['run_id']}'")
        status = close_sweep(info, sweep_dir, interrupted=True)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - the interrupt is still reported
        return f"the sweep's parent run not closed ({_one_line(exc)})"
    return f"sweep parent run {info['run_id']} {status}, {len(killed)} unfinished job run(s) KILLED"


def _report_best(
    tracker: Tracker, parent_run_id: str, done: list[dict[str, Any]], search: Search
) -> None:
    """Find a search's best trial by the metric its run logged; tag it and print it."""
    try:
        best = best_trial(tracker, done, search.metric, search.direction)
        if best is not None:
            tag_best(tracker, parent_run_id, best, search)
    except Exception as exc:  # noqa: BLE001 - the trials are recorded; the best is extra
        print(
            f"mpcil: warning: the search's best trial not tagged: {_one_line(exc)}",
            file=sys.stderr,
            flush=True,
        )
        return
    if best is None:
        print(
            f"mpcil: sweep parent run {parent_run_id}: no best trial: no finished trial "
            f"logged a finite {search.metric}",
            flush=True,
        )
    else:
        print(best_line(parent_run_id, best, search), flush=True)


def _job_name(job: Mapping[str, Any]) -> str:
    name = f"job {job.get('job')} {job.get('label') or job.get('row') or ''}".strip()
    if job.get("overrides"):
        name += f" ({' '.join(job['overrides'])})"
    return name


# --------------------------------------------------------------------------- one job
@dataclass
class JobContext:
    """Where a job runs: its number and label, its sweep's parent, whether it owns the terminal.

    Attributes:
        multirun: a job of a ``-m`` sweep.
        num: Hydra's job number (None for a single run).
        output_dir: the job's output directory (its ``mpcil_job.json`` goes there).
        overrides: the job's own overrides (named in failure lines).
        parent_run_id: the sweep's parent run.
        watch_launcher: this process is a worker started by the launcher on this machine
            (joblib/loky, submitit_local): it exits when the launcher dies.
        launcher_pid: the launcher's pid (from the sweep's parent file), watched from the
            job's start.
    """

    multirun: bool
    num: int | None
    output_dir: str
    overrides: list[str]
    parent_run_id: str | None
    watch_launcher: bool
    launcher_pid: int | None = None

    @classmethod
    def from_hydra(cls) -> "JobContext":
        """The running job's context, read from Hydra's config and the sweep's parent file.

        Returns:
            The context; ``watch_launcher`` when the launcher is another process of this machine.
        """
        hc = HydraConfig.get()
        multirun = hc.mode == RunMode.MULTIRUN
        info = read_parent_file(hc.sweep.dir) if multirun else None
        parent = (info or {}).get("run_id") or (os.environ.get(PARENT_ENV) if multirun else None)
        launcher = (info or {}).get("launcher_pid")
        watch = bool(
            multirun
            and launcher
            and launcher != os.getpid()
            and (info or {}).get("host") == socket.gethostname()
        )
        return cls(
            multirun,
            int(hc.job.num) if multirun else None,
            str(hc.runtime.output_dir),
            list(hc.overrides.task),
            parent,
            watch,
            int(launcher) if watch and launcher is not None else None,
        )

    @property
    def owns_terminal(self) -> bool:
        """True unless this is one of several jobs sharing the console (a worker process)."""
        return not (self.multirun and self.watch_launcher)

    def label(self, name: str) -> str:
        """A line's label: ``[job N] name`` in a sweep, ``name`` alone otherwise.

        Args:
            name: the row's label.

        Returns:
            The label.
        """
        return f"[job {self.num}] {name}" if self.num is not None else name

    def record(self, **fields: Any) -> None:
        """Write the job's record (``mpcil_job.json``) in a sweep; nothing for a single run.

        Args:
            **fields: the row, label, run_id, status, error, ...
        """
        if self.multirun:
            write_job_file(self.output_dir, job=self.num, overrides=self.overrides, **fields)


class _Interrupts:
    """SIGINT and SIGTERM raise KeyboardInterrupt during a job and are remembered.

    Lightning catches a KeyboardInterrupt inside ``fit`` and calls ``exit(1)``; the remembered
    signal lets :func:`run_job` record KILLED (not FAILED) and exit 130 all the same.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "_Interrupts":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        previous = self._previous.get(signum)
        if callable(previous) and previous is not signal.default_int_handler:
            previous(signum, frame)  # the app's own handler (it remembers the signal too)
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def reuse_run(ctx: JobContext, name: str, row: str, run_id: str, key: str) -> dict[str, Any]:
    """A job whose config hash ``key`` has the FINISHED run ``run_id``: one labelled line, the
    job recorded as reused; nothing is written to the store.

    Args:
        ctx: the job.
        name: its run name.
        row: its row label.
        run_id: the finished run.
        key: the config hash.

    Returns:
        ``{"row", "run_id", "reused": True, "result": None}``, as :func:`run_job`.
    """
    print(
        f"mpcil: {ctx.label(name)}: reused run {run_id} (FINISHED, same config hash {key[:12]})",
        flush=True,
    )
    ctx.record(row=row, label=name, run_id=run_id, status="FINISHED", reused=True)
    return {"row": row, "run_id": run_id, "reused": True, "result": None}


def run_job(
    ctx: JobContext,
    tracker: Tracker,
    key: str,
    name: str,
    row: str,
    tags: Mapping[str, Any],
    work: Callable[[TrackedRun], Any],
    *,
    resume: bool = True,
    summary: Callable[[Any], str] = lambda result: "",
) -> dict[str, Any]:
    """Claim the config hash ``key``, run ``work(run)`` under a heartbeat, end the run.

    A KeyboardInterrupt or SIGTERM ends the run KILLED and raises KeyboardInterrupt; any other
    exception ends it FAILED and is raised.

    Args:
        ctx: the job's context.
        tracker: the experiment.
        key: the row's config hash.
        name: the run name.
        row: the row's label (for the records).
        tags: the run's tags.
        work: computes the row into the run it is given.
        resume: reuse a FINISHED run with this hash.
        summary: a line about ``work``'s result for the job's record.

    Returns:
        ``{"row", "run_id", "reused", "result"}``.
    """
    from mpcil.tracking import Heartbeat

    label = ctx.label(name)

    def waiting(owner: Run) -> None:
        print(
            f"mpcil: {label}: the same config is running in run {owner.info.run_id} (another "
            "launch); waiting for it",
            flush=True,
        )

    run, done = claim_row(
        tracker, key, name, tags, ctx.parent_run_id, resume=resume, on_wait=waiting
    )
    if done is not None:
        return reuse_run(ctx, name, row, str(done.info.run_id), key)
    assert run is not None  # claim_row returns a new run or a finished one
    SWEEP_STATE["runs"].append(run.run_id)
    print(f"mpcil: {label}: started run {run.run_id}", flush=True)
    interrupts = _Interrupts()
    with (
        Heartbeat(
            run, watch_parent=ctx.watch_launcher, label=label, launcher_pid=ctx.launcher_pid
        ) as beat,
        interrupts,
    ):
        try:
            result = work(run)
        except BaseException as exc:
            killed = isinstance(exc, KeyboardInterrupt) or interrupts.signum is not None
            status = "KILLED" if killed else "FAILED"
            beat.finish(status)
            ctx.record(row=row, label=name, run_id=run.run_id, status=status, error=_one_line(exc))
            if not killed:
                log_traceback(exc)
            _log_console(run)
            if killed and not isinstance(exc, KeyboardInterrupt):
                raise KeyboardInterrupt(str(exc)) from None
            raise
        beat.finish("FINISHED")
    text = summary(result)
    ctx.record(
        row=row, label=name, run_id=run.run_id, status="FINISHED", reused=False, summary=text
    )
    print(f"mpcil: {label}: finished run {run.run_id}: {text}", flush=True)
    _log_console(run)
    return {"row": row, "run_id": run.run_id, "reused": False, "result": result}


def _log_console(run: TrackedRun) -> None:
    """The job's log file (:mod:`mpcil.app.joblog`) as the artifact ``run.log`` of its run."""
    log = active_log()
    if log is None or not log.path.is_file():
        return
    log.flush()
    try:
        run.log_file(log.path)
    except Exception as exc:  # noqa: BLE001 - the run is recorded; its console is extra
        print(
            f"mpcil: warning: {log.path.name} not logged to run {run.run_id}: {_one_line(exc)}",
            file=sys.stderr,
            flush=True,
        )


def job_failed(ctx: JobContext, exc: BaseException, row: str | None = None) -> dict[str, Any]:
    """A sweep job's failure: one ``error:`` line (traceback to ``error.txt``), the job recorded.

    The other jobs of the sweep go on; the parent ends FAILED listing this job.

    Args:
        ctx: the job's context.
        exc: what the job raised.
        row: the row's label, if known.

    Returns:
        ``{"row", "status": "FAILED", "error"}``.
    """
    log_traceback(exc)
    note = write_traceback(ctx.output_dir, exc)
    print(f"error: {ctx.label(row or 'job')}: {_one_line(exc)}{note}", file=sys.stderr, flush=True)
    if not (Path(ctx.output_dir) / JOB_FILE).is_file():  # failed before a run existed
        ctx.record(row=row, label=row, run_id=None, status="FAILED", error=_one_line(exc))
    return {"row": row, "status": "FAILED", "error": _one_line(exc)}


def write_traceback(output_dir: str | os.PathLike, exc: BaseException) -> str:
    """Write ``exc``'s traceback to ``<output_dir>/error.txt``.

    Args:
        output_dir: the job's output directory.
        exc: the exception.

    Returns:
        `` (traceback: <path>)`` to append to the job's error line, or ``""`` if it could
        not be written (a full or read-only disk).
    """
    where = Path(output_dir) / "error.txt"
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        where.write_text("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    except OSError:
        return ""
    return f" (traceback: {where})"
