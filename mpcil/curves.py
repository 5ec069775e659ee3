"""Training curves: from Lightning into an MLflow run, and as learning-curve figures.

- :class:`CurveLogger` writes every stage's per-epoch values into the run (kept apart from
  :mod:`mpcil.tracking`: Lightning is slow to import);
- :func:`plot_learning_curves` draws one run's train and validation loss per epoch of each
  stage and, for an MPC policy, the learned MPC parameters theta per epoch (the run's
  ``learning_curves.png``, logged by :mod:`mpcil.pipeline`);
- ``python -m mpcil.curves`` draws the curves of several stored runs in one figure (the
  epoch study's figures in docs/algorithms.md "Training to convergence").
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch.loggers as pl_loggers
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpcil.tracking import TrackedRun

__all__ = [
    "CurveLogger",
    "CurveSet",
    "main",
    "plot_learning_curves",
    "plot_runs",
    "stage_names",
    "summary_rows",
]

LOSS = ("train_loss", "val_loss")
"""The per-epoch loss keys of a stage (``<stage>/train_loss``, ``<stage>/val_loss``)."""


class CurveLogger(pl_loggers.Logger):
    """A Lightning logger that writes training curves to a :class:`TrackedRun`.

    Used instead of Lightning's ``MLFlowLogger``, which builds its own client (on a file store
    unless told otherwise) and does not retry on a locked SQLite database. Epoch-level values
    (Lightning adds the ``epoch`` key to them) are logged with the epoch as the MLflow step, so
    curves have per-epoch steps; ``mpcil.algos`` prefixes the keys with the stage name
    (``sl/train_loss``), so stages do not overwrite each other, and this logger prefixes them
    with ``prefix`` (``train/sl/train_loss``), so that curves sit apart from Table 1's metrics.
    """

    def __init__(self, run: TrackedRun, prefix: str = "train/") -> None:
        super().__init__()
        self.run = run
        self.prefix = prefix

    @property
    def name(self) -> str:
        return "mpcil"

    @property
    def version(self) -> str:
        return self.run.run_id

    def log_hyperparams(self, params: Any, *args: Any, **kwargs: Any) -> None:
        """Hyper-parameters are logged by the pipeline as run params; nothing to do here."""

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        epoch = metrics.get("epoch")
        step = int(epoch) if epoch is not None else int(step or 0)
        clean = {f"{self.prefix}{k}": float(v) for k, v in metrics.items() if k != "epoch"}
        if clean:
            self.run.log_metrics(clean, step=step)


# --------------------------------------------------------------------------- figures
CurveSet = tuple[str, Mapping[str, Sequence[float]], Sequence[Mapping[str, Any]]]
"""One run's curves: ``(label, history, theta)`` with ``history`` as :func:`mpcil.algos.fit`
returns it (``{"sl/train_loss": [per epoch], ...}``) and ``theta`` its per-stage records."""


def stage_names(history: Mapping[str, Sequence[float]]) -> list[str]:
    """The stages that have a loss curve in ``history``, in the order they first appear.

    Args:
        history: ``{"<stage>/<key>": per-epoch values}``.

    Returns:
        The stage names.
    """
    out: list[str] = []
    for key in history:
        stage, _, rest = key.partition("/")
        if rest in LOSS and stage not in out:
            out.append(stage)
    return out


def _learned(theta: Sequence[Mapping[str, Any]]) -> dict[str, Mapping[str, Any]]:
    return {str(r["stage"]): r for r in theta if r.get("learned") and r.get("values")}


def plot_runs(runs: Sequence[CurveSet], title: str = "") -> Any:
    """Learning curves of several runs: per stage, train (dashed) and validation (solid) loss
    per epoch (log scale, the lowest validation epoch marked), and below, where a stage learned
    the MPC parameters, theta per epoch (epoch 0: the stage's start).

    Args:
        runs: the runs' curves (a colour each).
        title: the figure's title.

    Returns:
        The matplotlib figure.
    """
    stages: list[str] = []
    for _, history, _ in runs:
        stages += [s for s in stage_names(history) if s not in stages]
    with_theta = [s for s in stages if any(s in _learned(th) for _, _, th in runs)]
    cols = max(1, len(stages))
    rows = 2 if with_theta else 1
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), dpi=80, squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, stage in enumerate(stages):
        ax = axes[0][j]
        for i, (label, history, _) in enumerate(runs):
            c = colours[i % len(colours)]
            train = np.asarray(history.get(f"{stage}/train_loss", []), dtype=float)
            val = np.asarray(history.get(f"{stage}/val_loss", []), dtype=float)
            if train.size:
                ax.plot(np.arange(1, train.size + 1), train, "--", color=c, lw=1)
            if val.size:
                ax.plot(np.arange(1, val.size + 1), val, "-", color=c, lw=1.4, label=label)
                if np.isfinite(val).any():
                    best = int(np.nanargmin(val))
                    ax.plot(best + 1, val[best], "o", color=c, ms=4)
        ax.set_yscale("log")
        ax.set_title(f"{stage}: train (dashed), validation (solid)", fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss")
        ax.grid(alpha=0.3)
        if j == 0 and any(label for label, _, _ in runs):
            ax.legend(fontsize=7)
        if rows == 2:
            tax = axes[1][j]
            if stage not in with_theta:
                tax.axis("off")
                continue
            for i, (_, _, theta) in enumerate(runs):
                rec = _learned(theta).get(stage)
                if rec is None:
                    continue
                values = np.asarray(rec["values"], dtype=float)
                names = list(rec.get("names") or [])
                styles = ("-", "--", ":", "-.")
                for k in range(values.shape[1]):
                    name = names[k] if k < len(names) else f"theta_{k}"
                    tax.plot(
                        np.arange(values.shape[0]),
                        values[:, k],
                        styles[k % len(styles)],
                        color=colours[i % len(colours)],
                        lw=1,
                        label=name if i == 0 else None,
                    )
            tax.set_title(f"{stage}: learned MPC parameters theta", fontsize=9)
            tax.set_xlabel("epoch")
            tax.grid(alpha=0.3)
            tax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    # fixed margins: tight_layout would cost as much again as drawing (a figure per run)
    width, height = 4.6 * cols, 3.4 * rows  # inches
    fig.subplots_adjust(
        left=0.85 / width,
        right=1 - 0.15 / width,
        bottom=0.5 / height,
        top=1 - 0.55 / height,
        wspace=0.35,
        hspace=0.45,
    )
    return fig


def plot_learning_curves(training: Mapping[str, Any], title: str = "") -> Any:
    """One run's learning curves (:func:`plot_runs` of its training record).

    Args:
        training: what :func:`mpcil.algos.fit` returned (``history``, ``theta``).
        title: the figure's title.

    Returns:
        The matplotlib figure.
    """
    run: CurveSet = ("", training.get("history") or {}, training.get("theta") or [])
    return plot_runs([run], title)


# --------------------------------------------------------------------------- stored runs
def _history(tracker: Any, run: Any) -> dict[str, list[float]]:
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
    """``python -m mpcil.curves``: one figure of the learning curves of a row's stored runs
    (the newest FINISHED run per label). Exit 0, or 2 with one ``error:`` line."""
    from mpcil.store import open_store
    from mpcil.table import collect, parse_where
    from mpcil.tracking import TrackingError, quiet_run_urls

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
        plt.close(fig)
        print(f"figure written to {out} ({len(runs)} runs)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
