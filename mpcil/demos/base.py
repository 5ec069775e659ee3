"""``Demonstrations``: the human laps a run learns from, with a content digest (paper sec. 4.1)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpcil.core.track import Track
from mpcil.core.trajectory import SIGNALS, Trajectory


def laps_digest(laps: list[Trajectory]) -> str:
    """sha256 over the lap arrays (every signal, the action, dt), in lap order.

    Equal digests mean bit-identical data; the digest is logged with every run.

    Args:
        laps: the laps, in order (their order changes the digest).

    Returns:
        The hex digest (64 characters).
    """
    h = hashlib.sha256()
    h.update(f"{len(laps)} laps;".encode())
    for lap in laps:
        h.update(f"lap n={len(lap)} dt={lap.dt!r} ratio={lap.steering_ratio!r};".encode())
        for name in SIGNALS:
            h.update(name.encode())
            h.update(np.ascontiguousarray(getattr(lap, name), dtype="<f8").tobytes())
        if lap.action is not None:
            h.update(b"action")
            h.update(np.ascontiguousarray(lap.action, dtype="<f8").tobytes())
    return h.hexdigest()


@dataclass
class Demonstrations:
    """Human laps on one track (docs/architecture.md, "Demonstrations").

    Args:
        laps: one :class:`Trajectory` per lap, sampled at 10 Hz.
        track: the road they were driven on.
        digest: sha256 of the lap arrays (:func:`laps_digest`); computed when left empty.
        source: where they come from, e.g. ``"synthetic:pacejka:seed0"`` or ``"file:laps.csv"``.
        meta: provenance (generator config, file path, ...).
    """

    laps: list[Trajectory]
    track: Track
    digest: str = ""
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.laps = list(self.laps)
        if not self.laps:
            raise ValueError("Demonstrations need at least one lap")
        for i, lap in enumerate(self.laps):
            if not isinstance(lap, Trajectory):
                raise ValueError(f"lap {i} is a {type(lap).__name__}; expected Trajectory")
        if not self.digest:
            self.digest = laps_digest(self.laps)

    def __len__(self) -> int:
        return len(self.laps)

    @property
    def n_samples(self) -> int:
        """Total samples over the laps (each lap's length summed; logged by :meth:`describe`)."""
        return sum(len(lap) for lap in self.laps)

    def verify(self) -> bool:
        """True if ``digest`` matches the data.

        Returns:
            Whether :func:`laps_digest` of the laps equals the stored ``digest`` (False: the
            arrays were changed since it was taken).
        """
        return laps_digest(self.laps) == self.digest

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary (logged with every run).

        Returns:
            The source, digest, lap and sample counts, sampling step (s), each lap's duration
            (s) and the provenance.
        """
        return {
            "source": self.source,
            "digest": self.digest,
            "n_laps": len(self.laps),
            "n_samples": self.n_samples,
            "dt": self.laps[0].dt,
            "duration_s": [round(lap.duration, 3) for lap in self.laps],
        }

    def __repr__(self) -> str:
        return (
            f"Demonstrations({len(self.laps)} laps, {self.n_samples} samples, "
            f"source={self.source!r}, digest={self.digest[:12]})"
        )
