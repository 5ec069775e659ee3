"""The experiment app: compose a config, run one Table 1 row, record it in MLflow.

    python -m mpcil.run                                          # the default row
    python -m mpcil.run experiment=row5_nnmpc_sl_rate_d9_72 budget=smoke
    python -m mpcil.run -m experiment=table1                     # every row: a sweep
    python -m mpcil.run --info metrics                           # installed metrics

The config root is ``conf/`` at the repository root, shipped inside the package as
``mpcil/conf`` (a symlink in the source tree, a copy in a wheel), so the app finds it installed
or not. Bad input ends with one ``error: ...`` line and exit code 1; a job whose resolved config
already has a FINISHED run is skipped (docs/tracking.md). In a sweep a failing job ends FAILED
with one line and the others go on (the command exits 1); Ctrl-C or SIGTERM, at any moment,
ends the running job's run and an open sweep's parent KILLED with one line and exits 130
(SIGINT) or 143 (SIGTERM). A store or disk fault is one line too (docs/reliability.md). The job's tracking (lease, heartbeat, labels, records) lives in
:mod:`mpcil.app.callbacks`.
"""

from __future__ import annotations

import os
import signal
import sys

if __name__ == "__main__":  # the imports below take seconds: an interrupt there is one line

    def _interrupted_at_start(signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        os.write(2, f"error: interrupted ({name}) while starting; no run was made\n".encode())
        os._exit(128 + signum)

    for _sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(_sig) is not signal.SIG_IGN:  # ignored by the parent: left so
            signal.signal(_sig, _interrupted_at_start)

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpcil.app.callbacks import (
    SWEEP_STATE,
    JobContext,
    close_open_sweep,
    close_sweep,
    job_failed,
    reuse_run,
    run_job,
    sweep_failed,
    write_traceback,
)
from mpcil.app.joblog import JobLog
from mpcil.config.build import build_row, resume_key, row_label, row_params, validate_reused
from mpcil.config.check import ConfigError
from mpcil.experiment.pipeline import prepare, run_row
from mpcil.table import run_label
from mpcil.tracking import (
    KIND_ROW,
    TAG_KIND,
    TAG_ROW,
    Tracker,
    config_hash,
    read_parent_file,
    resolve_uri,
    store_fault,
)
from mpcil.tracking.resume import Finished, sqlite_finished
from mpcil.tracking.store import results_commands

if TYPE_CHECKING:
    from types import FrameType

CONFIG_PATH = "conf"
"""Relative to this file: ``mpcil/conf`` (-> the repository's ``conf/``)."""

SUMMARY_METRICS = (
    "ol_error_mean",
    "cl_likelihood",
    "off_road",
    "lateral_jerk_mean",
    "lateral_deviation_mean",
    "lateral_deviation_std",
    "srr",
)


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(1)


def _summary(metrics: dict[str, float]) -> str:
    return " ".join(f"{k}={metrics[k]:.3g}" for k in SUMMARY_METRICS if k in metrics)


def execute(cfg: DictConfig) -> dict[str, Any]:
    """One job: validate, reuse a finished run or run the row, record it.

    Args:
        cfg: the job's composed config.

    Returns:
        The job's summary: ``row``, ``run_id``, ``reused`` and ``metrics`` (``info`` for
        ``info=metrics``, which lists the metrics and runs nothing).

    Raises:
        ConfigError: a bad config, or ``experiment=table1`` without ``-m``.
    """
    hc = HydraConfig.get()
    if cfg.get("info"):
        return {"info": _info(str(cfg.info))}
    choices = hc.runtime.choices
    if choices.get("experiment") == "table1" and hc.mode != RunMode.MULTIRUN:
        raise ConfigError(
            "experiment=table1 is a sweep over the Table 1 rows: run it with -m, "
            "e.g. python -m mpcil.run -m experiment=table1"
        )
    cwd = hc.runtime.cwd
    job = JobContext.from_hydra()
    uri = resolve_uri(cfg.tracking.uri, cwd)
    resume = bool(cfg.tracking.get("resume", True))
    tracker = None
    if resume:
        reused, tracker = _reuse(cfg, job, uri)
        if reused is not None:
            return reused
    row = build_row(cfg, cwd, choices=hc.runtime.choices)
    if not job.owns_terminal:  # several jobs share the console: labelled lines, no bars
        row = dataclasses.replace(row, progress=False)
    name = run_label(row.params)
    torch_threads(int(cfg.threads))
    tracker = tracker or _tracker(cfg, uri)
    resolved = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a DictConfig
    key = config_hash(resolved, row.demos.fingerprint() or None)
    prepared = None
    if not (resume and tracker.find_finished(key) is not None):
        prepared = prepare(row)  # bad demos files fail here, before a run exists
    out = run_job(
        job,
        tracker,
        key,
        name,
        row.name,
        {TAG_KIND: KIND_ROW, TAG_ROW: row.name},
        lambda run: run_row(row, run, prepared),
        resume=resume,
        summary=lambda result: _summary(result.metrics),
    )
    result = out.pop("result")
    if result is not None:
        out["metrics"] = result.metrics
    elif out.get("run_id"):  # a reused run: its logged metrics, for the sweeper's objective
        try:
            out["metrics"] = dict(tracker.client.get_run(out["run_id"]).data.metrics)
        except Exception:  # noqa: BLE001 - the objective then reports what is missing
            pass
    return out


def _tracker(cfg: DictConfig, uri: str) -> Tracker:
    artifacts = cfg.tracking.get("artifact_location")
    return Tracker(uri, str(cfg.tracking.experiment), artifact_location=artifacts)


def _reuse(cfg: DictConfig, job: JobContext, uri: str) -> tuple[dict[str, Any] | None, Any]:
    """The skip of a job whose config hash has a FINISHED run, decided before anything that
    training needs (torch, Lightning, the plants, the MPC) is imported: the resume key
    (:func:`mpcil.config.build.resume_key`), then one read of a SQLite store (:mod:`mpcil.tracking.resume`),
    else :meth:`Tracker.find_finished` on any other store.

    Returns:
        ``(summary, tracker)``: the reused job's summary (None: the job runs, through
        :func:`run_job`, which claims its hash whatever was found here) and the tracker made
        on the way (None if none).
    """
    hc = HydraConfig.get()
    experiment = str(cfg.tracking.experiment)
    tracker = None
    try:
        key = resume_key(cfg, hc.runtime.cwd)
        try:
            done = sqlite_finished(uri, experiment, key)
        except LookupError:  # not a SQLite file it can read: ask the store through MLflow
            tracker = _tracker(cfg, uri)
            run = tracker.find_finished(key)
            done = None
            if run is not None:
                tags = run.data.tags
                done = Finished(
                    run.info.run_id, dict(run.data.metrics), run.info.run_name, tags.get(TAG_ROW)
                )
        if done is None:
            return None, tracker
        if cfg.get("row"):  # the job's own label, as a job that trains names its run
            params = row_params(cfg, hc.runtime.choices)
            name, row = run_label(params), str(params["row"])
        elif done.row is not None:  # derived from the policy's class: the finished run's label
            name, row = done.name, done.row
        else:
            return None, tracker
    except Exception:  # noqa: BLE001 - the way of record says what is wrong, in its order
        return None, tracker
    validate_reused(cfg)
    out = reuse_run(job, name, row, done.run_id, key)
    out.pop("result")
    out["metrics"] = done.metrics
    return out, tracker


def torch_threads(n: int) -> None:
    """Set torch's intra-op threads (the ``threads`` config value).

    Args:
        n: threads, >= 1.
    """
    import torch

    torch.set_num_threads(n)


def _info(what: str) -> str:
    if what != "metrics":
        raise ConfigError(f"info={what!r} is unknown; accepted: metrics")
    from mpcil.metrics import format_listing

    text = format_listing()
    print(text, flush=True)
    return text


def _errors() -> tuple[type[BaseException], ...]:
    from mlflow.exceptions import MlflowException

    from mpcil.metrics import MetricError

    return (ValueError, MetricError, OmegaConfBaseException, MlflowException, FileNotFoundError)


def objective_value(cfg: DictConfig, summary: dict[str, Any]) -> float | None:
    """The job's objective for a sweeper: ``metrics[objective.metric]``, oriented for the
    sweeper's own ``direction`` when it has one (optuna minimises by default: a maximised
    objective is returned negated, so ``hydra/sweeper=optuna`` needs no further keys).

    Args:
        cfg: the job's config (``objective.metric``, ``objective.direction``).
        summary: what :func:`execute` returned.

    Returns:
        The value; NaN for a failed job (optuna records the trial as failed); None when the job
        computed no metrics.

    Raises:
        ConfigError: ``objective.metric`` is not a metric of the run.
    """
    if summary.get("failed"):
        return float("nan")
    if "metrics" not in summary:
        return None
    name = str(cfg.objective.metric)
    metrics = summary["metrics"]
    if name not in metrics:
        raise ConfigError(
            f"objective.metric={name} is not a metric of this run; accepted: "
            f"{', '.join(sorted(metrics))}"
        )
    value = float(metrics[name])
    wanted = str(cfg.objective.direction)
    try:
        direction = OmegaConf.select(HydraConfig.get().sweeper, "direction")
    except ValueError:
        direction = None
    if direction is not None:
        direction = str(getattr(direction, "name", direction)).lower()
        if direction != wanted:
            print(
                f"mpcil: {summary.get('row')}: objective {name} ({wanted}) = {value:.6g}; "
                f"returned as {-value:.6g} to a sweeper that will {direction} it",
                flush=True,
            )
            return -value
    return value


@hydra.main(config_path=CONFIG_PATH, config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> float | None:
    """The Hydra task: runs one job and returns its objective (``objective.metric``) for a
    sweeper; errors of the library end as one ``error:`` line, exit code 1.

    In a sweep a failed job does not stop the others: it ends FAILED with one line and the parent
    run lists it when the sweep ends (:mod:`mpcil.app.callbacks`).

    Args:
        cfg: the job's config, composed by Hydra.

    Returns:
        The objective (:func:`objective_value`).
    """
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    with JobLog(job_log_path()) as log:  # the job's console and traceback in its run.log
        try:
            summary = execute(cfg)
            value = objective_value(cfg, summary)
            if not multirun and summary.get("run_id"):  # a sweep says it when it ends
                print_results_commands(cfg)
            return value
        except KeyboardInterrupt:
            if multirun:
                _close_interrupted_sweep()
            raise
        except Exception as exc:
            log.traceback(exc)
            if multirun:
                job_failed(JobContext.from_hydra(), exc, _row_name(cfg))
                return float("nan")
            fault = store_fault(exc, _uri_of(cfg))
            if fault is not None:  # a full disk, a read-only or damaged store: one line
                _fail(fault + write_traceback(HydraConfig.get().runtime.output_dir, exc))
            if isinstance(exc, _errors()):
                _fail(str(exc))
            raise
    raise AssertionError("unreachable")


def job_log_path() -> Path:
    """The running job's log file.

    Returns:
        The file of Hydra's job logging, ``<job dir>/run.log`` (``<output dir>/<job name>.log``
        when job logging has no file handler).
    """
    hc = HydraConfig.get()
    try:
        logging_cfg = cast(DictConfig, hc.job_logging)  # a node of the Hydra config
        name = OmegaConf.select(logging_cfg, "handlers.file.filename", throw_on_missing=True)
        if name:
            return Path(str(name))
    except Exception:  # noqa: BLE001 - an interpolation that only Hydra's logging resolves
        pass
    return Path(str(hc.runtime.output_dir)) / f"{hc.job.name}.log"


def print_results_commands(cfg: DictConfig) -> None:
    """Print the lines naming the table and the MLflow UI commands of the run's store
    (:func:`mpcil.tracking.store.results_commands`).

    Args:
        cfg: the job's config (its ``tracking`` node), inside the running app.
    """
    cwd = HydraConfig.get().runtime.cwd
    uri = resolve_uri(cfg.tracking.uri, cwd)
    for line in results_commands(uri, str(cfg.tracking.experiment), cwd):
        print(line, flush=True)


def _uri_of(cfg: DictConfig) -> str | None:
    try:
        return resolve_uri(cfg.tracking.uri, HydraConfig.get().runtime.cwd, make_dirs=False)
    except Exception:  # noqa: BLE001 - the line then names no store
        return None


def _row_name(cfg: DictConfig) -> str | None:
    try:
        return row_label(cfg)
    except Exception:  # noqa: BLE001 - a config too broken to name
        return None


def _close_interrupted_sweep() -> None:
    """Ctrl-C in a sweep run by the launcher itself: the parent ends KILLED (or FAILED)."""
    try:
        hc = HydraConfig.get()
        info = read_parent_file(hc.sweep.dir)
        if info and JobContext.from_hydra().owns_terminal:
            close_sweep(info, str(hc.sweep.dir), interrupted=True)
    except Exception:  # noqa: BLE001 - reporting the interrupt matters more
        pass


def _info_flag(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg == "--info" and i + 1 < len(argv) and argv[i + 1] == "metrics":
            return "metrics"
        if arg == "--info=metrics":
            return "metrics"
    return None


def main() -> None:
    """Entry point: ``--info metrics`` is mpcil's; every job of the command line is validated
    (:mod:`mpcil.config.preflight`) before Hydra launches it; every other argument goes to Hydra.

    ``--cfg job`` (``-c``) is checked as its launch would be: a job that does not compose is
    the one ``error:`` line; one that composes but would not run is printed, then the line;
    the command exits 1 either way."""
    received: list[int] = []

    def interrupt(signum: int, frame: FrameType | None) -> None:
        received.append(signum)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    import threading

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():  # SIGTERM as Ctrl-C, throughout
        for watched in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(watched) is not signal.SIG_IGN:  # ignored by the parent: left so
                previous[int(watched)] = signal.signal(watched, interrupt)
    try:
        _main()
    except KeyboardInterrupt:
        signum = received[-1] if received else int(signal.SIGINT)
        for number in previous:  # the record is closed once
            signal.signal(number, signal.SIG_IGN)
        sweep = close_open_sweep()
        if sweep is None and not SWEEP_STATE["runs"] and not SWEEP_STATE["sweep_dir"]:
            done = "no run was made"
        else:
            done = (f"{sweep}; " if sweep else "") + (
                "an unfinished run is marked KILLED and reruns on the next launch"
            )
        print(
            f"error: interrupted ({signal.Signals(signum).name}); {done}",
            file=sys.stderr,
            flush=True,
        )
        _forget_the_interrupt()
        raise SystemExit(128 + signum) from None
    finally:
        for number, handler in previous.items():  # not the start's: the app has started
            started = getattr(handler, "__name__", "") == "_interrupted_at_start"
            signal.signal(number, signal.SIG_DFL if started else handler)


def _forget_the_interrupt() -> None:
    """Let the handled interrupt end the process with its exit code, not by the signal.

    Under ``python -m``, CPython remembers a KeyboardInterrupt that escaped a string's
    ``exec`` (dataclasses and namedtuples make their methods so, at import) and, once the
    interpreter has finished, kills the process with SIGINT even when the program went on to
    handle it: the exit status was -2 instead of 130 when Ctrl-C landed in such an ``exec``. A
    string ``exec`` that completes clears that memory; this one runs after the interrupt was
    handled."""
    exec("")


def _trust_the_preflight() -> None:
    """Skip the basic sweeper's second composition of every job.

    Hydra's basic sweeper composes each job of a batch once more before launching it
    (``Sweeper.validate_batch_is_legal``) only to see that it composes; the preflight has just
    composed and validated every one of those jobs, from the same overrides and search path
    (``mpcil.config.preflight.job_overrides`` expands the sweep as the basic sweeper does). The
    repeat was a quarter of a no-op rerun's time (docs/benchmarks.md, "Fixed cost per job"). Other
    sweepers (Optuna: trials the preflight cannot know) keep their validation."""
    from collections.abc import Sequence

    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.plugins.sweeper import Sweeper

    def validated_by_the_preflight(self: Sweeper, batch: Sequence[Sequence[str]]) -> None:
        del self, batch

    BasicSweeper.validate_batch_is_legal = validated_by_the_preflight  # type: ignore[method-assign]


def _main() -> None:
    if _info_flag(sys.argv[1:]):
        _info("metrics")
        return
    from mpcil.config.preflight import check_command_line, compose_command_line, prints_config

    argv = sys.argv[1:]
    showing = prints_config(argv)
    invalid: str | None = None
    try:
        if showing:
            compose_command_line(argv)  # a job that does not compose has nothing to print
    except ConfigError as exc:
        _fail(str(exc))
    try:
        validated = check_command_line(argv, os.getcwd())
    except ConfigError as exc:
        if not showing:
            _fail(str(exc))
        invalid = str(exc)  # printed after the config the user asked to see
    if invalid is None and not showing:
        from mpcil.config.preflight import check_launcher

        try:
            check_launcher(argv, os.getcwd())  # the cluster and the store answer
        except ConfigError as exc:
            _fail(str(exc))
        if validated:
            _trust_the_preflight()
    app()
    if invalid is not None:
        _fail(f"{invalid} (the config printed above does not run: a launch stops here)")
    if sweep_failed():
        raise SystemExit(1)


if __name__ == "__main__":
    main()
