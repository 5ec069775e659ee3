"""One Table 1 row as plain Python: demos, training stages, the closed-loop lap, metrics, record.

    row = Row("row1", policy=partial(NNPolicy, lr=1e-4), plant=PacejkaPlant(Track.paper()),
              demos=SyntheticDemos(), stages={"bc": BehaviouralCloning()}, budget=Budget())
    result = run_row(row, tracker=None)        # or a mpcil.tracking.TrackedRun to log into
    result.metrics["cl_likelihood"]

The steps (paper sec. 4): track -> plant -> demonstrations (cached) -> windows -> policy ->
training stages -> one closed-loop lap from s0 = 0 -> metrics -> artifacts (-> the same lap and
metrics on a held-out road, :mod:`mpcil.experiment.heldout`). The Human row is a
policy like the others: it trains nothing and its laps are the demonstrations'. No Hydra here:
the app builds a :class:`Row` from the composed config (:func:`mpcil.config.build.build_row`).
"""

from __future__ import annotations

import os
import platform
import random
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from mpcil.experiment.records import call_with, noise_ceiling_on, rollout_frame

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from mpcil.algos.stages import Budget
    from mpcil.core.track import Track
    from mpcil.core.trajectory import Trajectory
    from mpcil.demos.base import Demonstrations
    from mpcil.experiment.heldout import HeldOut
    from mpcil.metrics.context import MetricContext
    from mpcil.plants.base import Plant
    from mpcil.policies.base import Objective, Policy

__all__ = [
    "MAX_MPC_FAILURE_SHARE",
    "DemoSource",
    "MPCFailureError",
    "Recorder",
    "Row",
    "Prepared",
    "RowResult",
    "prepare",
    "run_row",
    "call_with",
    "check_mpc_failures",
    "ceiling_metrics",
]

MAX_MPC_FAILURE_SHARE = 0.05
"""Default of the largest share of the closed-loop lap's MPC solves that may fail
(``tracking.max_mpc_failure_share``)."""


class MPCFailureError(ValueError):
    """Too many MPC solves of the closed-loop lap failed: the run is not a result."""


@dataclass
class Row:
    """Everything one row (one MLflow run) is made of, as plain objects (paper sec. 4).

    The app (:mod:`mpcil.run`, via :mod:`mpcil.config.build`) instantiates them from the config; a
    Python user can build one by hand.

    Attributes:
        name: label (run name; :mod:`mpcil.table` maps preset labels to the paper's rows).
        policy: builds the policy: a class or ``functools.partial`` called with the arguments
            of ``track=`` and ``demos=`` it accepts (e.g. :class:`mpcil.policies.NNPolicy`).
        stages: stage label -> objective (loss) object, run in order; empty: no training.
        plant: the black-box simulator (:class:`mpcil.plants.Plant`).
        demos: where the demonstrations come from (:mod:`mpcil.demos.sources`).
        budget: epochs, batch sizes and caps (:class:`mpcil.algos.Budget`).
        windows: ``ol_seconds``, ``cl_seconds``, ``overlap`` of the training windows.
        seed: training seed (torch, numpy, data shuffling).
        params: what the run logs as MLflow params (the table axes and every config value).
        config: the resolved app config, logged as ``config.yaml``.
        progress: show progress bars.
        track: the road (default ``Track.paper()``).
        max_mpc_failure_share: largest share of the closed-loop MPC solves that may fail
            before the row raises :class:`MPCFailureError` (the run ends FAILED); None: no
            limit.
        ceiling: ``{"laps": n, "drivers": k}``: a row whose policy replays the demonstrations
            (the Human row) also scores the noise ceiling, ``n`` held-out laps of its driver
            and ``k`` other drivers (:mod:`mpcil.metrics.ceiling`; ``budget.ceiling_laps``,
            ``budget.ceiling_drivers``); None
            (the default) or demonstrations that cannot drive other laps (``demos=file``):
            none.
        heldout: the held-out road the trained policy is also evaluated on
            (:class:`mpcil.experiment.heldout.HeldOut`; metrics ``heldout/*``), or None.
    """

    name: str
    policy: Callable[..., Policy]
    plant: Plant
    demos: DemoSource
    stages: Mapping[str, Objective] = field(default_factory=dict)
    budget: Budget | None = None
    windows: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0
    params: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] | None = None
    progress: bool = True
    track: Track | None = None
    max_mpc_failure_share: float | None = MAX_MPC_FAILURE_SHARE
    ceiling: Mapping[str, int] | None = None
    heldout: HeldOut | None = None


# --------------------------------------------------------------------------- protocols
class DemoSource(Protocol):
    """Where a row's demonstrations come from (:class:`mpcil.demos.sources.SyntheticDemos`,
    :class:`mpcil.demos.sources.FileDemos` or a plugin's)."""

    def load(self, track: Track, plant: Plant, progress: bool = True) -> Demonstrations:
        """The demonstrations on ``track``.

        Args:
            track: the road the laps are driven (or were recorded) on.
            plant: the black box a synthetic driver drives; a file source ignores it.
            progress: show a progress bar.

        Returns:
            The demonstrations.
        """
        ...

    def fingerprint(self) -> dict[str, Any]:
        """What the resume key needs beyond the config (a file's sha256; ``{}`` when the
        config says it all).

        Returns:
            JSON-able values, merged into the run's config hash.
        """
        ...


class Recorder(Protocol):
    """Where a row is recorded (:class:`mpcil.tracking.TrackedRun` implements it)."""

    run_id: str

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log params (the table axes and every config value).

        Args:
            params: param name -> value.
        """
        ...

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags (row, config hash, provenance).

        Args:
            tags: tag name -> value.
        """
        ...

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics at one step.

        Args:
            metrics: metric name -> value.
            step: the step (None: 0).
        """
        ...

    def log_file(self, local_path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Copy a local file into the run's artifacts.

        Args:
            local_path: the file.
            artifact_path: the artifact directory (None: the root).
        """
        ...

    def log_dict(self, obj: Mapping[str, Any], artifact_file: str) -> None:
        """Write a mapping as a JSON (or YAML) artifact.

        Args:
            obj: the mapping.
            artifact_file: its path in the run's artifacts.
        """
        ...

    def log_figure(self, figure: Figure, artifact_file: str) -> None:
        """Save a figure as an image artifact.

        Args:
            figure: the matplotlib figure.
            artifact_file: its path in the run's artifacts (``.png``).
        """
        ...


# --------------------------------------------------------------------------- steps
@dataclass
class Prepared:
    """The inputs of a row that exist before training: the road, the plant, the demos."""

    track: Track
    plant: Plant
    demos: Demonstrations
    seconds: float


@dataclass
class RowResult:
    """What a row produced."""

    row: Row
    metrics: dict[str, float]
    rollouts: list[Trajectory]
    policy: Policy | None = None
    training: dict[str, Any] | None = None
    run_id: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)


def _seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def prepare(row: Row) -> Prepared:
    """Take the road (the paper's by default) and load the demonstrations on it with the row's
    plant (cached when synthetic).

    Bad demonstration files raise here, before a run is recorded.

    Args:
        row: the row.

    Returns:
        The road, the plant, the demonstrations and the seconds it took (:class:`Prepared`).
    """
    from mpcil.core.track import Track

    t0 = time.perf_counter()
    track = row.track if row.track is not None else Track.paper()
    demos = row.demos.load(track, row.plant, progress=row.progress)
    return Prepared(track, row.plant, demos, time.perf_counter() - t0)


def run_row(
    row: Row, tracker: Recorder | None = None, prepared: Prepared | None = None
) -> RowResult:
    """Run one row end to end and record it in ``tracker`` (a run; None records nothing).

    The steps of paper sec. 4: the policy is built, trained through ``row.stages`` on windows
    of the demonstrations, driven for one closed-loop lap from s0 = 0 on the plant (a policy
    that replays the demonstrations, the Human row, returns their laps instead), and scored by
    every registered metric (the ``diag/`` diagnostics also see the trained policy, the
    held-out OL windows and the training record: docs/metrics.md). With ``row.heldout`` the
    trained policy and the human are then driven on the held-out road too, its metrics under
    ``heldout/`` (:mod:`mpcil.experiment.heldout`).

    Args:
        row: the row's objects.
        tracker: the MLflow run to write params, metrics, training curves and artifacts into.
        prepared: the output of :func:`prepare` if the caller already built it.

    Returns:
        The :class:`RowResult`: the flat metrics, the closed-loop rollouts, the trained policy,
        the training summary, the run id and the wall time of each step.
    """
    from mpcil import metrics as metrics_mod
    from mpcil.metrics import MetricContext

    prepared = prepared or prepare(row)
    seconds = {"prepare": prepared.seconds}
    if tracker is not None:
        tracker.log_params(row.params)
        tracker.set_tags({"mpcil.demos_digest": getattr(prepared.demos, "digest", "")})
    _seed_everything(row.seed)
    demos = prepared.demos
    policy = call_with(row.policy, track=prepared.track, demos=demos)
    training, ol = None, None
    trainable = any(True for _ in policy.parameters())
    datamodule = None
    if row.stages or trainable:
        from mpcil.algos import make_datamodule

        datamodule = make_datamodule(demos, policy, row.budget, seed=row.seed, windows=row.windows)
    if row.stages:
        from mpcil.algos import fit, make_stages

        assert datamodule is not None  # made above whenever the row has stages
        stages = make_stages(row.stages, row.budget)
        logger = None
        if tracker is not None:
            from mpcil.tracking.curves import CurveLogger

            logger = CurveLogger(tracker)
            counts = {k: v for k, v in datamodule.describe().items() if k != "action"}  # a param
            tracker.log_params({f"data.{k}": v for k, v in counts.items()})
        t0 = time.perf_counter()
        training = fit(
            policy, stages, datamodule, prepared.plant, logger=logger, progress=row.progress
        )
        seconds["train"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from mpcil.sim.rollout import row_laps

    rollouts = row_laps(policy, prepared.plant, progress=row.progress)
    seconds["rollout"] = time.perf_counter() - t0
    if datamodule is not None:
        import torch

        from mpcil.algos import ol_predictions

        t0 = time.perf_counter()
        with torch.no_grad():
            ol = ol_predictions(policy, datamodule)
        seconds["ol"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctx = MetricContext(
        rollouts,
        demos,
        ol,
        policy=policy,
        ol_batch=None if datamodule is None else datamodule.validation_batch("ol"),
        training=training,
    )
    values = metrics_mod.compute(ctx)
    seconds["metrics"] = time.perf_counter() - t0
    if row.ceiling is not None and getattr(policy, "replays_demonstrations", False):
        t0 = time.perf_counter()
        values.update(ceiling_metrics(row.demos, demos, prepared, row.ceiling))
        seconds["ceiling"] = time.perf_counter() - t0
    result = RowResult(
        row, values, rollouts, policy if trainable else None, training, seconds=seconds
    )
    if tracker is not None:
        _record(tracker, result, ctx, prepared)
        result.run_id = tracker.run_id
    check_mpc_failures(row, rollouts, _training_solves(policy) if row.stages else None)
    if row.heldout is not None:  # after the row's own metrics: they do not depend on it
        from mpcil.experiment import heldout as heldout_mod

        held = heldout_mod.evaluate(row, policy)
        result.metrics.update(held.metrics)
        result.seconds["heldout"] = held.seconds
        if tracker is not None:
            heldout_mod.record(tracker, held, row.name)
    return result


def ceiling_metrics(
    source: DemoSource, demos: Demonstrations, prepared: Prepared, ceiling: Mapping[str, int]
) -> dict[str, float]:
    """The noise ceiling of the driver of ``demos`` (:func:`mpcil.metrics.ceiling.noise_ceiling`).

    Args:
        source: where the demonstrations came from; it must have ``with_seed`` and ``seed``
            (:class:`mpcil.demos.sources.SyntheticDemos`), else there is no ceiling.
        demos: the run's demonstrations.
        prepared: the run's track and plant (the other laps are driven on them).
        ceiling: ``{"laps": n, "drivers": k}`` (``budget.ceiling_laps``, ``ceiling_drivers``).

    Returns:
        The ``ceiling/`` metrics, or ``{}`` for demonstrations that cannot drive other laps.
    """
    return noise_ceiling_on(source, demos, prepared.track, prepared.plant, ceiling)


def _training_solves(policy: Policy) -> tuple[int, int] | None:
    count = getattr(policy, "training_mpc_solves", None)
    return count() if callable(count) else None


def check_mpc_failures(
    row: Row, rollouts: list[Trajectory], training: tuple[int, int] | None = None
) -> None:
    """Refuse a row whose MPC solves failed too often, in training or in closed loop.

    Closed loop: one solve per step of each rollout; a rollout counts its failed solves in
    ``meta["mpc_failures"]`` (a policy without an MPC counts none). Training: every sample
    the MPC layer solved in the training and validation steps (``training``, from the
    policy's ``training_mpc_solves()``), held to the same share: a policy trained on
    fallback controls is not a result either. Called after the row is recorded, so the
    failing run keeps its metrics and artifacts for a diagnosis.

    Args:
        row: the row (its ``name`` and ``max_mpc_failure_share``).
        rollouts: the closed-loop trajectories.
        training: ``(failed, all)`` MPC solves of the training, or None (not trained).

    Raises:
        MPCFailureError: a share of failed solves is over ``row.max_mpc_failure_share``
            (one line naming the counts, the shares and the key).
    """
    limit = row.max_mpc_failure_share
    if limit is None:
        return
    counted = [t for t in rollouts if "mpc_failures" in getattr(t, "meta", {})]
    over = f"over tracking.max_mpc_failure_share={limit:g}"
    parts = []
    failed = sum(int(t.meta["mpc_failures"]) for t in counted)
    solves = sum(len(t) for t in counted)
    if solves and failed / solves > limit:
        parts.append(
            f"{failed} of {solves} closed-loop MPC solves failed ({failed / solves:.1%}, {over})"
        )
    if training is not None and training[1] > 0 and training[0] / training[1] > limit:
        share = training[0] / training[1]
        parts.append(
            f"{training[0]} of {training[1]} MPC solves in training failed ({share:.1%}, {over})"
        )
    if parts:
        raise MPCFailureError(
            f"{row.name}: {' and '.join(parts)}: the run is FAILED, its metrics are not "
            "a result (check model, plant and policy.mpc values)"
        )


# --------------------------------------------------------------------------- artifacts
def _provenance() -> dict[str, Any]:
    from mpcil.tracking import git_info, library_versions
    from mpcil.tracking.numerics import numeric_environment
    from mpcil.tracking.plugins import installed

    return {
        "git": git_info(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "libraries": library_versions(),
        "plugins": installed(),  # every installed mpcil plugin package and its version
        "numerics": numeric_environment(),  # CPU, BLAS path, threads, compiled paths
    }


def _record(tracker: Recorder, result: RowResult, ctx: MetricContext, prepared: Prepared) -> None:
    """Metrics, provenance and artifacts of a finished row."""
    import pandas as pd
    import torch

    from mpcil.report.figures import human_band, plot_lateral_deviation

    row, demos = result.row, prepared.demos
    replay = result.policy is None  # the Human row: the demonstrations' own laps
    tracker.log_metrics(result.metrics)
    # Table 1's metrics keep plain names; timers and diagnostics sit under prefixes in the UI
    extra = {f"time/{k}_s": v for k, v in result.seconds.items()}
    if not replay and "mpc_failures" in result.rollouts[0].meta:
        extra["rollout/mpc_failures"] = float(result.rollouts[0].meta["mpc_failures"])
    tracker.log_metrics(extra)
    if result.policy is not None:  # what the policy learned (e.g. the MPC's theta, paper sec. 4.5)
        tracker.log_dict(result.policy.describe(), "policy.json")
        tracker.log_metrics({f"learned/{k}": v for k, v in result.policy.learned_scalars().items()})
    prov = _provenance()
    tracker.set_tags(
        {
            "mpcil.git_commit": prov["git"]["commit"] or "none",
            "mpcil.git_dirty": prov["git"]["dirty"],
        }
    )
    tracker.log_dict(
        dict(row.config) if row.config is not None else dict(row.params), "config.yaml"
    )
    tracker.log_dict(prov, "provenance.json")
    dataset = {
        "digest": getattr(demos, "digest", None),
        "source": getattr(demos, "source", getattr(row.demos, "source", None)),
        "laps": len(demos.laps),
        "samples": int(sum(len(lap) for lap in demos.laps)),
        "path": str(getattr(row.demos, "path", "")) or None,
    }
    if hasattr(demos, "describe"):
        dataset.update(demos.describe())
    tracker.log_dict(dataset, "dataset.json")
    if result.training is not None:
        tracker.log_metrics(result.training.get("metrics") or {})  # e.g. dagger/labels
        tracker.log_dict(
            {
                "stages": result.training["stages"],
                "theta": result.training.get("theta", []),
                "time_s": result.training["time_s"],
            },
            "training.json",
        )
        if result.training.get("history"):  # train / validation loss (and theta) per epoch
            from mpcil.report.curves import plot_learning_curves

            curves = plot_learning_curves(result.training, title=f"{row.name}: learning curves")
            tracker.log_figure(curves, "learning_curves.png")
            import matplotlib.pyplot as plt

            plt.close(curves)
    band = human_band(ctx.human_model)
    curves = {
        row.name if not replay else f"lap {i}": (t.sigma, t.d)
        for i, t in enumerate(result.rollouts if replay else result.rollouts[:1])
    }
    fig = plot_lateral_deviation(
        band,
        curves,
        lane_width=prepared.track.lane_width,
        title=f"{row.name}: d over sigma vs human mean ± 2 std",
    )
    tracker.log_figure(fig, "lateral_deviation.png")
    import matplotlib.pyplot as plt

    plt.close(fig)
    with tempfile.TemporaryDirectory(prefix="mpcil-") as tmp:
        roll = Path(tmp) / "rollout.csv"
        rollout_frame(result.rollouts).to_csv(roll, index=False, float_format="%.17g")
        tracker.log_file(roll)
        if ctx.ol is not None:  # what mpcil.recompute needs for the OL metrics
            olf = Path(tmp) / "ol_predictions.csv"
            pd.DataFrame({"pred": np.ravel(ctx.ol[0]), "target": np.ravel(ctx.ol[1])}).to_csv(
                olf, index=False, float_format="%.17g"
            )
            tracker.log_file(olf)
        bandf = Path(tmp) / "human_band.csv"
        pd.DataFrame(band.to_columns()).to_csv(bandf, index=False)
        tracker.log_file(bandf)
        if result.policy is not None:
            weights = Path(tmp) / "policy_state_dict.pt"
            torch.save(result.policy.state_dict(), weights)
            tracker.log_file(weights)
