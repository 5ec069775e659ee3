"""The experiment app: compose a config, run one Table 1 row, record it in MLflow.

    python -m mpcil.run                                          # the default row
    python -m mpcil.run experiment=row5_nnmpc_sl_rate_d9_72 budget=smoke
    python -m mpcil.run -m experiment=table1                     # every row: a sweep
    python -m mpcil.run --info metrics                           # installed metrics

The config root is ``conf/`` at the repository root, shipped inside the package as
``mpcil/conf`` (a symlink in the source tree, a copy in a wheel), so the app finds it installed
or not. Bad input ends with one ``error: ...`` line and exit code 1; a job whose resolved config
already has a FINISHED run is skipped (docs/tracking.md). In a sweep a failing job ends FAILED
with one line and the others go on (the command exits 1); Ctrl-C or SIGTERM ends the running
job's run KILLED and exits 130. The job's tracking (lease, heartbeat, labels, records) lives in
:mod:`mpcil.callbacks`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Any, cast

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpcil.build import build_row, row_label
from mpcil.callbacks import JobContext, close_sweep, job_failed, run_job, sweep_failed
from mpcil.configcheck import ConfigError
from mpcil.pipeline import prepare, run_row
from mpcil.store import results_commands
from mpcil.table import run_label
from mpcil.tracking import (
    KIND_ROW,
    TAG_KIND,
    TAG_ROW,
    Tracker,
    config_hash,
    read_parent_file,
    resolve_uri,
)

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
    """One job: validate, reuse a finished run or run the row, record it. Returns a summary."""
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
    row = build_row(cfg, cwd, choices=hc.runtime.choices)
    job = JobContext.from_hydra()
    if not job.owns_terminal:  # several jobs share the console: labelled lines, no bars
        row = dataclasses.replace(row, progress=False)
    name = run_label(row.params)
    torch_threads(int(cfg.threads))
    uri = resolve_uri(cfg.tracking.uri, cwd)
    tracker = Tracker(
        uri, str(cfg.tracking.experiment), artifact_location=cfg.tracking.get("artifact_location")
    )
    resolved = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a DictConfig
    key = config_hash(resolved, row.demos.fingerprint() or None)
    resume = bool(cfg.tracking.get("resume", True))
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


def torch_threads(n: int) -> None:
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
    A failed job returns NaN (optuna records the trial as failed)."""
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

    In a sweep a failed job does not stop the others: it ends FAILED with one line and the
    parent run lists it when the sweep ends (:mod:`mpcil.callbacks`).
    """
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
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
        if multirun:
            job_failed(JobContext.from_hydra(), exc, _row_name(cfg))
            return float("nan")
        if isinstance(exc, _errors()):
            _fail(str(exc))
        raise
    raise AssertionError("unreachable")


def print_results_commands(cfg: DictConfig) -> None:
    """Print the lines naming the table and the MLflow UI commands of the run's store
    (:func:`mpcil.store.results_commands`).

    Args:
        cfg: the job's config (its ``tracking`` node), inside the running app.
    """
    cwd = HydraConfig.get().runtime.cwd
    uri = resolve_uri(cfg.tracking.uri, cwd)
    for line in results_commands(uri, str(cfg.tracking.experiment), cwd):
        print(line, flush=True)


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
    (:mod:`mpcil.preflight`) before Hydra launches it; every other argument goes to Hydra.

    ``--cfg job`` (``-c``) is checked as its launch would be: a job that does not compose is
    the one ``error:`` line; one that composes but would not run is printed, then the line;
    the command exits 1 either way."""
    if _info_flag(sys.argv[1:]):
        _info("metrics")
        return
    from mpcil.preflight import check_command_line, compose_command_line, prints_config

    argv = sys.argv[1:]
    showing = prints_config(argv)
    invalid: str | None = None
    try:
        if showing:
            compose_command_line(argv)  # a job that does not compose has nothing to print
    except ConfigError as exc:
        _fail(str(exc))
    try:
        check_command_line(argv, os.getcwd())
    except ConfigError as exc:
        if not showing:
            _fail(str(exc))
        invalid = str(exc)  # printed after the config the user asked to see
    if invalid is None and not showing:
        from mpcil.preflight import check_launcher

        try:
            check_launcher(argv, os.getcwd())  # the cluster and the store answer
        except ConfigError as exc:
            _fail(str(exc))
    try:
        app()
    except KeyboardInterrupt:
        print(
            "error: interrupted; the unfinished run is marked KILLED and reruns on the next launch",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(130) from None
    if invalid is not None:
        _fail(f"{invalid} (the config printed above does not run: a launch stops here)")
    if sweep_failed():
        raise SystemExit(1)


if __name__ == "__main__":
    main()
