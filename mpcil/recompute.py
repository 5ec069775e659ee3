"""Recompute the metrics of finished runs from what they logged (after installing a metric).

    python -m mpcil.recompute                         # every FINISHED row run: missing metrics
    python -m mpcil.recompute --metrics srr,ttlc      # these metrics, recomputed and overwritten
    python -m mpcil.recompute --run RUN_ID --dry-run  # print what would be logged
    python -m mpcil.recompute --ceiling               # the Human runs' noise ceiling, overwritten

A row run logs its closed-loop laps (``rollout.csv``), its open-loop predictions
(``ol_predictions.csv``), its resolved config (``config.yaml``) and its trained weights
(``policy_state_dict.pt``, rebuilt into the policy for the diagnostics that read it, e.g.
``diag/sl_gain_d_cl``), so every metric of paper sec. 4.4 can be evaluated again without
training: the demonstrations are rebuilt from the
config (the synthetic driver's cache, or the file), the laps are read back exactly (CSV with
17 significant digits) and the registered metrics, plugins included, run on them. Resuming a
sweep keeps a finished run as it is; this command is how a newly installed metric reaches the
runs already made. Each run it updates gets the tag ``mpcil.recomputed``.

The Human row's noise ceiling (``ceiling/`` metrics, :mod:`mpcil.metrics.ceiling`) is driven
again from the run's config (``budget.ceiling_laps`` and ``budget.ceiling_drivers``, or the
paper budget's for runs made before them):
added to the Human runs that lack it when no ``--metrics`` are named, recomputed with
``--ceiling``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

if TYPE_CHECKING:
    from mlflow.entities import Run

    from mpcil.core.trajectory import Trajectory
    from mpcil.metrics.context import MetricContext
    from mpcil.tracking.runs import Tracker

__all__ = ["recompute", "read_rollouts", "main"]

CEILING_PREFIX = "ceiling/"
OL_FILE = "ol_predictions.csv"
ROLLOUT_FILE = "rollout.csv"
WEIGHTS_FILE = "policy_state_dict.pt"


def read_rollouts(path: str | Path, steering_ratio: float) -> list[Trajectory]:
    """The laps of a run's ``rollout.csv`` as :class:`mpcil.core.trajectory.Trajectory` objects.

    Args:
        path: the downloaded file.
        steering_ratio: the ratio of laps logged before the file had the column.

    Returns:
        One trajectory per ``lap``, with the file's sampling time, lane width and ratio.
    """
    import pandas as pd

    from mpcil.core.trajectory import SIGNALS, Trajectory

    frame = pd.read_csv(path)
    laps = []
    for _, lap in frame.groupby("lap", sort=True):
        t = lap["t"].to_numpy(float)
        dt = float(np.round(np.median(np.diff(t)), 12)) if len(t) > 1 else 0.1
        cols: dict[str, Any] = {name: lap[name].to_numpy(float) for name in SIGNALS}
        action = lap["action"].to_numpy(float) if "action" in lap else None
        ratio = float(lap["steering_ratio"].iloc[0]) if "steering_ratio" in lap else steering_ratio
        laps.append(
            Trajectory(
                **cols,
                action=action,
                dt=dt,
                lane_width=float(lap["lane_width"].iloc[0]),
                steering_ratio=ratio,
            )
        )
    return laps


def _context(
    tracker: Tracker, run_id: str, tmp: Path, ceiling: bool = False
) -> tuple[MetricContext, dict[str, float]]:
    """The run's metric context and, if ``ceiling``, its noise ceiling (``{}`` without one)."""
    import pandas as pd
    import yaml
    from hydra.utils import instantiate

    from mpcil.config.build import build_road, ceiling_of
    from mpcil.experiment.pipeline import Prepared, ceiling_metrics
    from mpcil.metrics import MetricContext

    client = tracker.client
    config = yaml.safe_load(
        Path(client.download_artifacts(run_id, "config.yaml", str(tmp))).read_text()
    )
    track = build_road(config.get("track"), "track")  # the run's road (older runs: the paper's)
    plant = instantiate(config["plant"], _convert_="all", _partial_=True)(track=track)
    source = instantiate(config["demos"], _convert_="all")
    demos = source.load(track, plant, progress=False)
    limits = ceiling_of(config.get("budget"))
    extra = (
        ceiling_metrics(source, demos, Prepared(track, plant, demos, 0.0), limits)
        if ceiling
        else {}
    )
    rollouts = read_rollouts(
        client.download_artifacts(run_id, ROLLOUT_FILE, str(tmp)), plant.steering_ratio
    )
    ol = None
    names = {a.path for a in client.list_artifacts(run_id)}
    if OL_FILE in names:
        frame = pd.read_csv(client.download_artifacts(run_id, OL_FILE, str(tmp)))
        ol = (frame["pred"].to_numpy(float), frame["target"].to_numpy(float))
    policy = None
    if WEIGHTS_FILE in names:  # the trained policy, for the diagnostics that read it
        import torch

        from mpcil.experiment.records import call_with

        factory = instantiate(config["policy"], _convert_="all", _partial_=True)
        policy = call_with(factory, track=track, demos=demos)
        weights = client.download_artifacts(run_id, WEIGHTS_FILE, str(tmp))
        policy.load_state_dict(torch.load(weights, weights_only=True))
        policy.eval()
    return MetricContext(rollouts, demos, ol, policy=policy), extra


def _is_human(run: Run) -> bool:
    return run.data.params.get("policy") == "human"


def _get_run(tracker: Tracker, run_id: str) -> Run:
    from mlflow.exceptions import MlflowException

    try:
        return tracker.client.get_run(run_id)
    except MlflowException:
        raise ValueError(
            f"run {run_id!r}: no such run in the store; accepted: a run id of experiment "
            f"{tracker.experiment_name!r} (the MLflow UI, or python -m mpcil.table --format csv, "
            "lists them)"
        ) from None


def recompute(
    uri: str,
    experiment: str = "mpcil",
    run_ids: Iterable[str] | None = None,
    metrics: Sequence[str] | None = None,
    dry_run: bool = False,
    out: TextIO | None = None,
    ceiling: bool | None = None,
) -> dict[str, dict[str, float]]:
    """Recompute metrics of row runs from their logged laps and config, and log them.

    Args:
        uri: the tracking URI.
        experiment: the MLflow experiment.
        run_ids: the runs (default: every FINISHED row run of the experiment).
        metrics: registered metric names to recompute and overwrite (default: the metrics
            that a run does not have yet, e.g. a newly installed plugin's).
        dry_run: compute and print, log nothing.
        out: where progress lines go (default stdout).
        ceiling: the Human runs' noise ceiling (``ceiling/`` metrics): True recomputes it,
            False leaves it, None (default) adds it where it is missing unless ``metrics``
            are named.

    Returns:
        ``{run_id: {metric: value}}`` of what was (or, with ``dry_run``, would be) logged.
    """
    from mpcil import metrics as registry
    from mpcil.tracking import KIND_ROW, TAG_KIND, Tracker

    out = out or sys.stdout
    tracker = Tracker(uri, experiment, create=False)
    if run_ids is None:
        runs = [
            r
            for r in tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}'")
            if r.info.status == "FINISHED"
        ]
    else:
        runs = [_get_run(tracker, r) for r in run_ids]
    unknown = sorted(set(metrics or ()) - set(registry.names()))
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}; accepted: {', '.join(registry.names())}")
    results: dict[str, dict[str, float]] = {}
    for run in runs:
        run_id, have = run.info.run_id, set(run.data.metrics)
        if metrics:
            wanted = list(metrics)
        else:
            wanted = [
                n
                for n in registry.names()
                if n not in have and not any(k.startswith(f"{n}_") for k in have)
            ]
        with_ceiling = _is_human(run) and (
            ceiling
            if ceiling is not None
            else not metrics and not any(k.startswith(CEILING_PREFIX) for k in have)
        )
        if metrics is None and ceiling:
            wanted = []  # --ceiling alone: only the ceiling
        if not wanted and not with_ceiling:
            print(f"mpcil: {run.info.run_name}: nothing to recompute (run {run_id})", file=out)
            continue
        with tempfile.TemporaryDirectory(prefix="mpcil-recompute-") as tmp:
            ctx, extra = _context(tracker, run_id, Path(tmp), ceiling=with_ceiling)
        values = {**registry.compute(ctx, wanted), **extra} if wanted else dict(extra)
        if not values:
            print(
                f"mpcil: {run.info.run_name}: no ceiling (demos=file, or budget.ceiling_laps "
                f"and budget.ceiling_drivers are 0) (run {run_id})",
                file=out,
            )
            continue
        if with_ceiling:
            wanted = [*wanted, "ceiling"]
        results[run_id] = values
        shown = " ".join(f"{k}={v:.4g}" for k, v in values.items())
        verb = "would log" if dry_run else "logged"
        print(f"mpcil: {run.info.run_name}: {verb} {shown} (run {run_id})", file=out)
        if not dry_run:
            opened = tracker.open_run(run_id)
            opened.log_metrics(values)
            opened.set_tags({"mpcil.recomputed": ",".join(wanted)})
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (module docstring).

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        0, or 2 after one ``error:`` line for bad input (no store, an unknown run or metric),
        as in ``python -m mpcil.table`` and ``python -m mpcil.findings``.
    """
    from mpcil.tracking.store import reader_uri

    parser = argparse.ArgumentParser(
        prog="python -m mpcil.recompute",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    parser.add_argument("--experiment", default="mpcil")
    parser.add_argument("--run", action="append", dest="runs", help="a run id (repeatable)")
    parser.add_argument(
        "--metrics", default=None, help="comma-separated metric names to recompute and overwrite"
    )
    parser.add_argument(
        "--ceiling",
        action="store_true",
        help="recompute (overwrite) the Human runs' noise ceiling (ceiling/ metrics)",
    )
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args(argv)
    names = [m for m in (args.metrics or "").split(",") if m] or None
    try:
        uri = reader_uri(args.tracking_uri)  # an existing store: nothing is created
        recompute(
            uri, args.experiment, args.runs, names, args.dry_run, ceiling=args.ceiling or None
        )
    except (ValueError, OSError) as exc:  # TrackingError is a ValueError
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
