"""``plant=bicycle``: the MPC model f itself as the simulator (no model mismatch; for tests)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mpcil.model import MPCModel
from mpcil.plants.base import Plant
from mpcil.track import Track
from mpcil.vehicle import DT, V_X, VehicleParams


class BicyclePlant(Plant):
    """Steps exactly the RK4 of :class:`mpcil.model.MPCModel`; state = observation."""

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
        super().__init__(track, v_x)
        self.params = VehicleParams.coerce(params, **overrides)
        self._models: dict[tuple[str, float], MPCModel] = {}

    @property
    def steering_ratio(self) -> float:
        return self.params.steering_ratio

    def model(self, action: str, dt: float = DT) -> MPCModel:
        key = (action, float(dt))
        if key not in self._models:
            self._models[key] = MPCModel(self.track, action, self.params, dt=dt, v_x=self.v_x)
        return self._models[key]

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        return self._as_batch(s0, 6, "s0").copy()

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        self._check_action(action)
        state = self._as_batch(state, 6, "state")
        u = self._as_controls(u, state.shape[0]).reshape(-1, 1)
        model = self.model(action, self._check_dt(dt))
        if action == "delta":
            nxt = model.step(state[:, :5], u)
            return np.concatenate([nxt, u], axis=1)
        return model.step(state, u)

    def observe(self, state: np.ndarray) -> np.ndarray:
        return self._as_batch(state, 6, "state").copy()

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        state = self._as_batch(state, 6, "state")
        return self.model("delta").lateral_acceleration(state[:, :5], state[:, 5:6])

    def describe(self) -> dict:
        return {"name": self.name, "v_x": self.v_x, **self.params.as_dict()}
