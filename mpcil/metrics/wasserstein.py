"""``cl_w1``: a distributional human-likeness score of the closed loop (paper sec. 4.4's CL,
made a distance between distributions; docs/metrics.md).

At each sigma station of the road the human laps put a distribution of lateral positions d;
the rollouts put theirs. ``cl_w1`` is the mean over the stations of the 1-D Wasserstein
distance (m) between the two, ``scipy.stats.wasserstein_distance``. Stations are **bins** of
``BIN_WIDTH_M`` (5 m, the human model's bin width) over the human laps' sigma range; every
finite sample of a lap falls in one bin, so a lap that slows down or turns back is still
judged where it is. Bins the rollouts never reach (a lap that stops early) are left out of
the mean: ``off_road`` and the lap's progress speak for those. Lower is better; 0 = the same
distribution of d at every station.

Known answers (``tests/test_ceiling.py``): the human laps themselves score 0; laps shifted by
``c`` score ``c``; a car on the human laps' per-bin mean scores the mean absolute deviation of
the laps about that mean, on their per-bin median the mean absolute deviation about the
median, which is less than a typical human lap scores (docs/metrics.md, "The noise ceiling").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import wasserstein_distance

from mpcil.metrics.context import MetricContext
from mpcil.metrics.registry import register

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory

__all__ = ["BIN_WIDTH_M", "station_edges", "station_w1", "cl_w1"]

BIN_WIDTH_M = 5.0
"""Width (m) of the sigma bins that are ``cl_w1``'s stations (the human model's bin width)."""


def _finite(trajs: Sequence[Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    sigma = np.concatenate([np.asarray(t.sigma, dtype=float).reshape(-1) for t in trajs])
    d = np.concatenate([np.asarray(t.d, dtype=float).reshape(-1) for t in trajs])
    ok = np.isfinite(sigma) & np.isfinite(d)
    return sigma[ok], d[ok]


def station_edges(laps: Sequence[Trajectory], bin_width: float = BIN_WIDTH_M) -> np.ndarray:
    """Bin edges (m) over the human laps' sigma range, ``ceil(range / bin_width)`` equal bins.

    Args:
        laps: the human laps (objects with ``sigma`` and ``d`` arrays).
        bin_width: the largest bin width (m), > 0.

    Returns:
        The increasing edges.

    Raises:
        ValueError: laps without a finite sample, or a bad bin width.
    """
    if not bin_width > 0:
        raise ValueError(f"bin_width must be > 0 m, got {bin_width}")
    sigma, _ = _finite(laps)
    if sigma.size == 0:
        raise ValueError("the human laps have no finite (sigma, d) sample")
    lo, hi = float(sigma.min()), float(sigma.max())
    n = max(1, int(np.ceil((hi - lo) / bin_width)))
    return np.linspace(lo, hi, n + 1) if hi > lo else np.array([lo, lo + bin_width])


def _bins(sigma: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin index of each sigma (-1 outside the edges; the last edge belongs to the last bin)."""
    idx = np.searchsorted(edges, sigma, side="right") - 1
    idx[sigma == edges[-1]] = edges.size - 2
    idx[(sigma < edges[0]) | (sigma > edges[-1])] = -1
    return idx


def station_w1(
    trajs: Sequence[Trajectory], laps: Sequence[Trajectory], bin_width: float = BIN_WIDTH_M
) -> float:
    """Mean over sigma bins of W1(d of ``trajs`` in the bin, d of ``laps`` in the bin), in m.

    Args:
        trajs: the judged laps (one or more, pooled per bin).
        laps: the human laps; they define the bins.
        bin_width: the bin width (m).

    Returns:
        The mean over the bins that both have samples in; NaN if there is none (no finite
        sample of ``trajs`` inside the human laps' sigma range).
    """
    edges = station_edges(laps, bin_width)
    h_sigma, h_d = _finite(laps)
    r_sigma, r_d = _finite(trajs)
    h_bin, r_bin = _bins(h_sigma, edges), _bins(r_sigma, edges)
    h_order, r_order = np.argsort(h_bin, kind="stable"), np.argsort(r_bin, kind="stable")
    n = edges.size - 1
    h_cut = np.searchsorted(h_bin[h_order], np.arange(n + 1))
    r_cut = np.searchsorted(r_bin[r_order], np.arange(n + 1))
    h_sorted, r_sorted = h_d[h_order], r_d[r_order]
    dists = [
        wasserstein_distance(r_sorted[r_cut[b] : r_cut[b + 1]], h_sorted[h_cut[b] : h_cut[b + 1]])
        for b in range(n)
        if r_cut[b + 1] > r_cut[b] and h_cut[b + 1] > h_cut[b]
    ]
    return float(np.mean(dists)) if dists else float("nan")


@register("cl_w1")
def cl_w1(ctx: MetricContext) -> float:
    """Closed-loop W1: mean over 5 m sigma bins of the Wasserstein distance of d to the human's (m).

    Args:
        ctx: the rollouts and demonstrations (:class:`MetricContext`).

    Returns:
        :func:`station_w1` of the rollouts against the demonstrations' laps (m; lower is
        better; NaN when no rollout sample lies on the human laps' road).
    """
    return station_w1(ctx.rollouts, ctx.demos.laps)
