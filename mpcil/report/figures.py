"""The lateral-deviation figures: d over sigma against the human band (a run's plot and the
paper's Figure 3, one panel per row).

The band is the human model the CL likelihood uses (:class:`mpcil.metrics.HumanLateralModel`,
a Gaussian process of the 10 laps' d over sigma): its mean +- 2 std. Rendered with the Agg
backend, so it works without a display.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["HumanBand", "human_band", "plot_lateral_deviation", "plot_rows"]

BAND_LABEL = "human mean $\\pm$ 2 std"
"""Legend label of the human band (the ``fill_between`` of every panel)."""


@dataclass(frozen=True)
class HumanBand:
    """Human d(sigma): mean and lap-to-lap std on a sigma grid (m)."""

    sigma: np.ndarray
    mean: np.ndarray
    std: np.ndarray

    def to_columns(self) -> dict[str, np.ndarray]:
        """The band as columns (``human_band.csv``, logged with a run).

        Returns:
            ``{"sigma", "mean", "std"}`` arrays (m).
        """
        return {"sigma": self.sigma, "mean": self.mean, "std": self.std}

    @classmethod
    def from_columns(cls, cols: Mapping[str, np.ndarray] | pd.DataFrame) -> "HumanBand":
        """The band read back from its columns.

        Args:
            cols: a mapping or DataFrame with ``sigma``, ``mean`` and ``std``.

        Returns:
            The :class:`HumanBand`.
        """
        return cls(*(np.asarray(cols[k], dtype=float) for k in ("sigma", "mean", "std")))


def human_band(model, step: float = 1.0) -> HumanBand:
    """Sample a fitted ``HumanLateralModel`` every ``step`` metres over its sigma range (the
    human band of paper Fig. 3).

    Args:
        model: the fitted human lateral model (``sigma_range``, ``mean``, ``var``).
        step: grid step (m).

    Returns:
        The band: its mean and lap-to-lap std of d on the grid.
    """
    lo, hi = model.sigma_range
    sigma = np.arange(lo, hi + 0.5 * step, step)
    return HumanBand(sigma, model.mean(sigma), np.sqrt(model.var(sigma)))


def plot_lateral_deviation(
    band: HumanBand,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    lane_width: float | None = None,
    title: str = "",
    d_limit: float | None = None,
):
    """Figure of d over sigma for each curve against the human mean +- 2 std.

    Args:
        band: the human band.
        curves: ``label -> (sigma, d)`` (m).
        lane_width: draws the lane edges (m), or None.
        title: the axes' title.
        d_limit: clips the y axis (m); default: the lane edges plus a margin, so a policy that
            leaves the road does not flatten the band.

    Returns:
        The matplotlib Figure.
    """
    fig, ax = plt.subplots(figsize=(9.0, 3.6), dpi=120)
    _draw_band(ax, band, lane_width)
    for label, (sigma, d) in curves.items():
        ax.plot(np.asarray(sigma, dtype=float), np.asarray(d, dtype=float), lw=1.1, label=label)
    limit = d_limit if d_limit is not None else (lane_width / 2 + 0.75 if lane_width else None)
    if limit:
        ax.set_ylim(-limit, limit)
    ax.set_xlabel("arc length $\\sigma$ (m)")
    ax.set_ylabel("lateral deviation $d$ (m)")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _draw_band(ax, band: HumanBand, lane_width: float | None) -> None:
    """The human mean +- 2 std (grey), its mean and the lane edges on ``ax``."""
    ax.fill_between(
        band.sigma,
        band.mean - 2 * band.std,
        band.mean + 2 * band.std,
        color="0.80",
        label=BAND_LABEL,
    )
    ax.plot(band.sigma, band.mean, color="0.35", lw=1.0, label="human mean")
    if lane_width:
        for edge in (-lane_width / 2, lane_width / 2):
            ax.axhline(edge, color="k", lw=0.8, ls="--")


def plot_rows(
    band: HumanBand,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    lane_width: float | None = None,
    title: str = "",
    d_limit: float | None = None,
):
    """Figure 3: one panel per row, stacked, each row's d over sigma against the human band.

    The panels share both axes (sigma on x, d on y), so rows whose curves would hide each other
    on one plot are compared panel to panel; each holds the human mean +- 2 std, the human mean,
    the lane edges and one row's curve, labelled with the row (the panel's title and the
    curve's label); the top panel's legend names the band.

    Args:
        band: the human model's d(sigma) (mean, std).
        curves: ``label -> (sigma, d)``, one panel each, top to bottom in this order.
        lane_width: the lane's width (m): dashed edges and the default y range.
        title: the figure's title.
        d_limit: clips the y axis at +- this (default: the lane edges plus a margin, so a row
            that leaves the road does not flatten the band).

    Returns:
        A matplotlib Figure with one Axes per curve.
    """
    if not curves:
        raise ValueError("plot_rows needs at least one curve")
    n = len(curves)
    fig, axes = plt.subplots(
        n, 1, figsize=(9.0, 1.3 + 1.9 * n), dpi=120, sharex=True, sharey=True, squeeze=False
    )
    limit = d_limit if d_limit is not None else (lane_width / 2 + 0.75 if lane_width else None)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (ax, (label, (sigma, d))) in enumerate(zip(axes[:, 0], curves.items())):
        _draw_band(ax, band, lane_width)
        ax.plot(
            np.asarray(sigma, dtype=float),
            np.asarray(d, dtype=float),
            lw=1.1,
            color=colors[i % len(colors)],
            label=label,
        )
        ax.set_title(label, loc="left", fontsize=9)
        ax.set_ylabel("$d$ (m)")
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[0, 0].legend(handles[:2], labels[:2], loc="upper right", fontsize=7, ncol=2)
    if limit:
        axes[0, 0].set_ylim(-limit, limit)
    axes[-1, 0].set_xlabel("arc length $\\sigma$ (m)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_roads(tracks: Mapping[str, object], step: float = 1.0):
    """The roads from above and their curvature over sigma (docs/track.md).

    Args:
        tracks: label -> :class:`mpcil.core.track.Track`.
        step: sampling of the centrelines (m).

    Returns:
        A matplotlib Figure: left the centrelines in the plane (equal axes, start at the
        origin heading along +x), right ``kappa(sigma)`` in 1/m.
    """
    fig, (top, right) = plt.subplots(1, 2, figsize=(11.0, 3.8), dpi=120)
    for label, track in tracks.items():
        sigma = np.arange(0.0, track.length + step, step)  # type: ignore[attr-defined]
        x, y = track.to_cartesian(sigma, 0.0)  # type: ignore[attr-defined]
        (line,) = top.plot(x, y, lw=1.2, label=label)
        top.plot(x[0], y[0], "o", color=line.get_color(), ms=3)
        right.plot(sigma, 1e3 * track.kappa(sigma), lw=1.0, label=label)  # type: ignore[attr-defined]
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("centrelines (start: dot)")
    right.set_xlabel(r"$\sigma$ (m)")
    right.set_ylabel(r"$\kappa$ (1/km)")
    right.axhline(0.0, color="0.6", lw=0.6)
    right.set_title("curvature")
    top.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig
