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
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mpcil.callbacks import JobContext, close_sweep, job_failed, run_job, sweep_failed
from mpcil.pipeline import (
    ConfigError,
    RowSpec,
    file_digest,
    prepare,
    row_params,
    run_row,
    validate,
)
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

SUMMARY_METRICS = ("ol_error_mean", "cl_likelihood", "off_road", "lateral_jerk_mean",
                   "lateral_deviation_mean", "lateral_deviation_std", "srr")


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(1)


# --------------------------------------------------------------------------- config -> spec
def _derived_row(cfg: DictConfig) -> str:
    if cfg.policy.kind == "human":
        return "human"
    d_la = cfg.lookahead.d_la
    d_la = f"{d_la:g}" if isinstance(d_la, (int, float)) else str(d_la)
    return f"{cfg.policy.kind}_{cfg.algo.name}_{cfg.action.name}_d{d_la}"


def spec_from_config(cfg: DictConfig, base_dir: str | os.PathLike | None = None) -> RowSpec:
    """Build and validate the :class:`RowSpec` of a composed config (no work is done)."""
    from mpcil.algos import ALGOS

    if OmegaConf.is_missing(cfg.demos, "path"):
        raise ConfigError("demos=file needs demos.path=<CSV or Parquet file> (docs/demos.md)")
    algo = str(cfg.algo.name)
    stages = tuple(str(s) for s in (cfg.algo.get("stages") or ()))
    if algo in ALGOS and stages != ALGOS[algo]:
        raise ConfigError(f"algo.stages={list(stages)} does not match algo={algo} "
                          f"({list(ALGOS[algo])}); pick the algo option with those stages "
                          f"(accepted: {', '.join(ALGOS)})")
    threads = cfg.get("threads", 1)
    if not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads={threads!r} must be an integer >= 1")
    path = cfg.demos.get("path")
    if path:
        p = Path(str(path)).expanduser()
        path = str(p if p.is_absolute() else Path(base_dir or os.getcwd()) / p)
    container = OmegaConf.to_container(cfg, resolve=True)
    spec = RowSpec(
        row=str(cfg.row) if cfg.get("row") else _derived_row(cfg),
        policy=str(cfg.policy.kind),
        algo=algo,
        action=str(cfg.action.name),
        d_la=cfg.lookahead.d_la,
        plant=str(cfg.plant.name),
        backend=None if cfg.policy.get("backend") is None else str(cfg.policy.backend),
        seed=cfg.seed,
        budget=str(cfg.budget.name),
        demos_source=str(cfg.demos.source),
        demos_path=path,
        demos_laps=cfg.demos.get("n_laps"),
        demos_seed=cfg.demos.get("seed"),
        policy_options=dict(cfg.policy.get("options") or {}),
        plant_options=dict(cfg.plant.get("options") or {}),
        progress=bool(cfg.get("progress", True)),
        config=container,
    )
    return validate(spec)


# --------------------------------------------------------------------------- the job
def _summary(metrics: dict[str, float]) -> str:
    return " ".join(f"{k}={metrics[k]:.3g}" for k in SUMMARY_METRICS if k in metrics)


def execute(cfg: DictConfig) -> dict[str, Any]:
    """One job: validate, reuse a finished run or run the row, record it. Returns a summary."""
    hc = HydraConfig.get()
    if cfg.get("info"):
        return {"info": _info(str(cfg.info))}
    choices = hc.runtime.choices
    if choices.get("experiment") == "table1" and hc.mode != RunMode.MULTIRUN:
        raise ConfigError("experiment=table1 is a sweep over the Table 1 rows: run it with -m, "
                          "e.g. python -m mpcil.run -m experiment=table1")
    cwd = hc.runtime.cwd
    spec = spec_from_config(cfg, cwd)
    job = JobContext.from_hydra()
    if not job.owns_terminal:  # several jobs share the console: labelled lines, no bars
        spec = dataclasses.replace(spec, progress=False)
    name = run_label(row_params(spec))
    torch_threads(int(cfg.threads))
    uri = resolve_uri(cfg.tracking.uri, cwd)
    tracker = Tracker(uri, str(cfg.tracking.experiment),
                      artifact_location=cfg.tracking.get("artifact_location"))
    extra = None
    if spec.demos_source == "file":  # an edited file is a new config
        extra = {"demos_file_sha256": file_digest(spec.demos_path)}
    key = config_hash(OmegaConf.to_container(cfg, resolve=True), extra)
    resume = bool(cfg.tracking.get("resume", True))
    prepared = None
    if not (resume and tracker.find_finished(key) is not None):
        prepared = prepare(spec)  # bad demos files fail here, before a run exists
    out = run_job(job, tracker, key, name, spec.row, {TAG_KIND: KIND_ROW, TAG_ROW: spec.row},
                  lambda run: run_row(spec, run, prepared), resume=resume,
                  summary=lambda result: _summary(result.metrics))
    result = out.pop("result")
    if result is not None:
        out["metrics"] = result.metrics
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


@hydra.main(config_path=CONFIG_PATH, config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> dict[str, Any]:
    """The Hydra task: errors of the library end as one ``error:`` line, exit code 1.

    In a sweep a failed job does not stop the others: it ends FAILED with one line and the
    parent run lists it when the sweep ends (:mod:`mpcil.callbacks`).
    """
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        return execute(cfg)
    except KeyboardInterrupt:
        if multirun:
            _close_interrupted_sweep()
        raise
    except Exception as exc:
        if multirun:
            return job_failed(JobContext.from_hydra(), exc, _row_name(cfg))
        if isinstance(exc, _errors()):
            _fail(str(exc))
        raise
    raise AssertionError("unreachable")


def _row_name(cfg: DictConfig) -> str | None:
    try:
        return str(cfg.row) if cfg.get("row") else _derived_row(cfg)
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
    """Entry point: ``--info metrics`` is mpcil's; every other argument goes to Hydra."""
    if _info_flag(sys.argv[1:]):
        _info("metrics")
        return
    try:
        app()
    except KeyboardInterrupt:
        print("error: interrupted; the unfinished run is marked KILLED and reruns on the next "
              "launch", file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    if sweep_failed():
        raise SystemExit(1)


if __name__ == "__main__":
    main()
