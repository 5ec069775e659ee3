"""A calibrated parameter of a driver family: its bounds and where they come from; the ones
every family shares (its preferred lateral position)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FreeParameter:
    """A calibrated parameter: bounds from the literature (or the paper) and where they come from."""

    name: str
    low: float
    high: float
    log: bool
    source: str


# the free parameters of the preferred lateral position, shared by every driver family
OFFSET_MEAN = FreeParameter(
    "offset_mean", -1.0, 0.0, False, "paper Table 1 human d mean -0.54 m (drivers keep right)"
)
OFFSET_STD = FreeParameter(
    "offset_std",
    0.0,
    0.35,
    False,
    "lap-to-lap spread of preferred lane position; SDLP 0.15-0.30 m (Verster & Roth 2011)",
)
WANDER_STD = FreeParameter(
    "wander_std",
    0.0,
    0.3,
    False,
    "slow lane-position drift, SDLP 0.15-0.30 m (Verster & Roth 2011)",
)
