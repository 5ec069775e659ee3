"""The black-box simulator interface (paper sec. 3.4: ``s_{t+1} = F(s_t, a_t)``).

Plants are stepped forward only, in batches, with numpy; learning never differentiates them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from mpcil.core.model import check_action
from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X

OBS_NAMES = ("beta", "yaw_rate", "sigma", "d", "phi", "delta")


class Plant(ABC):
    """A simulator F of the car on ``track`` at constant speed ``v_x`` (paper sec. 3.4: the black
    box, stepped forward only).

    The internal state is plant-specific; :meth:`observe` maps it to the canonical observation
    ``(beta, yaw_rate, sigma, d, phi, delta_cmd)`` where ``delta_cmd`` is the commanded road-wheel
    angle (what the driver or policy controls).

    Args:
        track: the road.
        v_x: longitudinal speed (m/s; paper sec. 4.2: 50 km/h).
    """

    name: str = "plant"
    state_names: tuple[str, ...] = OBS_NAMES

    def __init__(self, track: Track, v_x: float = V_X) -> None:
        self.track = track
        self.v_x = float(v_x)

    @property
    def steering_ratio(self) -> float:
        """Steering-wheel angle per road-wheel angle (the SRR metric's wheel angle, paper sec. 4.4)."""
        return 15.0

    @abstractmethod
    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        """The internal state that starts from the given observations.

        Args:
            s0: observations (B, 6) (see ``OBS_NAMES``).

        Returns:
            The internal state (B, n).
        """

    @abstractmethod
    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        """Advance ``dt`` seconds: ``s_{t+1} = F(s_t, a_t)``.

        Args:
            state: internal states (B, n).
            u: controls (B,): ``action="delta"``: the commanded road-wheel angle held over the
                step; ``"delta_rate"``: the command ramps at rate ``u``.
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, n).
        """

    def stepper(
        self, action: str, batch: int, dt: float = DT
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """:meth:`step` for one action, batch size and ``dt``, as a rollout's loop calls it
        every step: ``stepper(action, B)(state, u)`` equals ``step(state, u, action)``. A plant
        may check and prepare what does not change from step to step once (the base class
        calls :meth:`step`).

        Args:
            action: ``"delta"`` or ``"delta_rate"``.
            batch: samples per call.
            dt: step length (s).

        Returns:
            ``(state (B, n), u (B,)) -> next state (B, n)``.
        """
        action, dt = self._check_action(action), self._check_dt(dt)
        step = self.step
        return lambda state, u: step(state, u, action, dt)

    @abstractmethod
    def observe(self, state: np.ndarray) -> np.ndarray:
        """The canonical observation of internal states.

        Args:
            state: internal states (B, n).

        Returns:
            ``(beta, yaw_rate, sigma, d, phi, delta_cmd)`` (B, 6).
        """

    @abstractmethod
    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        """Lateral acceleration from the plant's own dynamics (the jerk metric's input, sec. 4.4).

        Args:
            state: internal states (B, n).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """

    def wheel_angle(self, state: np.ndarray) -> np.ndarray:
        """Actual road-wheel angle (equal to the command unless the plant has a servo).

        Args:
            state: internal states (B, n).

        Returns:
            The angle (B,) in rad.
        """
        return self.observe(state)[:, 5]

    def describe(self) -> dict:
        """The plant's name and parameters, for the run's record.

        Returns:
            A flat mapping of plain values.
        """
        return {"name": self.name, "v_x": self.v_x}

    @staticmethod
    def _as_batch(x: np.ndarray, n: int, what: str) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[1] != n:
            raise ValueError(f"{what} must have {n} columns, got shape {x.shape}")
        return x

    @staticmethod
    def _check_action(action: str) -> str:
        return check_action(action)

    @staticmethod
    def _as_controls(u: np.ndarray, batch: int) -> np.ndarray:
        """``u`` as a finite (B,) array, one control per sample."""
        u = np.asarray(u, dtype=float)
        if u.size != batch:
            raise ValueError(f"u must hold one value per sample ({batch}), got shape {u.shape}")
        u = u.reshape(batch)
        if not np.all(np.isfinite(u)):
            raise ValueError("u contains non-finite values")
        return u

    @staticmethod
    def _check_dt(dt: float) -> float:
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        return dt
