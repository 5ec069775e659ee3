"""The MPC's model f (paper sec. 4.2, eq. 5 [eq:vehiclemodel]): Frenet kinematics plus a dynamic
bicycle with linear tyres at constant speed, discretised by RK4 with ``dt = 0.1`` s
(eq. 7 [mpc:discrmodel]).

This module is the single owner of f. The MPC backends build their problems from
:meth:`MPCModel.ode` / :meth:`MPCModel.step_function`; state cloning uses the batched numeric
:meth:`MPCModel.step` and :meth:`MPCModel.jacobians`; ``plant=bicycle`` steps the same RK4.

State ``x = (beta, yaw_rate, sigma, d, phi)`` with ``u = delta`` for ``action="delta"``;
``x = (beta, yaw_rate, sigma, d, phi, delta)`` with ``u = delta_rate`` for ``"delta_rate"``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X, VehicleParams
from mpcil.native.casadi_c import BatchFunction

ACTIONS = ("delta", "delta_rate")
BASE_STATES = ("beta", "yaw_rate", "sigma", "d", "phi")


def check_action(action: str) -> str:
    """The action ``action`` if it is one the models know (:data:`ACTIONS`).

    Args:
        action: ``"delta"`` (steering angle) or ``"delta_rate"`` (steering rate).

    Returns:
        ``action`` unchanged.

    Raises:
        ValueError: any other name (the message lists the accepted ones).
    """
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; accepted: {', '.join(ACTIONS)}")
    return action


def state_names(action: str) -> tuple[str, ...]:
    """Names of the canonical state for ``action`` (docs/architecture.md).

    Args:
        action: ``"delta"`` or ``"delta_rate"``.

    Returns:
        ``(beta, yaw_rate, sigma, d, phi)``, plus ``delta`` for ``delta_rate`` (the steering
        angle is then a state and its rate the input).

    Raises:
        ValueError: an unknown action.
    """
    check_action(action)
    return BASE_STATES + (("delta",) if action == "delta_rate" else ())


def bicycle_ode(
    x: Any, delta: Any, kappa: Any, p: VehicleParams, v_x: float, lib: Any = ca
) -> list[Any]:
    """Continuous dynamics of ``(beta, yaw_rate, sigma, d, phi)`` for steering ``delta``: the
    linear-tyre single-track car in road-aligned (Frenet) coordinates at constant speed (paper
    eq. 5 [eq:vehiclemodel], sec. 4.2).

    The same formula serves CasADi (symbolic) and numpy (batched, ``x`` a (5, B) array).

    Args:
        x: the state, indexable by row: side-slip beta (rad), yaw rate (rad/s), arc length
            sigma (m), lateral deviation d (m), heading error phi (rad).
        delta: road-wheel steering angle (rad).
        kappa: road curvature at ``sigma`` (1/m).
        p: the vehicle parameters (mass, inertia, axle distances, cornering stiffnesses).
        v_x: longitudinal speed (m/s).
        lib: ``casadi`` or ``numpy`` (their ``tan``, ``arctan``, ``sin``, ``cos``).

    Returns:
        ``[beta_dot, yaw_rate_dot, sigma_dot, d_dot, phi_dot]`` in ``lib``'s type.
    """
    beta, r, _sigma, d, phi = x[0], x[1], x[2], x[3], x[4]
    v_y = v_x * lib.tan(beta)
    alpha_f = delta - lib.arctan((v_y + p.lf * r) / v_x)
    alpha_r = -lib.arctan((v_y - p.lr * r) / v_x)
    fyf = p.cf * alpha_f
    fyr = p.cr * alpha_r
    beta_dot = (fyf + fyr) / (p.mass * v_x) - r
    r_dot = (p.lf * fyf - p.lr * fyr) / p.yaw_inertia
    sigma_dot = (v_x * lib.cos(phi) - v_y * lib.sin(phi)) / (1 - kappa * d)
    d_dot = v_x * lib.sin(phi) + v_y * lib.cos(phi)
    phi_dot = r - kappa * sigma_dot
    return [beta_dot, r_dot, sigma_dot, d_dot, phi_dot]


class MPCModel:
    """The model f of the MPC for one ``action`` on one ``track``.

    Args:
        track: the road; its curvature ``kappa(sigma)`` is known exactly along the horizon.
        action: ``"delta"`` or ``"delta_rate"``.
        params: nominal vehicle parameters.
        dt: RK4 step (s).
        v_x: constant longitudinal speed (m/s).
    """

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        params: VehicleParams | None = None,
        dt: float = DT,
        v_x: float = V_X,
    ) -> None:
        self.track = track
        self.action = check_action(action)
        self.params = params or VehicleParams()
        self.dt = float(dt)
        self.v_x = float(v_x)
        self.state_names = state_names(action)
        self.nx = len(self.state_names)
        self.nu = 1
        self._maps: dict[tuple[str, int], ca.Function] = {}
        self._step_fn = self._build_step()
        self._jac_fn = self._build_jacobian()
        self._compiled: dict[str, BatchFunction] = {}

    # ------------------------------------------------------------------ symbolic
    def ode(self, x: Any, u: Any) -> Any:
        """Continuous-time ``x_dot = f_c(x, u)`` as a CasADi column (paper eq. 5).

        Args:
            x: the state (nx,), CasADi SX or MX; for ``delta_rate`` its last entry is delta.
            u: the input (1,): delta (rad) or its rate (rad/s).

        Returns:
            ``x_dot`` (nx,), the same CasADi type.
        """
        delta = x[5] if self.action == "delta_rate" else u[0]
        kappa = self.track.kappa_casadi(x[2])
        rhs = bicycle_ode(x, delta, kappa, self.params, self.v_x, ca)
        if self.action == "delta_rate":
            rhs.append(u[0])
        return ca.vertcat(*rhs)

    def rk4(self, x: Any, u: Any) -> Any:
        """One RK4 step of length ``dt`` (paper eq. 7 [mpc:discrmodel]), ``u`` held over it.

        Args:
            x: the state (nx,), CasADi SX or MX.
            u: the input (1,), held constant over the step.

        Returns:
            ``x_{t+1}`` (nx,), the same CasADi type.
        """
        h = self.dt
        k1 = self.ode(x, u)
        k2 = self.ode(x + h / 2 * k1, u)
        k3 = self.ode(x + h / 2 * k2, u)
        k4 = self.ode(x + h * k3, u)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _build_step(self) -> ca.Function:
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        return ca.Function("f", [x, u], [self.rk4(x, u)], ["x", "u"], ["x_next"])

    def _build_jacobian(self) -> ca.Function:
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        xn = self.rk4(x, u)
        return ca.Function(
            "f_jac",
            [x, u],
            [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
            ["x", "u"],
            ["x_next", "A", "B"],
        )

    def step_function(self) -> ca.Function:
        """CasADi ``Function('f', [x, u], [x_next])`` of the RK4 step (paper eq. 7).

        Returns:
            The SX function, built once per model.
        """
        return self._step_fn

    def continuous_function(self) -> ca.Function:
        """CasADi ``Function('f_c', [x, u], [x_dot])`` of the continuous dynamics (paper eq. 5).

        Returns:
            A new SX function.
        """
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        return ca.Function("f_c", [x, u], [self.ode(x, u)], ["x", "u"], ["x_dot"])

    # ------------------------------------------------------------------ numeric, batched
    def _mapped(self, which: str, batch: int) -> ca.Function:
        key = (which, batch)
        if key not in self._maps:
            fn = self._step_fn if which == "step" else self._jac_fn
            self._maps[key] = fn.map(batch)
        return self._maps[key]

    def _check(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        u = np.asarray(u, dtype=float).reshape(x.shape[0], self.nu)
        if x.shape[1] != self.nx:
            raise ValueError(f"x must have {self.nx} columns {self.state_names}, got {x.shape}")
        return x, u

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_compiled"] = {}
        return state

    def _batch_function(self, which: str) -> BatchFunction:
        """The step or the Jacobians compiled to C (:mod:`mpcil.native.casadi_c`; the same numbers as
        the mapped CasADi functions, bit for bit), outputs densified."""
        if which not in self._compiled:
            x = ca.SX.sym("x", self.nx)
            u = ca.SX.sym("u", self.nu)
            if which == "step":
                outs = [self._step_fn(x, u)]
            else:
                outs = [ca.densify(o) for o in self._jac_fn(x, u)[1:]]
            name = f"mpcil_model_{self.action}_{which}"
            self._compiled[which] = BatchFunction(ca.Function(name, [x, u], outs))
        return self._compiled[which]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Batched RK4 step ``x_{t+1} = f(x_t, u_t)`` (paper eq. 7), in compiled C when available.

        Args:
            x: states (B, nx).
            u: inputs (B, nu) or (B,).

        Returns:
            Next states (B, nx).

        Raises:
            ValueError: ``x`` without ``nx`` columns.
        """
        x, u = self._check(x, u)
        fn = self._batch_function("step")
        if fn.compiled():
            return fn(x, u)[0]
        out = self._mapped("step", x.shape[0])(x.T, u.T)
        return np.asarray(out).T.reshape(x.shape)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched Jacobians ``(A, B) = (d f / d x, d f / d u)`` of the RK4 step (the MPC's
        linearisation, paper sec. 4.3).

        Args:
            x: states (B, nx).
            u: inputs (B, nu) or (B,).

        Returns:
            ``(A, B)`` of shapes (B, nx, nx) and (B, nx, nu).
        """
        x, u = self._check(x, u)
        b = x.shape[0]
        fn = self._batch_function("jac")
        if fn.compiled():  # column-major per sample: (B, col, row) -> (B, row, col)
            a, bu = fn(x, u)
            return (
                a.reshape(b, self.nx, self.nx).transpose(0, 2, 1),
                bu.reshape(b, self.nu, self.nx).transpose(0, 2, 1),
            )
        _, a, bu = self._mapped("jac", b)(x.T, u.T)
        a = np.asarray(a).reshape(self.nx, b, self.nx).transpose(1, 0, 2)
        bu = np.asarray(bu).reshape(self.nx, b, self.nu).transpose(1, 0, 2)
        return a, bu

    def lateral_acceleration(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Lateral acceleration ``a_y = v_x (beta_dot + yaw_rate)`` at ``(x, u)``, batched.

        Args:
            x: states (B, nx).
            u: inputs (B, nu) or (B,); for ``delta`` the steering angle (rad).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """
        x, u = self._check(x, u)
        delta = x[:, 5] if self.action == "delta_rate" else u[:, 0]
        kappa = self.track.kappa(x[:, 2])
        beta_dot, *_ = bicycle_ode(x.T, delta, kappa, self.params, self.v_x, np)
        return self.v_x * (beta_dot + x[:, 1])
