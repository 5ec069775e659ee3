"""``plant=bicycle``: the MPC model f itself as the simulator (no model mismatch; for tests)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mpcil.core.model import MPCModel
from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X, VehicleParams
from mpcil.plants.base import Plant


class BicyclePlant(Plant):
    """``plant=bicycle``: steps exactly the RK4 of :class:`mpcil.core.model.MPCModel` (F = f, no
    mismatch, for tests); state = observation.

    Args:
        track: the road.
        v_x: longitudinal speed (m/s).
        params: the car (:class:`mpcil.core.vehicle.VehicleParams`, a mapping of some fields, or None
            for the MPC model's nominal car).
        **overrides: single fields of ``params``.
    """

    name = "bicycle"

    cheap_to_build = True  # built in the config check (its CasADi functions come on first use)
    config_schema = VehicleParams
    """The keyword arguments ``**overrides`` fill in (the MPC model's car, ``mpc.vehicle``)."""

    def __init__(
        self,
        track: Track,
        v_x: float = V_X,
        params: VehicleParams | Mapping[str, float] | None = None,
        **overrides: float,
    ) -> None:
        """See the class docstring."""
        super().__init__(track, v_x)
        self.params = VehicleParams.coerce(params, **overrides)
        self._models: dict[tuple[str, float], MPCModel] = {}

    @property
    def steering_ratio(self) -> float:
        """The car's steering ratio."""
        return self.params.steering_ratio

    def model(self, action: str, dt: float = DT) -> MPCModel:
        """The model f this plant steps.

        Args:
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The :class:`mpcil.core.model.MPCModel` (built once per action and dt).
        """
        key = (action, float(dt))
        if key not in self._models:
            self._models[key] = MPCModel(self.track, action, self.params, dt=dt, v_x=self.v_x)
        return self._models[key]

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        """See :meth:`Plant.initial_state` (the state is the observation).

        Args:
            s0: observations (B, 6).

        Returns:
            A copy of ``s0``.
        """
        return self._as_batch(s0, 6, "s0").copy()

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        """One RK4 step of f (paper sec. 4.3); see :meth:`Plant.step`.

        Args:
            state: states (B, 6).
            u: controls (B,).
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next states (B, 6).
        """
        self._check_action(action)
        state = self._as_batch(state, 6, "state")
        u = self._as_controls(u, state.shape[0]).reshape(-1, 1)
        model = self.model(action, self._check_dt(dt))
        if action == "delta":
            nxt = model.step(state[:, :5], u)
            return np.concatenate([nxt, u], axis=1)
        return model.step(state, u)

    def observe(self, state: np.ndarray) -> np.ndarray:
        """See :meth:`Plant.observe`.

        Args:
            state: states (B, 6).

        Returns:
            A copy of ``state``.
        """
        return self._as_batch(state, 6, "state").copy()

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        """``a_y = v_x (beta_dot + yaw_rate)`` of the model at the state.

        Args:
            state: states (B, 6).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """
        state = self._as_batch(state, 6, "state")
        return self.model("delta").lateral_acceleration(state[:, :5], state[:, 5:6])

    def describe(self) -> dict:
        """Name, speed and the car's parameters.

        Returns:
            A flat mapping of plain values.
        """
        return {"name": self.name, "v_x": self.v_x, **self.params.as_dict()}
