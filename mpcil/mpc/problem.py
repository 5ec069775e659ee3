"""The MPC problem of paper sec. 4.3, shared by every backend.

    min_{x, u, s}  sum_{k=0}^{N-1} l(x_{k+1}, u_k, theta) + sum_{k=1}^{N} (rho_1 s_k + rho_2 s_k^2)
    s.t.           x_0 = s,   x_{k+1} = f(x_k, u_k)          (RK4, mpcil.core.model)
                   |d_k| <= w/2 + s_k,  s_k >= 0             (soft lane, exact L1 penalty)
                   |u_k| <= u_max,  |x_k| <= x_max (k >= 1)  (hard physical boxes)

State terms are applied to ``x_1 .. x_N`` (``x_0`` is fixed, so the paper's ``x_0`` term is a
constant). Costs (``cost=``):

- ``"weights"``  (MPC policy):    W_d (d - d_bar)^2 + W_phi phi^2 + W_u u^2,
  ``theta = (log W_d, log W_phi, log W_u, d_bar)``;
- ``"setpoint"`` (NN-MPC policy): (d - d_bar)^2 + (phi - phi_bar)^2 + W_u u^2,
  ``theta = (d_bar, phi_bar, log W_u)``.

The L1 penalty is exact (the lane holds exactly whenever it can, and any start, even outside
the lane, is feasible); the small quadratic term keeps the solution unique so that the
implicit-function gradient exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mpcil.core.model import MPCModel, check_action
from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X, Limits, VehicleParams

COSTS = ("weights", "setpoint")
THETA_NAMES = {
    "weights": ("log_W_d", "log_W_phi", "log_W_u", "d_bar"),
    "setpoint": ("d_bar", "phi_bar", "log_W_u"),
}


HORIZON_ROUNDING: dict[str, Callable[[float], int]] = {
    "round": round,
    "ceil": math.ceil,
    "floor": math.floor,
}
MAX_HORIZON = 200
"""Longest horizon accepted (steps; 20 s at 10 Hz, 278 m at 50 km/h): longer is a config error."""


def horizon_for(d_la: float, v_x: float = V_X, dt: float = DT, rounding: str = "round") -> int:
    """``N = round(d_la / (v_x dt))`` (paper sec. 4.3): 22 at 30 m, 7 at 9.72 m.

    ``rounding`` (``round``, ``ceil`` or ``floor``) is how a d_la that is not a whole number of
    steps maps to N; the paper's 9.72 m is exactly 7 steps, so its rows do not depend on it.

    Args:
        d_la: look-ahead distance (m), > 0.
        v_x: speed (m/s).
        dt: step (s).
        rounding: ``round``, ``ceil`` or ``floor``.

    Returns:
        N, between 1 and ``MAX_HORIZON``.

    Raises:
        ValueError: a bad ``d_la`` or ``rounding``, or a horizon out of range.
    """
    if rounding not in HORIZON_ROUNDING:
        raise ValueError(
            f"horizon rounding {rounding!r} is unknown; accepted: {', '.join(HORIZON_ROUNDING)}"
        )
    if not np.isfinite(d_la) or d_la <= 0:
        raise ValueError(f"lookahead d_la must be a positive number of metres, got {d_la!r}")
    n = int(HORIZON_ROUNDING[rounding](d_la / (v_x * dt)))
    if n < 1:
        raise ValueError(
            f"d_la={d_la} m gives a horizon of {n} steps; accepted: d_la >= {v_x * dt / 2:.2f} m"
        )
    if n > MAX_HORIZON:
        raise ValueError(
            f"d_la={d_la} m gives a horizon of {n} steps; accepted: at most "
            f"{MAX_HORIZON} steps (d_la <= {MAX_HORIZON * v_x * dt:.0f} m)"
        )
    return n


@dataclass
class MPCProblem:
    """Everything a backend needs to build and solve the MPC (paper eqs. 6-8 [mpc:cost,
    mpc:discrmodel, mpc:safetyconstr])."""

    track: Track
    action: str = "delta"
    d_la: float = 30.0
    cost: str = "weights"
    params: VehicleParams = field(default_factory=VehicleParams)
    limits: Limits = field(default_factory=Limits)
    dt: float = DT
    v_x: float = V_X
    lane_penalty_l1: float = 100.0
    lane_penalty_l2: float = 100.0
    horizon_rounding: str = "round"

    def __post_init__(self) -> None:
        check_action(self.action)
        if self.cost not in COSTS:
            raise ValueError(f"unknown MPC cost {self.cost!r}; accepted: {', '.join(COSTS)}")
        self.params = VehicleParams.coerce(self.params)
        self.limits = Limits.coerce(self.limits)
        for name in ("lane_penalty_l1", "lane_penalty_l2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"MPC {name}={value!r} must be a finite number > 0")
        self.horizon = horizon_for(self.d_la, self.v_x, self.dt, self.horizon_rounding)
        self.model = MPCModel(self.track, self.action, self.params, self.dt, self.v_x)
        self.state_names = self.model.state_names
        self.nx, self.nu = self.model.nx, self.model.nu
        self.theta_names = THETA_NAMES[self.cost]
        self.n_theta = len(self.theta_names)

    # ------------------------------------------------------------------ bounds
    @property
    def u_max(self) -> float:
        """Box on the control: the steering angle (rad) or its rate (rad/s), by action."""
        return self.limits.delta if self.action == "delta" else self.limits.delta_rate

    @property
    def x_max(self) -> np.ndarray:
        """Hard box ``|x_k| <= x_max`` for k >= 1 (inf where unbounded: sigma; d is soft)."""
        lim = self.limits
        bounds = {
            "beta": lim.beta,
            "yaw_rate": lim.yaw_rate,
            "sigma": np.inf,
            "d": np.inf,
            "phi": lim.phi,
            "delta": lim.delta,
        }
        return np.array([bounds[n] for n in self.state_names])

    @property
    def half_width(self) -> float:
        """``w/2`` (m): the lane constraint is ``|d| <= w/2`` (paper sec. 4.3, mpc:safetyconstr)."""
        return 0.5 * self.track.lane_width

    # ------------------------------------------------------------------ cost
    def stage_cost(self, x_next: Any, u: Any, theta: Any, lib: Any = None) -> Any:
        """``l(x_{k+1}, u_k, theta)`` for CasADi symbols (or numpy with ``lib=np``).

        Args:
            x_next: the state ``x_{k+1}``.
            u: the control ``u_k``.
            theta: the cost parameters (columns ``theta_names``).
            lib: ``casadi`` (default) or ``numpy``.

        Returns:
            The stage cost (paper sec. 4.3, mpc:cost): ``weights``: W_d (d - d_bar)^2 +
            W_phi phi^2 + W_u u^2 with W = exp(log W); ``setpoint``: (d - d_bar)^2 +
            (phi - phi_bar)^2 + W_u u^2.
        """
        if lib is None:
            import casadi as lib
        d, phi = x_next[3], x_next[4]
        if self.cost == "weights":
            w_d, w_phi, w_u = lib.exp(theta[0]), lib.exp(theta[1]), lib.exp(theta[2])
            return w_d * (d - theta[3]) ** 2 + w_phi * phi**2 + w_u * u[0] ** 2
        return (d - theta[0]) ** 2 + (phi - theta[1]) ** 2 + lib.exp(theta[2]) * u[0] ** 2

    def lane_penalty(self, slack: Any) -> Any:
        """Exact penalty of the lane slack (the soft form of ``|d| <= w/2``).

        Args:
            slack: the slack ``s_k >= 0`` (m).

        Returns:
            ``l1 s + l2 s^2``.
        """
        return self.lane_penalty_l1 * slack + self.lane_penalty_l2 * slack**2

    def default_theta(self) -> np.ndarray:
        """Zeros: the paper's initial theta for MPC + BC; for the setpoint cost, W_u = 1.

        Returns:
            ``zeros(n_theta)``.
        """
        return np.zeros(self.n_theta)

    def fallback_control(self, x0: np.ndarray) -> np.ndarray:
        """Control used for a sample whose solve failed: hold the wheel straight
        (``delta = 0``) or hold the current angle (``delta_rate = 0``). Its gradient is zero.

        Args:
            x0: the initial states (B, nx).

        Returns:
            Zeros (B, nu).
        """
        return np.zeros((np.atleast_2d(x0).shape[0], self.nu))

    def describe(self) -> dict[str, Any]:
        """The problem's settings, for the run's record.

        Returns:
            A flat mapping of plain values.
        """
        return {
            "action": self.action,
            "d_la": self.d_la,
            "horizon": self.horizon,
            "cost": self.cost,
            "state_names": list(self.state_names),
            "theta_names": list(self.theta_names),
            "lane_penalty_l1": self.lane_penalty_l1,
            "lane_penalty_l2": self.lane_penalty_l2,
            "u_max": self.u_max,
            "x_max": self.x_max.tolist(),
        }
