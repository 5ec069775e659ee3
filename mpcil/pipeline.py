"""One Table 1 row as plain Python: demos, training stages, the closed-loop lap, metrics, record.

    spec = RowSpec(row="row4", policy="nnmpc", algo="sl", action="delta_rate", d_la=30.0)
    result = run_row(spec, tracker=None)          # or a mpcil.tracking.TrackedRun to log into
    result.metrics["cl_likelihood"]

The steps (paper sec. 4): track -> plant -> demonstrations (cached) -> windows -> policy ->
training stages -> one closed-loop lap from s0 = 0 -> metrics -> artifacts. The Human row trains
nothing: its metrics are those of the demonstrations' own laps. No Hydra here: the app
(:mod:`mpcil.run`) builds a :class:`RowSpec` from the composed config.
"""

from __future__ import annotations

import hashlib
import math
import platform
import random
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = ["ConfigError", "RowSpec", "Prepared", "RowResult", "validate", "prepare", "run_row",
           "row_params", "file_digest", "POLICY_KINDS", "ACTIONS", "BUDGETS", "DEMO_SOURCES"]

POLICY_KINDS = ("nn", "mpc", "nnmpc", "human")
ACTIONS = ("delta", "delta_rate")
BUDGETS = ("paper", "smoke")
DEMO_SOURCES = ("synthetic", "file")
MPC_KINDS = ("mpc", "nnmpc")


class ConfigError(ValueError):
    """An impossible row configuration; the message names the value and what is accepted."""


@dataclass(frozen=True)
class RowSpec:
    """Everything that defines one row (one MLflow run). Plain values only.

    Attributes:
        row: label (run name; :mod:`mpcil.table` maps preset labels to the paper's rows).
        policy: ``nn``, ``mpc``, ``nnmpc`` or ``human``.
        algo: ``bc``, ``sl``, ``sc``, ``sl_bc``, ``bc_sc``, ``sl_sc``, or ``none`` (human).
        action: ``delta`` or ``delta_rate``.
        d_la: MPC look-ahead distance (m), > 0; N = round(d_la / (v_x dt)).
        plant: black-box simulator name (``mpcil.plants.PLANTS``).
        backend: MPC backend for ``mpc``/``nnmpc`` (``qp``, ``casadi``); ignored otherwise.
        seed: training seed (torch, numpy, NN initialisation, data shuffling).
        budget: ``paper`` or ``smoke`` (``mpcil.algos.Budget``).
        demos_source: ``synthetic`` (the calibrated human driver) or ``file``.
        demos_path: the CSV/Parquet file for ``demos_source="file"``.
        demos_laps, demos_seed: laps and seed of the synthetic driver.
        policy_options, plant_options: extra keyword arguments of the factories.
        progress: show progress bars.
        config: the resolved app config, logged as ``config.yaml`` (defaults to this spec).
    """

    row: str
    policy: str
    algo: str = "none"
    action: str = "delta"
    d_la: float = 30.0
    plant: str = "pacejka"
    backend: str | None = "qp"
    seed: int = 0
    budget: str = "paper"
    demos_source: str = "synthetic"
    demos_path: str | None = None
    demos_laps: int | None = 10
    demos_seed: int | None = 0
    policy_options: Mapping[str, Any] = field(default_factory=dict)
    plant_options: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = True
    config: Mapping[str, Any] | None = None

    @property
    def is_human(self) -> bool:
        return self.policy == "human"

    @property
    def uses_mpc(self) -> bool:
        return self.policy in MPC_KINDS


def _accepted(values: Any) -> str:
    return ", ".join(str(v) for v in values)


def validate(spec: RowSpec) -> RowSpec:
    """Check ``spec`` before any work starts; raise :class:`ConfigError` on impossible values."""
    from mpcil.algos import ALGOS
    from mpcil.mpc import BACKENDS
    from mpcil.plants import PLANTS

    if not spec.row or not str(spec.row).strip():
        raise ConfigError("row must be a non-empty label")
    if spec.policy not in POLICY_KINDS:
        raise ConfigError(f"policy={spec.policy!r} is unknown; accepted: {_accepted(POLICY_KINDS)}")
    if spec.algo not in ALGOS:
        raise ConfigError(f"algo={spec.algo!r} is unknown; accepted: {_accepted(ALGOS)}")
    if spec.action not in ACTIONS:
        raise ConfigError(f"action={spec.action!r} is unknown; accepted: {_accepted(ACTIONS)}")
    if spec.is_human and spec.algo != "none":
        raise ConfigError(f"policy=human evaluates the demonstrations and trains nothing, so it "
                          f"takes no algo (got algo={spec.algo}); accepted: algo=none, or use "
                          "experiment=human")
    if spec.policy == "nn" and spec.action != "delta":
        raise ConfigError(f"policy=nn outputs the steering angle: action={spec.action} is not "
                          "supported; accepted: action=delta (delta_rate needs an MPC policy: "
                          "mpc or nnmpc)")
    stages = ALGOS[spec.algo]
    if "sl" in stages and spec.policy != "nnmpc":
        raise ConfigError(f"algo={spec.algo} has a supervised-learning (sl) stage, which trains "
                          f"the NN setpoints of policy=nnmpc; policy={spec.policy} has none. "
                          "Accepted for this policy: bc, sc, bc_sc")
    try:
        d_la = float(spec.d_la)
    except (TypeError, ValueError):
        raise ConfigError(f"lookahead.d_la={spec.d_la!r} is not a number; accepted: a distance "
                          "in metres > 0, e.g. lookahead.d_la=15") from None
    if not math.isfinite(d_la) or d_la <= 0:
        raise ConfigError(f"lookahead.d_la={spec.d_la!r} must be a finite distance > 0 (m); "
                          "e.g. lookahead=d30, lookahead=d9_72 or lookahead.d_la=15")
    if spec.uses_mpc:
        from mpcil.mpc import horizon_for

        try:
            horizon_for(d_la)
        except ValueError as exc:
            raise ConfigError(f"lookahead.d_la={spec.d_la!r}: {exc}") from None
        if spec.backend not in BACKENDS:
            raise ConfigError(f"policy.backend={spec.backend!r} is unknown for policy="
                              f"{spec.policy}; accepted: {_accepted(BACKENDS)}")
    if spec.plant not in PLANTS:
        raise ConfigError(f"plant={spec.plant!r} is unknown; accepted: {_accepted(PLANTS)}")
    if spec.budget not in BUDGETS:
        raise ConfigError(f"budget={spec.budget!r} is unknown; accepted: {_accepted(BUDGETS)}")
    if not isinstance(spec.seed, int) or isinstance(spec.seed, bool) or spec.seed < 0:
        raise ConfigError(f"seed={spec.seed!r} must be an integer >= 0")
    if spec.demos_source not in DEMO_SOURCES:
        raise ConfigError(f"demos={spec.demos_source!r} is unknown; accepted: "
                          f"{_accepted(DEMO_SOURCES)}")
    if spec.demos_source == "file":
        if not spec.demos_path:
            raise ConfigError("demos=file needs demos.path=<CSV or Parquet file>")
        path = Path(spec.demos_path)
        if not path.is_file():
            raise ConfigError(f"demos.path={spec.demos_path}: no such file")
    else:
        n = spec.demos_laps
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ConfigError(f"demos.n_laps={n!r} must be an integer >= 1 (the paper: 10)")
        if not isinstance(spec.demos_seed, int) or spec.demos_seed < 0:
            raise ConfigError(f"demos.seed={spec.demos_seed!r} must be an integer >= 0")
    return spec


def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes (part of the resume key of ``demos=file`` rows)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def row_params(spec: RowSpec) -> dict[str, Any]:
    """The run's MLflow params: the table axes plus the data source."""
    return {
        "row": spec.row, "policy": spec.policy, "algo": spec.algo, "action": spec.action,
        "d_la": float(spec.d_la), "plant": spec.plant,
        "backend": spec.backend if spec.uses_mpc else "none", "seed": spec.seed,
        "budget": spec.budget, "demos": spec.demos_source,
        "demos_path": spec.demos_path if spec.demos_source == "file" else "none",
        "demos_laps": spec.demos_laps if spec.demos_source == "synthetic" else "file",
        "demos_seed": spec.demos_seed if spec.demos_source == "synthetic" else "file",
    }


# --------------------------------------------------------------------------- recorder
class Recorder(Protocol):
    """Where a row is recorded (:class:`mpcil.tracking.TrackedRun` implements it)."""

    run_id: str

    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def set_tags(self, tags: Mapping[str, Any]) -> None: ...
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...
    def log_file(self, local_path: Any, artifact_path: str | None = None) -> None: ...
    def log_dict(self, obj: Mapping[str, Any], artifact_file: str) -> None: ...
    def log_figure(self, figure: Any, artifact_file: str) -> None: ...


# --------------------------------------------------------------------------- steps
@dataclass
class Prepared:
    """The inputs of a row that exist before training: the road, the plant, the demos."""

    track: Any
    plant: Any
    demos: Any
    seconds: float


@dataclass
class RowResult:
    """What a row produced."""

    spec: RowSpec
    metrics: dict[str, float]
    rollouts: list[Any]
    policy: Any = None
    training: dict[str, Any] | None = None
    run_id: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)


def _seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def prepare(spec: RowSpec) -> Prepared:
    """Validate, then build the track, the plant and the demonstrations (cached when synthetic).

    Bad demonstration files raise here, before a run is recorded.
    """
    from mpcil.plants import make_plant
    from mpcil.track import Track

    validate(spec)
    t0 = time.perf_counter()
    track = Track.paper()
    plant = make_plant(spec.plant, track, **dict(spec.plant_options))
    if spec.demos_source == "file":
        from mpcil.demos.file import read_demos_file

        demos = read_demos_file(spec.demos_path, track)
    else:
        from mpcil.demos.synthetic import generate

        demos = generate(track, spec.plant, n_laps=int(spec.demos_laps),
                         seed=int(spec.demos_seed), progress=spec.progress,
                         plant_kwargs=dict(spec.plant_options) or None)
    return Prepared(track, plant, demos, time.perf_counter() - t0)


def _budget(name: str) -> Any:
    from mpcil.algos import Budget

    return Budget.paper() if name == "paper" else Budget.smoke()


def run_row(spec: RowSpec, tracker: Recorder | None = None,
            prepared: Prepared | None = None) -> RowResult:
    """Run one row end to end and record it in ``tracker`` (a run; None records nothing).

    Args:
        spec: the row.
        tracker: the MLflow run to write params, metrics, training curves and artifacts into.
        prepared: the output of :func:`prepare` if the caller already built it.
    """
    from mpcil import metrics as metrics_mod
    from mpcil.metrics import MetricContext

    prepared = prepared or prepare(spec)
    seconds = {"prepare": prepared.seconds}
    if tracker is not None:
        tracker.log_params(row_params(spec))
        tracker.set_tags({"mpcil.demos_digest": getattr(prepared.demos, "digest", "")})
    _seed_everything(spec.seed)
    demos = prepared.demos
    policy, training, ol = None, None, None
    if spec.is_human:
        rollouts = list(demos.laps)
    else:
        from mpcil.algos import fit, make_datamodule, make_stages, ol_predictions
        from mpcil.policies import make_policy
        from mpcil.rollout import closed_loop

        budget = _budget(spec.budget)
        policy = make_policy(spec.policy, prepared.track, action=spec.action,
                             d_la=float(spec.d_la), backend=spec.backend or "qp", seed=spec.seed,
                             **dict(spec.policy_options))
        stages = make_stages(spec.algo, budget)
        datamodule = make_datamodule(demos, policy, budget, seed=spec.seed)
        logger = None
        if tracker is not None:
            from mpcil.tracking import CurveLogger

            logger = CurveLogger(tracker)
            tracker.log_params({f"budget.{k}": v for k, v in budget.as_dict().items()})
            tracker.log_params({f"data.{k}": v for k, v in datamodule.describe().items()})
        t0 = time.perf_counter()
        training = fit(policy, stages, datamodule, prepared.plant, logger=logger,
                       progress=spec.progress)
        seconds["train"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rollouts = [closed_loop(policy, prepared.plant, progress=spec.progress)]
        seconds["rollout"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        import torch

        with torch.no_grad():
            ol = ol_predictions(policy, datamodule)
        seconds["ol"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctx = MetricContext(rollouts, demos, ol)
    values = metrics_mod.compute(ctx)
    seconds["metrics"] = time.perf_counter() - t0
    result = RowResult(spec, values, rollouts, policy, training, seconds=seconds)
    if tracker is not None:
        _record(tracker, result, ctx, prepared)
        result.run_id = tracker.run_id
    return result


# --------------------------------------------------------------------------- artifacts
def _rollout_frame(rollouts: list[Any]) -> Any:
    import pandas as pd

    frames = []
    for i, traj in enumerate(rollouts):
        cols = traj.to_dict()
        frame = pd.DataFrame(cols)
        frame.insert(0, "lap", i)
        frame["lane_width"] = traj.lane_width
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def _provenance() -> dict[str, Any]:
    from mpcil.tracking import git_info, library_versions

    return {"git": git_info(), "python": sys.version.split()[0], "platform": platform.platform(),
            "libraries": library_versions()}


def _record(tracker: Recorder, result: RowResult, ctx: Any, prepared: Prepared) -> None:
    """Metrics, provenance and artifacts of a finished row."""
    import pandas as pd
    import torch

    from mpcil.figures import human_band, plot_lateral_deviation

    spec, demos = result.spec, prepared.demos
    tracker.log_metrics(result.metrics)
    # Table 1's metrics keep plain names; timers and diagnostics sit under prefixes in the UI
    extra = {f"time/{k}_s": v for k, v in result.seconds.items()}
    if not spec.is_human and "mpc_failures" in result.rollouts[0].meta:
        extra["rollout/mpc_failures"] = float(result.rollouts[0].meta["mpc_failures"])
    tracker.log_metrics(extra)
    if result.policy is not None:  # what the policy learned (e.g. the MPC's theta, paper sec. 4.5)
        tracker.log_dict(result.policy.describe(), "policy.json")
        tracker.log_metrics({f"learned/{k}": v for k, v in result.policy.learned_scalars().items()})
    prov = _provenance()
    tracker.set_tags({"mpcil.git_commit": prov["git"]["commit"] or "none",
                      "mpcil.git_dirty": prov["git"]["dirty"]})
    tracker.log_dict(dict(spec.config) if spec.config is not None else _spec_dict(spec),
                     "config.yaml")
    tracker.log_dict(prov, "provenance.json")
    dataset = {"digest": getattr(demos, "digest", None),
               "source": getattr(demos, "source", spec.demos_source), "laps": len(demos.laps),
               "samples": int(sum(len(lap) for lap in demos.laps)), "path": spec.demos_path}
    if hasattr(demos, "describe"):
        dataset.update(demos.describe())
    tracker.log_dict(dataset, "dataset.json")
    if result.training is not None:
        tracker.log_dict({"stages": result.training["stages"],
                          "time_s": result.training["time_s"]}, "training.json")
    band = human_band(ctx.human_model)
    curves = {spec.row if not spec.is_human else f"lap {i}": (t.sigma, t.d)
              for i, t in enumerate(result.rollouts[:1] if not spec.is_human else result.rollouts)}
    fig = plot_lateral_deviation(band, curves, lane_width=prepared.track.lane_width,
                                 title=f"{spec.row}: d over sigma vs human mean ± 2 std")
    tracker.log_figure(fig, "lateral_deviation.png")
    import matplotlib.pyplot as plt

    plt.close(fig)
    with tempfile.TemporaryDirectory(prefix="mpcil-") as tmp:
        roll = Path(tmp) / "rollout.csv"
        _rollout_frame(result.rollouts).to_csv(roll, index=False)
        tracker.log_file(roll)
        bandf = Path(tmp) / "human_band.csv"
        pd.DataFrame(band.to_columns()).to_csv(bandf, index=False)
        tracker.log_file(bandf)
        if result.policy is not None:
            weights = Path(tmp) / "policy_state_dict.pt"
            torch.save(result.policy.state_dict(), weights)
            tracker.log_file(weights)


def _spec_dict(spec: RowSpec) -> dict[str, Any]:
    out = asdict(spec)
    out.pop("config")
    out["policy_options"] = dict(spec.policy_options)
    out["plant_options"] = dict(spec.plant_options)
    return out
