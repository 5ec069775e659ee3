"""A recorded or simulated drive: the unit that demonstrations, rollouts and metrics share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpcil.core.model import state_names
from mpcil.core.vehicle import DT

SIGNALS = ("t", "beta", "yaw_rate", "sigma", "d", "phi", "delta", "a_y")


@dataclass
class Trajectory:
    """Equal-length 1-D signals sampled every ``dt`` seconds (SI units, see docs/architecture.md).

    ``delta`` is the road-wheel steering angle; ``a_y`` the lateral acceleration; ``action`` the
    control the driver or policy applied at each step (``delta`` or ``delta_rate``), NaN where
    unknown.
    """

    t: np.ndarray
    beta: np.ndarray
    yaw_rate: np.ndarray
    sigma: np.ndarray
    d: np.ndarray
    phi: np.ndarray
    delta: np.ndarray
    a_y: np.ndarray
    action: np.ndarray | None = None
    dt: float = DT
    lane_width: float = 3.5
    steering_ratio: float = 15.0
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = None
        for name in SIGNALS:
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            setattr(self, name, arr)
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(f"signal {name!r} has {arr.size} samples, expected {n}")
        if self.action is not None:
            self.action = np.asarray(self.action, dtype=float).reshape(-1)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """Length of the lap in seconds (samples x ``dt``)."""
        return len(self) * self.dt

    @property
    def wheel_angle(self) -> np.ndarray:
        """Steering-wheel angle (rad) = steering ratio x road-wheel angle."""
        return self.steering_ratio * self.delta

    @property
    def delta_rate(self) -> np.ndarray:
        """Finite-difference steering rate (rad/s), same length (last value repeated)."""
        rate = np.diff(self.delta) / self.dt
        return np.concatenate([rate, rate[-1:]]) if rate.size else np.zeros(1)

    def states(self, action: str) -> np.ndarray:
        """Canonical state matrix for ``action`` (:func:`mpcil.core.model.state_names`).

        Args:
            action: ``"delta"`` or ``"delta_rate"`` (the latter adds the column delta).

        Returns:
            The states (T, nx), one row per sample.
        """
        return np.stack([getattr(self, n) for n in state_names(action)], axis=1)

    def actions(self, action: str) -> np.ndarray:
        """The demonstrated action for ``action``.

        Args:
            action: ``"delta"`` (the steering angle, rad) or ``"delta_rate"`` (its finite-difference
                rate, rad/s).

        Returns:
            A copy of the action signal (T,).
        """
        return self.delta.copy() if action == "delta" else self.delta_rate

    def slice(self, start: int, stop: int) -> "Trajectory":
        """The samples ``start:stop`` as a new trajectory (same ``dt``, lane width, ratio, meta).

        Args:
            start: first sample index.
            stop: one past the last sample index.

        Returns:
            The sliced :class:`Trajectory`.
        """
        kw = {n: getattr(self, n)[start:stop] for n in SIGNALS}
        act = None if self.action is None else self.action[start:stop]
        return Trajectory(
            **kw,
            action=act,
            dt=self.dt,
            lane_width=self.lane_width,
            steering_ratio=self.steering_ratio,
            meta=dict(self.meta),
        )

    def to_dict(self) -> dict[str, np.ndarray]:
        """The signals as arrays by name (``SIGNALS``, plus ``action`` when recorded).

        Returns:
            ``{name: (T,) array}``; the arrays are the trajectory's own, not copies.
        """
        out = {n: getattr(self, n) for n in SIGNALS}
        if self.action is not None:
            out["action"] = self.action
        return out
