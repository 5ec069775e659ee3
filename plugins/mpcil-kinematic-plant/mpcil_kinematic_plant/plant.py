"""``plant=kinematic``: a kinematic single-track (bicycle) car in Frenet coordinates behind a
first-order steering actuator.

The kinematic single-track model (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., sec. 2.2;
Kong et al., "Kinematic and dynamic vehicle models for autonomous driving control design", IEEE
IV 2015) assumes that neither axle slips sideways: the velocity of each wheel points along it.
With the reference point at the centre of gravity (CoG), ``lf + lr = L`` the wheelbase and
``delta`` the actual road-wheel angle, at constant body longitudinal speed ``v_x``::

    tan(beta) = (lr / L) tan(delta)          side-slip angle of the CoG
    v_y       = v_x tan(beta)                lateral velocity of the CoG (body frame)
    r         = v_x tan(delta) / L           yaw rate (the rear axle moves at v_x, no slip)

so ``beta`` and ``r`` are functions of ``delta`` (no tyre dynamics). The CoG moves on the road
in the Frenet coordinates of mpcil's model f (paper sec. 4.2, eq. 5 [eq:vehiclemodel])::

    sigma_dot = (v_x cos(phi) - v_y sin(phi)) / (1 - kappa(sigma) d)
    d_dot     = v_x sin(phi) + v_y cos(phi)
    phi_dot   = r - kappa(sigma) sigma_dot

and the actual wheel angle follows the commanded one through a first-order lag, optionally
rate-limited::

    delta_dot = clip((clip(delta_cmd, +-max_wheel_angle) - delta) / steer_lag, +-steer_rate_limit)

Holding ``delta`` on a straight road the CoG runs on a circle of radius
``sqrt(lr^2 + (L / tan(delta))^2)`` (curvature ``tan(delta) / L`` for ``lr = 0``: the rear
axle's path). The model ignores tyre slip, so it is only faithful well below the tyres' limit
(lateral accelerations up to about 0.5 mu g: Polack et al., "The kinematic bicycle model: a
consistent model for planning feasible trajectories for autonomous vehicles?", IEEE IV 2017);
it is an example of a third-party plant, coarser than mpcil's ``pacejka`` default.

Internal state, one row per sample: ``(sigma, d, phi, delta_cmd, delta_actual)``.
"""

from __future__ import annotations

import math

import numpy as np

from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X
from mpcil.plants import Plant

__all__ = ["INTERNAL_STATES", "KinematicPlant"]

INTERNAL_STATES = ("sigma", "d", "phi", "delta_cmd", "delta_actual")


class KinematicPlant(Plant):
    """Kinematic single-track car as the black box ``F`` (paper sec. 3.4), stepped in batches.

    The step integrates the ODE of the module docstring with RK4 in substeps of at most
    ``substep`` seconds (numpy, vectorised over the batch).

    Args:
        track: the road.
        v_x: constant body longitudinal speed (m/s), > 0.
        wheelbase: front to rear axle distance ``L`` (m), > 0.
        lr: CoG to rear axle distance (m), in ``[0, wheelbase]``.
        steer_lag: time constant of the first-order steering actuator (s), > 0.
        steer_rate_limit: largest road-wheel angle rate of the actuator (rad/s), > 0, or
            ``None`` for no limit (the default: the paper states none).
        max_wheel_angle: the command is clipped to ``+-max_wheel_angle`` (rad), in (0, pi/2).
        steering_ratio: steering-wheel angle / road-wheel angle (used by the SRR metric), > 0.
        substep: largest RK4 substep inside one plant step (s), > 0.
    """

    name = "kinematic"
    internal_state_names = INTERNAL_STATES

    def __init__(
        self,
        track: Track,
        v_x: float = V_X,
        wheelbase: float = 2.648,
        lr: float = 1.578,
        steer_lag: float = 0.08,
        steer_rate_limit: float | None = None,
        max_wheel_angle: float = 0.6,
        steering_ratio: float = 15.5,
        substep: float = 0.01,
    ) -> None:
        super().__init__(track, v_x)
        self.wheelbase = float(wheelbase)
        self.lr = float(lr)
        self.steer_lag = float(steer_lag)
        self.steer_rate_limit = None if steer_rate_limit is None else float(steer_rate_limit)
        self.max_wheel_angle = float(max_wheel_angle)
        self._steering_ratio = float(steering_ratio)
        self.substep = float(substep)
        self._check_parameters()

    def _check_parameters(self) -> None:
        positive = {
            "v_x": self.v_x,
            "wheelbase": self.wheelbase,
            "steer_lag": self.steer_lag,
            "steering_ratio": self._steering_ratio,
            "substep": self.substep,
        }
        if self.steer_rate_limit is not None:
            positive["steer_rate_limit"] = self.steer_rate_limit
        bad = [f"{k}={v}" for k, v in positive.items() if not (math.isfinite(v) and v > 0)]
        if bad:
            raise ValueError(
                f"KinematicPlant: {', '.join(bad)}; these must be finite and > 0 "
                "(steer_rate_limit may also be null: no limit)"
            )
        if not 0.0 <= self.lr <= self.wheelbase:
            raise ValueError(
                f"KinematicPlant: lr={self.lr} m; accepted: 0 <= lr <= wheelbase "
                f"({self.wheelbase} m)"
            )
        if not 0.0 < self.max_wheel_angle < math.pi / 2:
            raise ValueError(
                f"KinematicPlant: max_wheel_angle={self.max_wheel_angle} rad; "
                "accepted: 0 < max_wheel_angle < pi/2"
            )

    @property
    def steering_ratio(self) -> float:
        return self._steering_ratio

    # ------------------------------------------------------------------ model
    def slip_and_yaw_rate(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Side-slip angle ``beta`` (rad) and yaw rate ``r`` (rad/s) at wheel angle ``delta``."""
        tan_delta = np.tan(delta)
        return np.arctan(
            self.lr * tan_delta / self.wheelbase
        ), self.v_x * tan_delta / self.wheelbase

    def _actuator_rate(self, delta_cmd: np.ndarray, delta: np.ndarray) -> np.ndarray:
        target = np.clip(delta_cmd, -self.max_wheel_angle, self.max_wheel_angle)
        rate = (target - delta) / self.steer_lag
        if self.steer_rate_limit is not None:
            rate = np.clip(rate, -self.steer_rate_limit, self.steer_rate_limit)
        return rate

    def ode(self, x: np.ndarray, cmd_rate: np.ndarray) -> np.ndarray:
        """Time derivative of the internal state ``x`` (5, B) (rows ``INTERNAL_STATES``) while
        the command ramps at ``cmd_rate`` (B,) rad/s."""
        sigma, d, phi, delta_cmd, delta = x
        tan_delta = np.tan(delta)
        v_y = self.v_x * self.lr * tan_delta / self.wheelbase
        r = self.v_x * tan_delta / self.wheelbase
        kappa = self.track.kappa(sigma)
        sigma_dot = (self.v_x * np.cos(phi) - v_y * np.sin(phi)) / (1.0 - kappa * d)
        d_dot = self.v_x * np.sin(phi) + v_y * np.cos(phi)
        phi_dot = r - kappa * sigma_dot
        return np.stack(
            [sigma_dot, d_dot, phi_dot, cmd_rate, self._actuator_rate(delta_cmd, delta)]
        )

    # ------------------------------------------------------------------ Plant API
    def _as_state(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=float)
        if state.ndim != 2 or state.shape[1] != len(INTERNAL_STATES):
            raise ValueError(
                f"kinematic state must have shape (B, {len(INTERNAL_STATES)}) with columns "
                f"{INTERNAL_STATES} (build it with initial_state), got shape {state.shape}"
            )
        return state

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        """Internal state from observations ``(beta, yaw_rate, sigma, d, phi, delta)`` (B, 6):
        the actuator at rest on ``delta``. ``beta`` and ``yaw_rate`` are not free in this model
        (they follow from the wheel angle), so the given ones are not used."""
        s0 = self._as_batch(s0, 6, "s0 (beta, yaw_rate, sigma, d, phi, delta)")
        if not np.all(np.isfinite(s0)):
            raise ValueError("s0 contains non-finite values")
        return np.ascontiguousarray(np.column_stack([s0[:, 2:6], s0[:, 5]]))

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        """Advance ``dt`` s (any ``dt > 0``) with RK4 substeps of at most ``substep`` s.

        ``action="delta"``: the commanded angle jumps to ``u`` and is held; ``"delta_rate"``: the
        commanded angle ramps at ``u`` rad/s. The actuator moves the wheel towards the command.
        """
        self._check_action(action)
        state = self._as_state(state)
        u = self._as_controls(u, state.shape[0])
        dt = self._check_dt(dt)
        x = state.T.copy()
        if action == "delta":
            x[3] = u
            rate = np.zeros_like(u)
        else:
            rate = u
        n = max(1, math.ceil(dt / self.substep - 1e-9))
        h = dt / n
        for _ in range(n):
            k1 = self.ode(x, rate)
            k2 = self.ode(x + 0.5 * h * k1, rate)
            k3 = self.ode(x + 0.5 * h * k2, rate)
            k4 = self.ode(x + h * k3, rate)
            x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return np.ascontiguousarray(x.T)

    def observe(self, state: np.ndarray) -> np.ndarray:
        """``(beta, yaw_rate, sigma, d, phi, delta_cmd)`` (B, 6); ``beta`` and ``yaw_rate`` at the
        actual wheel angle."""
        state = self._as_state(state)
        beta, r = self.slip_and_yaw_rate(state[:, 4])
        return np.column_stack([beta, r, state[:, :4]])

    def wheel_angle(self, state: np.ndarray) -> np.ndarray:
        """Actual road-wheel angle (B,) after the actuator."""
        return self._as_state(state)[:, 4].copy()

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        """Body lateral acceleration of the CoG (m/s^2):
        ``a_y = d v_y / dt + r v_x = v_x lr delta_dot / (L cos^2 delta) + v_x^2 tan(delta) / L``
        with ``delta_dot`` the actuator's rate at this state (the command held)."""
        state = self._as_state(state)
        delta = state[:, 4]
        delta_dot = self._actuator_rate(state[:, 3], delta)
        return (
            self.v_x * self.lr * delta_dot / (self.wheelbase * np.cos(delta) ** 2)
            + self.v_x**2 * np.tan(delta) / self.wheelbase
        )

    def describe(self) -> dict:
        return {
            "name": self.name,
            "v_x": self.v_x,
            "wheelbase": self.wheelbase,
            "lr": self.lr,
            "steer_lag": self.steer_lag,
            "steer_rate_limit": self.steer_rate_limit,
            "max_wheel_angle": self.max_wheel_angle,
            "steering_ratio": self._steering_ratio,
            "substep": self.substep,
        }
