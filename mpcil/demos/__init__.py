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
    ``Track.paper()``.

    Args:
        kind: ``synthetic`` or ``file`` (:data:`KINDS`).
        track: the road the laps are (or were) driven on.
        path: the demonstrations file (``file`` only).
        plant: the simulator the synthetic driver steers (``synthetic`` only, as are the
            arguments below).
        n_laps: laps to drive.
        seed: seed of the driver's random draws.
        params: the driver's parameters, or None for those calibrated on ``plant``.
        plant_kwargs: the plant's parameters (e.g. its speed ``v_x`` in m/s).
        progress: show a progress bar while the laps are driven.
        cache: read and write the on-disk cache (:mod:`mpcil.demos.cache`).
        calibration: a calibration entry key, or None for the one made on this plant.

    Returns:
        The laps with their digest and provenance.

    Raises:
        ValueError: an unknown ``kind``, or a ``path`` given to ``synthetic`` or missing for
            ``file``.
        DemosFileError: the file cannot be used (:func:`mpcil.demos.file.read_demos_file`).
    """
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
