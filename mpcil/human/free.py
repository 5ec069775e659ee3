"""A calibrated parameter of a driver family: its bounds and where they come from."""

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
