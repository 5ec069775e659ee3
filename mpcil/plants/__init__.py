"""Black-box plants (group ``plant``): ``bicycle`` (= f), ``pacejka`` (default), ``commonroad``."""

from __future__ import annotations

from typing import Any, Callable

from mpcil.core.track import Track
from mpcil.plants.base import OBS_NAMES, Plant
from mpcil.plants.bicycle import BicyclePlant


def __getattr__(name: str) -> Any:
    """``mpcil.plants.PacejkaPlant`` (imported on first use: it builds CasADi functions)."""
    if name == "PacejkaPlant":
        from mpcil.plants.pacejka import PacejkaPlant

        return PacejkaPlant
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _lazy(module: str, cls: str) -> Callable[..., Plant]:
    def make(track: Track, **kwargs: Any) -> Plant:
        import importlib

        return getattr(importlib.import_module(module), cls)(track, **kwargs)

    return make


PLANTS: dict[str, Callable[..., Plant]] = {
    "bicycle": BicyclePlant,
    "pacejka": _lazy("mpcil.plants.pacejka", "PacejkaPlant"),
    "commonroad": _lazy("mpcil.plants.commonroad", "CommonRoadPlant"),
}


def make_plant(name: str, track: Track, **kwargs: Any) -> Plant:
    """Build the plant ``name`` on ``track``.

    Args:
        name: ``bicycle``, ``pacejka`` or ``commonroad`` (:data:`PLANTS`).
        track: the road.
        **kwargs: the plant's parameters (its config node).

    Returns:
        The plant.

    Raises:
        ValueError: an unknown name (the message lists the accepted ones).
    """
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; accepted: {', '.join(sorted(PLANTS))}")
    return PLANTS[name](track, **kwargs)


__all__ = ["OBS_NAMES", "PLANTS", "Plant", "BicyclePlant", "PacejkaPlant", "make_plant"]
