"""The experiment app: compose a config, run one Table 1 row, record it in MLflow.

    python -m mpcil.run                                          # the default row
    python -m mpcil.run experiment=row5_nnmpc_sl_rate_d9_72 budget=smoke
    python -m mpcil.run -m experiment=table1                     # every row: a sweep
    python -m mpcil.run --info metrics                           # installed metrics

The config root is ``conf/`` at the repository root, shipped inside the package as
``mpcil/conf`` (a symlink in the source tree, a copy in a wheel), so the app finds it installed
or not. Bad input ends with one ``error: ...`` line and exit code 1; a job whose resolved config
already has a FINISHED run is skipped (docs/tracking.md).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpcil.build import build_row, validate
from mpcil.configcheck import ConfigError
from mpcil.pipeline import prepare, run_row
from mpcil.tracking import (
    KIND_ROW,
    PARENT_ENV,
    TAG_HASH,
    TAG_KIND,
    TAG_ROW,
    Tracker,
    config_hash,
    read_parent_file,
    resolve_uri,
)

CONFIG_PATH = "conf"
"""Relative to this file: ``mpcil/conf`` (-> the repository's ``conf/``)."""

SUMMARY_METRICS = ("ol_error_mean", "cl_likelihood", "off_road", "lateral_jerk_mean",
                   "lateral_deviation_mean", "lateral_deviation_std", "srr")


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(1)


def _mark_sweep(status: str) -> None:
    """A job of a sweep failed or was killed: so is its parent (the next launch reopens it)."""
    try:
        hc = HydraConfig.get()
        if hc.mode != RunMode.MULTIRUN:
            return
        info = read_parent_file(hc.sweep.dir)
        if info:
            Tracker(info["uri"], info["experiment"]).set_status(info["run_id"], status)
    except Exception:  # noqa: BLE001 - reporting the job's own error matters more
        pass


# --------------------------------------------------------------------------- the job
def _parent_run_id(hc: Any) -> str | None:
    if hc.mode != RunMode.MULTIRUN:
        return None
    info = read_parent_file(hc.sweep.dir)
    return info["run_id"] if info else os.environ.get(PARENT_ENV)


def _summary(row: str, metrics: dict[str, float], run_id: str) -> str:
    parts = [f"{k}={metrics[k]:.3g}" for k in SUMMARY_METRICS if k in metrics]
    return f"mpcil: {row}: " + " ".join(parts) + f" (run {run_id})"


class _TermAsInterrupt:
    """Turn SIGTERM into KeyboardInterrupt for the duration of a job, so its run ends KILLED."""

    def __enter__(self) -> None:
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            def handler(signum: int, frame: Any) -> None:
                raise KeyboardInterrupt(f"signal {signum}")

            self.previous = signal.signal(signal.SIGTERM, handler)

    def __exit__(self, *exc: Any) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)


def execute(cfg: DictConfig) -> dict[str, Any]:
    """One job: validate, reuse a finished run or run the row, record it. Returns a summary."""
    hc = HydraConfig.get()
    if cfg.get("info"):
        return {"info": _info(str(cfg.info))}
    if hc.runtime.choices.get("experiment") == "table1" and hc.mode != RunMode.MULTIRUN:
        raise ConfigError("experiment=table1 is a sweep over the Table 1 rows: run it with -m, "
                          "e.g. python -m mpcil.run -m experiment=table1")
    cwd = hc.runtime.cwd
    row = build_row(cfg, cwd, choices=hc.runtime.choices)
    torch_threads(int(cfg.threads))
    uri = resolve_uri(cfg.tracking.uri, cwd)
    tracker = Tracker(uri, str(cfg.tracking.experiment))
    key = config_hash(OmegaConf.to_container(cfg, resolve=True), row.demos.fingerprint() or None)
    if cfg.tracking.get("resume", True):
        done = tracker.find_finished(key)
        if done is not None:
            print(f"mpcil: {row.name}: reused run {done.info.run_id} (FINISHED, same config "
                  f"hash {key[:12]})", flush=True)
            return {"row": row.name, "run_id": done.info.run_id, "reused": True,
                    "metrics": dict(done.data.metrics)}
    stale = tracker.kill_stale(f"tags.`{TAG_HASH}` = '{key}'")
    if stale:
        print(f"mpcil: {row.name}: marked {len(stale)} unfinished run(s) KILLED: "
              f"{', '.join(stale)}", flush=True)
    prepared = prepare(row)  # bad demos files fail here, before a run exists
    parent = _parent_run_id(hc)
    run = tracker.start_run(row.name, {TAG_KIND: KIND_ROW, TAG_ROW: row.name, TAG_HASH: key},
                            parent_run_id=parent)
    status = "FAILED"
    try:
        with _TermAsInterrupt():
            result = run_row(row, run, prepared)
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        run.finish(status)
    print(_summary(row.name, result.metrics, run.run_id), flush=True)
    return {"row": row.name, "run_id": run.run_id, "reused": False, "metrics": result.metrics}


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
    objective is returned negated, so ``hydra/sweeper=optuna`` needs no further keys)."""
    if "metrics" not in summary:
        return None
    name = str(cfg.objective.metric)
    metrics = summary["metrics"]
    if name not in metrics:
        raise ConfigError(f"objective.metric={name} is not a metric of this run; accepted: "
                          f"{', '.join(sorted(metrics))}")
    value = float(metrics[name])
    wanted = str(cfg.objective.direction)
    try:
        sweeper = HydraConfig.get().sweeper
        direction = OmegaConf.select(sweeper, "direction")
    except ValueError:
        direction = None
    if direction is not None:
        direction = str(getattr(direction, "name", direction)).lower()
        if direction != wanted:
            print(f"mpcil: {summary.get('row')}: objective {name} ({wanted}) = {value:.6g}; "
                  f"returned as {-value:.6g} to a sweeper that will {direction} it", flush=True)
            return -value
    return value


@hydra.main(config_path=CONFIG_PATH, config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> float | None:
    """The Hydra task: runs one job and returns its objective (``objective.metric``) for a
    sweeper; errors of the library end as one ``error:`` line, exit code 1."""
    try:
        return objective_value(cfg, execute(cfg))
    except _errors() as exc:
        _mark_sweep("FAILED")
        _fail(str(exc))
    except KeyboardInterrupt:
        _mark_sweep("KILLED")
        raise
    except Exception:
        _mark_sweep("FAILED")
        raise
    raise AssertionError("unreachable")


def _info_flag(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg == "--info" and i + 1 < len(argv) and argv[i + 1] == "metrics":
            return "metrics"
        if arg == "--info=metrics":
            return "metrics"
    return None


def main() -> None:
    """Entry point: ``--info metrics`` is mpcil's; every job of the command line is validated
    (:mod:`mpcil.preflight`) before Hydra launches it; every other argument goes to Hydra."""
    if _info_flag(sys.argv[1:]):
        _info("metrics")
        return
    from mpcil.preflight import check_command_line

    try:
        check_command_line(sys.argv[1:], os.getcwd())
    except ConfigError as exc:
        _fail(str(exc))
    try:
        app()
    except KeyboardInterrupt:
        print("error: interrupted; the unfinished run is marked KILLED and reruns on the next "
              "launch", file=sys.stderr)
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
