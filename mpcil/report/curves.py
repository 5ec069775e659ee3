"""Learning-curve figures (docs/algorithms.md "Training to convergence"): one run's train and
validation loss per epoch of each stage and, for an MPC policy, the learned MPC parameters theta
per epoch (the run's ``learning_curves.png``, logged by :mod:`mpcil.experiment.pipeline`), and
several runs' curves in one figure (:mod:`mpcil.curves`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["LOSS", "CurveSet", "plot_learning_curves", "plot_runs", "stage_names"]

LOSS = ("train_loss", "val_loss")
"""The per-epoch loss keys of a stage (``<stage>/train_loss``, ``<stage>/val_loss``)."""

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


def plot_runs(runs: Sequence[CurveSet], title: str = "") -> Figure:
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
