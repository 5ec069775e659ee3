"""Demonstrations: the human laps a run learns from (paper sec. 4.1; docs/demos.md).

from mpcil.demos import load_demos
demos = load_demos("synthetic")                 # calibrated driver on the pacejka plant
demos = load_demos("file", path="my_laps.csv")  # a user's own laps
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mpcil.core.track import Track
from mpcil.demos.base import Demonstrations, laps_digest
from mpcil.demos.sources import FileDemos, SyntheticDemos

KINDS = ("synthetic", "file")


def load_demos(
    kind: str = "synthetic",
    track: Track | None = None,
    *,
    path: str | Path | None = None,
    plant: str = "pacejka",
    n_laps: int = 10,
    seed: int = 0,
    params: Any = None,
    plant_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    cache: bool = True,
    calibration: str | None = None,
) -> Demonstrations:
    """The demonstrations of group ``demos``: ``"synthetic"`` (generated once, then cached) or
    ``"file"`` (``path`` to a CSV/Parquet file, docs/demos.md). ``track`` defaults to
    ``Track.paper()``."""
    track = track if track is not None else Track.paper()
    if kind == "synthetic":
        if path is not None:
            raise ValueError("demos kind 'synthetic' takes no path; use kind='file' for a file")
        from mpcil.demos.synthetic import generate

        return generate(
            track,
            plant,
            n_laps=n_laps,
            seed=seed,
            params=params,
            progress=progress,
            plant_kwargs=plant_kwargs,
            cache=cache,
            calibration=calibration,
        )
    if kind == "file":
        if path is None:
            raise ValueError("demos kind 'file' needs path= to a .csv or .parquet file")
        from mpcil.demos.file import read_demos_file

        return read_demos_file(path, track)
    raise ValueError(f"unknown demos kind {kind!r}; accepted: {', '.join(KINDS)}")


__all__ = ["KINDS", "Demonstrations", "FileDemos", "SyntheticDemos", "laps_digest", "load_demos"]
