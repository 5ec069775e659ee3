"""The held-out road: a trained policy also driven on a road it was not trained on.

    row = Row(..., heldout=HeldOut(Track.generated(seed=1), functools.partial(PacejkaPlant)))
    result = run_row(row, tracker)
    result.metrics["heldout/cl_likelihood"]      # beside result.metrics["cl_likelihood"]

After the row's own lap and metrics, the policy is rebuilt on the held-out road with the
trained weights (its features and its MPC's curvature are the road's), the plant is built on
that road, and the human drives it: the row's demonstration source, same driver, seed and
number of laps (cached like any demonstrations). The human's laps there are the reference of
every metric, so CL, the distributional diagnostics and the open-loop error (on the human's
held-out windows) exist on the held-out road as on the training road. Every registered metric
is logged as ``heldout/<name>``; a lap that leaves the road is a result (``heldout/off_road``),
and its failed MPC solves are counted (``heldout/rollout/mpc_failures``), never an error. The
Human row with a noise ceiling (``row.ceiling``) scores it on the held-out road too, as
``heldout/ceiling/...`` (held-out laps of its driver and laps of other drivers there, against
its laps there). The training-road metrics are computed and recorded before, so they do not
depend on it (docs/track.md).
"""

from __future__ import annotations

import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.core.trajectory import Trajectory
    from mpcil.demos.base import Demonstrations
    from mpcil.experiment.pipeline import Recorder, Row
    from mpcil.metrics.context import MetricContext
    from mpcil.plants.base import Plant
    from mpcil.policies.base import Policy

__all__ = ["PREFIX", "HeldOut", "HeldOutResult", "evaluate", "record"]

PREFIX = "heldout/"
"""Prefix of the held-out road's metric keys (and artifact directory)."""


@dataclass
class HeldOut:
    """Where a row's trained policy is also evaluated.

    Attributes:
        track: the held-out road (:class:`mpcil.core.track.Track`).
        plant: the plant's factory, called as ``plant(track=track)`` (the row's plant class and
            parameters on the held-out road), or a plant already built on ``track``.
    """

    track: Track
    plant: Callable[..., Plant] | Plant


@dataclass
class HeldOutResult:
    """What the held-out evaluation produced.

    Attributes:
        metrics: ``heldout/<metric>`` -> value (empty when skipped).
        rollouts: the closed-loop laps on the held-out road.
        demos: the human's laps on the held-out road (the metrics' reference).
        context: the metrics' :class:`mpcil.metrics.MetricContext`.
        track: the held-out road.
        seconds: wall time of the whole evaluation (s).
        skipped: why nothing was evaluated, or None.
    """

    metrics: dict[str, float] = field(default_factory=dict)
    rollouts: list[Trajectory] = field(default_factory=list)
    demos: Demonstrations | None = None
    context: MetricContext | None = None
    track: Track | None = None
    seconds: float = 0.0
    skipped: str | None = None


def _plant_on(heldout: HeldOut) -> Plant:
    from mpcil.plants import Plant

    if isinstance(heldout.plant, Plant) or not callable(heldout.plant):
        if getattr(heldout.plant, "track", heldout.track) is not heldout.track:
            raise ValueError("HeldOut.plant must be built on HeldOut.track (or be a factory)")
        return heldout.plant
    return heldout.plant(track=heldout.track)


def _policy_on(row: Row, trained: Policy, track: Track, demos: Demonstrations) -> Policy:
    """The row's policy built on ``track`` with ``trained``'s weights and mode."""
    from mpcil.experiment.records import call_with

    policy = call_with(row.policy, track=track, demos=demos)
    state = trained.state_dict()
    if state:
        policy.to(dtype=trained.param_dtype)
        policy.load_state_dict(state)
    policy.train(trained.training)
    return policy


def _metrics(ctx: MetricContext) -> dict[str, float]:
    """Every registered metric on ``ctx``; one that fails (a lap far off the road can make a
    filter's input non-finite) is NaN with a warning, not an error."""
    from mpcil import metrics as metrics_mod

    out: dict[str, float] = {}
    for name in metrics_mod.names():
        try:
            out.update(metrics_mod.compute(ctx, [name]))
        except (metrics_mod.MetricError, ValueError) as exc:
            warnings.warn(f"held-out road: {exc}; logged as NaN", RuntimeWarning, stacklevel=2)
            out[name] = float("nan")
    return out


def evaluate(row: Row, trained: Policy) -> HeldOutResult:
    """Drive ``trained`` (the row's policy after training) and the human on ``row.heldout``.

    Args:
        row: the :class:`mpcil.experiment.pipeline.Row` (its ``heldout``, policy factory, demonstration
            source, budget, windows and seed).
        trained: the row's trained policy (the Human row's replay policy: the human's
            held-out laps are then its laps).

    Returns:
        The :class:`HeldOutResult`; ``skipped`` says why nothing ran when the demonstration
        source cannot drive another road (``demos=file``: recorded laps exist on one road).

    Raises:
        ValueError: the row has no held-out road (``row.heldout`` is None).
    """
    import torch

    from mpcil.metrics import MetricContext

    t0 = time.perf_counter()
    heldout = row.heldout
    if heldout is None:
        raise ValueError(f"row {row.name!r} has no held-out road (row.heldout is None)")
    if not getattr(row.demos, "any_road", False):
        return HeldOutResult(
            track=heldout.track,
            skipped=(
                f"demos source {getattr(row.demos, 'source', type(row.demos).__name__)!r} has "
                "no laps on the held-out road (only demos=synthetic drives any road)"
            ),
        )
    torch.manual_seed(row.seed)
    plant = _plant_on(heldout)
    demos = row.demos.load(heldout.track, plant, progress=row.progress)
    policy = _policy_on(row, trained, heldout.track, demos)
    from mpcil.sim.rollout import row_laps

    rollouts = row_laps(policy, plant, progress=row.progress)
    ol, ol_batch = None, None
    if any(True for _ in policy.parameters()) or row.stages:
        from mpcil.algos import make_datamodule, ol_predictions

        datamodule = make_datamodule(demos, policy, row.budget, seed=row.seed, windows=row.windows)
        with torch.no_grad():
            ol = ol_predictions(policy, datamodule)
        ol_batch = datamodule.validation_batch("ol")
    ctx = MetricContext(rollouts, demos, ol, policy=policy, ol_batch=ol_batch)
    values = {f"{PREFIX}{k}": v for k, v in _metrics(ctx).items()}
    replay = getattr(policy, "replays_demonstrations", False)
    if not replay and "mpc_failures" in rollouts[0].meta:
        values[f"{PREFIX}rollout/mpc_failures"] = float(rollouts[0].meta["mpc_failures"])
    if replay and row.ceiling is not None:  # the Human (held-out) rows on this road
        from mpcil.experiment.records import noise_ceiling_on

        ceiling = noise_ceiling_on(row.demos, demos, heldout.track, plant, row.ceiling)
        values.update({f"{PREFIX}{k}": v for k, v in ceiling.items()})
    return HeldOutResult(
        values, rollouts, demos, ctx, heldout.track, time.perf_counter() - t0, None
    )


def record(tracker: Recorder, result: HeldOutResult, row_name: str) -> None:
    """Log a held-out evaluation into the row's run.

    Metrics ``heldout/*`` and ``time/heldout_s``; tags ``mpcil.heldout_track`` (the road's
    name) and ``mpcil.heldout_demos_digest``; artifacts ``heldout/track.json`` (the road's
    knots), ``heldout/lateral_deviation.png`` (the lap against the human band there),
    ``heldout/rollout.csv`` and ``heldout/human_band.csv``. A skipped evaluation logs the tag
    ``mpcil.experiment.heldout`` saying why.

    Args:
        tracker: the run (:class:`mpcil.experiment.pipeline.Recorder`).
        result: what :func:`evaluate` returned.
        row_name: the row's label (the figure's title).
    """
    import matplotlib.pyplot as plt
    import pandas as pd

    from mpcil.experiment.records import rollout_frame
    from mpcil.report.figures import human_band, plot_lateral_deviation

    if result.skipped is not None:
        tracker.set_tags({"mpcil.experiment.heldout": f"skipped: {result.skipped}"})
        return
    track, context = result.track, result.context
    assert track is not None and context is not None, "an evaluated result has both"
    tracker.log_metrics({**result.metrics, "time/heldout_s": result.seconds})
    tracker.set_tags(
        {
            "mpcil.heldout_track": track.name,
            "mpcil.heldout_demos_digest": getattr(result.demos, "digest", ""),
        }
    )
    tracker.log_dict(track.describe(), f"{PREFIX}track.json")
    band = human_band(context.human_model)
    replay = getattr(context.policy, "replays_demonstrations", False)
    curves = {
        row_name if not replay else f"lap {i}": (t.sigma, t.d)
        for i, t in enumerate(result.rollouts if replay else result.rollouts[:1])
    }
    fig = plot_lateral_deviation(
        band,
        curves,
        lane_width=track.lane_width,
        title=f"{row_name} on the held-out road {track.name}: d vs human mean ± 2 std",
    )
    tracker.log_figure(fig, f"{PREFIX}lateral_deviation.png")
    plt.close(fig)
    with tempfile.TemporaryDirectory(prefix="mpcil-heldout-") as tmp:
        roll = Path(tmp) / "rollout.csv"
        rollout_frame(result.rollouts).to_csv(roll, index=False, float_format="%.17g")
        tracker.log_file(roll, PREFIX.rstrip("/"))
        bandf = Path(tmp) / "human_band.csv"
        pd.DataFrame(band.to_columns()).to_csv(bandf, index=False)
        tracker.log_file(bandf, PREFIX.rstrip("/"))
