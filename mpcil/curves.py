"""``python -m mpcil.curves``: the learning curves of several stored runs in one figure, and
their per-epoch table (the epoch study of docs/algorithms.md "Training to convergence").

    python -m mpcil.curves --row ROW [--where PARAM=VALUE ...] [--label PARAM ...] [--output PNG]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcil.report.curves import LOSS, CurveSet, plot_runs, stage_names

if TYPE_CHECKING:
    from mpcil.table import RunRecord
    from mpcil.tracking.runs import Tracker

__all__ = ["build_parser", "main", "summary_rows"]


# --------------------------------------------------------------------------- stored runs
def _history(tracker: Tracker, run: RunRecord) -> dict[str, list[float]]:
    """The per-epoch ``train/<stage>/{train,val}_loss`` curves of a stored run."""
    found: list[tuple[int, str, list[float]]] = []
    for key in sorted(run.metrics):
        if not key.startswith("train/"):
            continue
        name = key[len("train/") :]
        if name.partition("/")[2] not in LOSS:
            continue
        points = sorted(
            tracker.client.get_metric_history(run.run_id, key),
            key=lambda p: (p.step, p.timestamp),
        )
        if points:
            first = min(p.timestamp for p in points)
            found.append((first, name, [p.value for p in points]))
    return {name: values for _, name, values in sorted(found)}  # stages in training order


def _theta(tracker: Any, run_id: str) -> list[Mapping[str, Any]]:
    with tempfile.TemporaryDirectory(prefix="mpcil-") as tmp:
        try:
            path = tracker.client.download_artifacts(run_id, "training.json", tmp)
        except Exception:  # noqa: BLE001 - a run without the artifact has no theta curve
            return []
        return list(json.loads(Path(path).read_text()).get("theta") or [])


def _natural(text: str) -> list[Any]:
    """Sort key that orders ``ol_epochs=25`` before ``ol_epochs=100``."""
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", text)]


def _label(params: Mapping[str, str], keys: Sequence[str]) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={params.get(k, '?')}" for k in keys) or "run"


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m mpcil.curves`` (docs/algorithms.md).

    Returns:
        The argument parser.
    """
    p = argparse.ArgumentParser(
        prog="python -m mpcil.curves",
        description="Learning curves (train and validation loss, theta per epoch) of stored runs.",
    )
    p.add_argument("--experiment", default="mpcil", help="MLflow experiment (default: mpcil)")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    p.add_argument("--row", required=True, help="the row (run name) whose runs are drawn")
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="keep runs whose param matches, e.g. --where budget.ol_epochs=100 (repeatable)",
    )
    p.add_argument(
        "--label",
        nargs="+",
        default=["seed"],
        help="params that name a run in the legend (default: seed)",
    )
    p.add_argument("--title", default="", help="the figure's title")
    p.add_argument("--output", default=None, metavar="PATH", help="the figure (png/pdf/svg)")
    p.add_argument(
        "--metrics",
        nargs="*",
        default=None,
        metavar="METRIC",
        help="print a Markdown table of the runs' curves (lowest validation loss and its epoch, "
        "last validation and train loss per stage) and these run metrics",
    )
    return p


def summary_rows(runs: Sequence[CurveSet]) -> list[dict[str, Any]]:
    """Per run and stage: epochs, the lowest validation loss and its epoch (1-based), the
    last validation and training loss.

    Args:
        runs: the runs' curves.

    Returns:
        One dict per (run, stage).
    """
    out = []
    for label, history, _ in runs:
        for stage in stage_names(history):
            val = np.asarray(history.get(f"{stage}/val_loss", []), dtype=float)
            train = np.asarray(history.get(f"{stage}/train_loss", []), dtype=float)
            finite = np.isfinite(val).any()
            out.append(
                {
                    "run": label,
                    "stage": stage,
                    "epochs": int(val.size),
                    "best_epoch": int(np.nanargmin(val)) + 1 if finite else 0,
                    "val_min": float(np.nanmin(val)) if finite else float("nan"),
                    "val_last": float(val[-1]) if val.size else float("nan"),
                    "train_last": float(train[-1]) if train.size else float("nan"),
                }
            )
    return out


def _table(rows: Sequence[Mapping[str, Any]], metrics: Mapping[str, Mapping[str, float]]) -> str:
    names = sorted({k for m in metrics.values() for k in m})
    head = ["run", "stage", "epochs", "best epoch", "val min", "val last", "train last", *names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        extra = [f"{metrics.get(r['run'], {}).get(n, float('nan')):.3g}" for n in names]
        cells = [r["run"], r["stage"], str(r["epochs"]), str(r["best_epoch"])]
        cells += [f"{r[k]:.4g}" for k in ("val_min", "val_last", "train_last")]
        lines.append("| " + " | ".join(cells + extra) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """One figure of the learning curves of a row's stored runs (the newest FINISHED run per
    label), and their summary table.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status: 0, or 2 with one ``error:`` line.
    """
    from mpcil.table import collect, parse_where
    from mpcil.tracking import TrackingError, quiet_run_urls
    from mpcil.tracking.store import open_store

    args = build_parser().parse_args(argv)
    quiet_run_urls()
    try:
        tracker = open_store(args.tracking_uri, args.experiment)
        records = collect(tracker, {**parse_where(args.where), "row": args.row})
        newest: dict[str, Any] = {}
        for rec in sorted(records, key=lambda r: r.start_time):
            newest[_label(rec.params, args.label)] = rec
        if args.output is None and args.metrics is None:
            raise ValueError("nothing to do; accepted: --output PATH (a figure), --metrics [...]")
        runs: list[CurveSet] = []
        values: dict[str, dict[str, float]] = {}
        for label, rec in sorted(newest.items(), key=lambda kv: _natural(kv[0])):
            history = _history(tracker, rec)
            if not history:
                continue
            runs.append((label, history, _theta(tracker, rec.run_id)))
            values[label] = {m: rec.metrics.get(m, float("nan")) for m in args.metrics or ()}
        if not runs:
            raise ValueError(f"no run of row {args.row} has learning curves (train/<stage>/*)")
    except (ValueError, TrackingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.metrics is not None:
        sys.stdout.write(_table(summary_rows(runs), values))
    if args.output is not None:
        fig = plot_runs(runs, args.title or args.row)
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
        print(f"figure written to {out} ({len(runs)} runs)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
