"""``plant=pacejka`` (the default black box): a dynamic single-track car at constant speed with
magic-formula lateral tyres, lateral load transfer, a steering actuator and fine RK4 integration.

It is deliberately richer than the MPC model f (:mod:`mpcil.core.model`, paper sec. 4.2: linear tyres,
no actuator, RK4 at 0.1 s) and has its own C-segment car, so f is a genuine approximation of it:
close in the linear range of the tyres, clearly apart at high lateral acceleration
(see docs/plants.md for the equations and the measured differences).

Internal state, one row per sample::

    (beta, yaw_rate, sigma, d, phi, delta_cmd, delta_actual, a_y_lt)

``delta_cmd`` is the commanded road-wheel angle (what the driver or policy controls),
``delta_actual`` the road-wheel angle after the actuator, ``a_y_lt`` the lateral acceleration
seen by the load transfer (a first-order lag of ``a_y``: the roll mode).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X, coerce_params
from mpcil.native.casadi_c import BatchFunction, check_threads
from mpcil.plants.base import Plant

INTERNAL_STATES = (
    "beta",
    "yaw_rate",
    "sigma",
    "d",
    "phi",
    "delta_cmd",
    "delta_actual",
    "a_y_lt",
)


@dataclass(frozen=True)
class PacejkaParams:
    """Vehicle, tyre and actuator of the Pacejka plant: a C-segment hatchback (Ford Focus class),
    deliberately not identical to :class:`mpcil.core.vehicle.VehicleParams`.

    Tyre: magic formula for pure lateral slip, ``Fy = D sin(C atan(B a - E (B a - atan(B a))))``
    with the peak ``D = mu(Fz) Fz``, ``mu(Fz) = mu (1 + mu_load_sensitivity (Fz - Fz0) / Fz0)``
    and the cornering stiffness
    ``K(Fz) = stiffness_axle Fz0 sin(2 atan(Fz / (stiffness_load Fz0)))``
    (Pacejka, *Tire and Vehicle Dynamics*, ch. 4, Magic Formula coefficients p_Dy1, p_Dy2, p_Ky1,
    p_Ky2), ``B = K / (C D)``. ``stiffness_front`` / ``stiffness_rear`` are effective per-axle
    values (they include steering and suspension compliance).
    """

    mass: float = 1365.0  # kg
    yaw_inertia: float = 2250.0  # kg m^2
    lf: float = 1.07  # CoG to front axle (m); wheelbase 2.648 m
    lr: float = 1.578  # CoG to rear axle (m)
    cog_height: float = 0.54  # m
    track_front: float = 1.56  # m
    track_rear: float = 1.55  # m
    front_roll_share: float = 0.7  # share of the lateral load transfer taken by the front axle
    roll_lag: float = 0.1  # s, time constant of the load transfer (roll mode)
    gravity: float = 9.81
    # tyre
    nominal_load: float = 4000.0  # Fz0 (N)
    mu: float = 0.9  # p_Dy1, peak friction at Fz0
    mu_load_sensitivity: float = -0.2  # p_Dy2
    shape_c: float = 1.3  # C
    curvature_e: float = 0.0  # E
    stiffness_front: float = 14.0  # p_Ky1, front axle (effective)
    stiffness_rear: float = 22.0  # p_Ky1, rear axle (effective)
    stiffness_load: float = 2.0  # p_Ky2
    # steering actuator between the commanded and the actual road-wheel angle
    steering_ratio: float = 15.5  # steering-wheel angle / road-wheel angle
    steer_lag: float = 0.08  # s, first-order time constant
    steer_rate_limit: float | None = None  # rad/s at the road wheel; None: no limit
    max_wheel_angle: float = 0.6  # rad
    # model mismatch in the lane-keeping range (see understeer_scale)
    yaw_gain_mismatch: float = 0.1  # relative loss of linear yaw-rate gain r/delta at v_x
    # integration
    substep: float = 0.01  # s, largest RK4 substep inside one plant step

    def __post_init__(self) -> None:
        positive = (
            "mass",
            "yaw_inertia",
            "lf",
            "lr",
            "track_front",
            "track_rear",
            "roll_lag",
            "gravity",
            "nominal_load",
            "mu",
            "shape_c",
            "stiffness_front",
            "stiffness_rear",
            "stiffness_load",
            "steering_ratio",
            "steer_lag",
            "max_wheel_angle",
            "substep",
        )
        bad = [n for n in positive if not getattr(self, n) > 0]
        if self.steer_rate_limit is not None and not self.steer_rate_limit > 0:
            bad.append("steer_rate_limit (or None: no limit)")
        if bad:
            raise ValueError(f"PacejkaParams: these must be > 0: {', '.join(bad)}")
        if not 0.0 <= self.front_roll_share <= 1.0:
            raise ValueError(f"front_roll_share must be in [0, 1], got {self.front_roll_share}")
        if self.curvature_e >= 1.0:
            raise ValueError(f"curvature_e must be < 1 (magic formula), got {self.curvature_e}")
        if not -0.5 < self.yaw_gain_mismatch < 0.5:
            raise ValueError(
                f"yaw_gain_mismatch must be in (-0.5, 0.5) (a relative change of the yaw-rate "
                f"gain), got {self.yaw_gain_mismatch}"
            )

    @property
    def wheelbase(self) -> float:
        """Wheelbase ``lf + lr`` (m)."""
        return self.lf + self.lr

    def static_wheel_loads(self) -> tuple[float, float]:
        """Static vertical load of one front and one rear wheel.

        Returns:
            ``(Fz_front, Fz_rear)`` in N.
        """
        w = self.mass * self.gravity / self.wheelbase
        return 0.5 * w * self.lr, 0.5 * w * self.lf

    def axle_stiffness(self) -> tuple[float, float]:
        """Linear cornering stiffness of the front and rear axle at the static loads: ``2 K(Fz)`` of
        the magic formula (its slope at zero slip).

        Returns:
            ``(C_f, C_r)`` in N/rad.
        """
        fzf, fzr = self.static_wheel_loads()
        fz0 = self.nominal_load

        def tyre(fz: float, p_ky1: float) -> float:
            return p_ky1 * fz0 * math.sin(2.0 * math.atan(fz / (self.stiffness_load * fz0)))

        return 2.0 * tyre(fzf, self.stiffness_front), 2.0 * tyre(fzr, self.stiffness_rear)

    def yaw_rate_gain(self, v_x: float, front_scale: float = 1.0) -> float:
        """Steady-state linear yaw-rate gain ``r / delta = v / (L + K_us v^2)``, with the understeer
        gradient ``K_us = m (lr / C_f - lf / C_r) / L`` (Milliken and Milliken 1995, ch. 5).

        Args:
            v_x: speed (m/s).
            front_scale: factor on the front axle stiffness.

        Returns:
            The gain (1/s).
        """
        cf, cr = self.axle_stiffness()
        k_us = self.mass * (self.lr / (front_scale * cf) - self.lf / cr) / self.wheelbase
        return v_x / (self.wheelbase + k_us * v_x**2)

    def understeer_scale(self, v_x: float) -> float:
        """Factor on ``stiffness_front`` that makes the linear yaw-rate gain at ``v_x``
        ``(1 - yaw_gain_mismatch)`` times the nominal car's: the plant understeers more than the MPC
        model f expects (f and the nominal car agree within 0.2 %, docs/plants.md), so f over-predicts
        the yaw response in the lane-keeping range, as a simple model of a real car does.

        Args:
            v_x: speed (m/s).

        Returns:
            The factor; 1 when ``yaw_gain_mismatch`` is 0.

        Raises:
            ValueError: a mismatch no front axle can give at ``v_x``.
        """
        if self.yaw_gain_mismatch == 0.0:
            return 1.0
        cf, cr = self.axle_stiffness()
        target = self.yaw_rate_gain(v_x) * (1.0 - self.yaw_gain_mismatch)
        k_us = (v_x / target - self.wheelbase) / v_x**2
        denominator = k_us * self.wheelbase / self.mass + self.lf / cr
        if not denominator > 0:
            raise ValueError(
                f"yaw_gain_mismatch={self.yaw_gain_mismatch} asks for a yaw-rate gain no front "
                f"axle can give at v_x={v_x} m/s; accepted: a smaller |yaw_gain_mismatch|"
            )
        return (self.lr / cf) / denominator

    def dynamics(self, v_x: float) -> "PacejkaParams":
        """The parameters the equations of motion use at ``v_x``: these, with ``stiffness_front``
        scaled by :meth:`understeer_scale` (the same object when no mismatch is asked for, so the
        nominal plant's arithmetic is unchanged).

        Args:
            v_x: speed (m/s).

        Returns:
            The parameters of the plant's dynamics.
        """
        scale = self.understeer_scale(v_x)
        if scale == 1.0:
            return self
        return replace(self, stiffness_front=self.stiffness_front * scale, yaw_gain_mismatch=0.0)

    def as_dict(self) -> dict[str, float]:
        """The fields by name (the plant's config node).

        Returns:
            ``{name: value}`` in SI units.
        """
        return asdict(self)


def magic_formula(alpha: Any, fz: Any, stiffness: float, p: PacejkaParams, lib: Any = np) -> Any:
    """Lateral force of one tyre by the magic formula (Pacejka), load-dependent peak and
    stiffness; positive force for positive slip.

    Args:
        alpha: slip angle (rad).
        fz: vertical load (N), floored at 1 N (a lifted wheel carries almost nothing).
        stiffness: ``p_Ky1`` of the axle.
        p: the plant's parameters (``mu``, ``shape_c``, ``curvature_e``, loads).
        lib: ``numpy`` (broadcasts) or ``casadi``.

    Returns:
        The force (N), in ``lib``'s type.
    """
    fz = lib.fmax(fz, 1.0)  # a lifted wheel carries (almost) nothing
    fz0 = p.nominal_load
    peak = p.mu * (1.0 + p.mu_load_sensitivity * (fz - fz0) / fz0) * fz
    k = stiffness * fz0 * lib.sin(2.0 * lib.arctan(fz / (p.stiffness_load * fz0)))
    bx = k / (p.shape_c * peak) * alpha
    return peak * lib.sin(p.shape_c * lib.arctan(bx - p.curvature_e * (bx - lib.arctan(bx))))


def axle_forces(x: Any, p: PacejkaParams, v_x: float, lib: Any = np) -> tuple[Any, Any, Any]:
    """Axle forces with lateral load transfer: each axle is two tyres at the same slip angle and
    different vertical loads, the static load plus or minus ``m h a_y_lt share / track`` (a left
    turn loads the right wheels).

    Args:
        x: the state, indexable by the rows of ``INTERNAL_STATES``.
        p: the plant's parameters.
        v_x: speed (m/s).
        lib: ``numpy`` or ``casadi``.

    Returns:
        ``(F_front, F_rear, v_y)``: the front axle force along the body y axis and the rear
        axle force (N), and the lateral velocity (m/s).
    """
    beta, r, delta_act, ay_lt = x[0], x[1], x[6], x[7]
    v_y = v_x * lib.tan(beta)
    alpha_f = delta_act - lib.arctan((v_y + p.lf * r) / v_x)
    alpha_r = -lib.arctan((v_y - p.lr * r) / v_x)
    fzf, fzr = p.static_wheel_loads()
    dfz_f = p.mass * p.cog_height * p.front_roll_share / p.track_front * ay_lt
    dfz_r = p.mass * p.cog_height * (1.0 - p.front_roll_share) / p.track_rear * ay_lt
    fy_f = magic_formula(alpha_f, fzf - dfz_f, p.stiffness_front, p, lib) + magic_formula(
        alpha_f, fzf + dfz_f, p.stiffness_front, p, lib
    )
    fy_r = magic_formula(alpha_r, fzr - dfz_r, p.stiffness_rear, p, lib) + magic_formula(
        alpha_r, fzr + dfz_r, p.stiffness_rear, p, lib
    )
    return fy_f * lib.cos(delta_act), fy_r, v_y


def pacejka_ode(
    x: Any, cmd_rate: Any, kappa: Any, p: PacejkaParams, v_x: float, lib: Any = np
) -> list[Any]:
    """Continuous dynamics of ``INTERNAL_STATES``.

    Dynamic single track at constant ``v_x`` (``v_y = v_x tan(beta)``), Frenet kinematics of paper
    eq. 5 [eq:vehiclemodel] with the road curvature ``kappa`` at ``sigma``, a rate-limited
    first-order steering actuator and a first-order roll lag of the load transfer.

    Args:
        x: the state rows ``(beta, r, sigma, d, phi, delta_cmd, delta_act, a_y_lt)``.
        cmd_rate: rate of the commanded road-wheel angle (rad/s; 0 for ``delta``).
        kappa: road curvature at ``sigma`` (1/m).
        p: the plant's parameters.
        v_x: speed (m/s).
        lib: ``numpy`` or ``casadi``.

    Returns:
        The 8 time derivatives, in ``lib``'s type.
    """
    beta, r, _sigma, d, phi, delta_cmd, delta_act, ay_lt = (x[i] for i in range(8))
    fyf, fyr, v_y = axle_forces(x, p, v_x, lib)
    a_y = (fyf + fyr) / p.mass
    beta_dot = (a_y - r * v_x) / (v_x * (1.0 + lib.tan(beta) ** 2))  # d/dt atan(v_y / v_x)
    r_dot = (p.lf * fyf - p.lr * fyr) / p.yaw_inertia
    sigma_dot = (v_x * lib.cos(phi) - v_y * lib.sin(phi)) / (1.0 - kappa * d)
    d_dot = v_x * lib.sin(phi) + v_y * lib.cos(phi)
    phi_dot = r - kappa * sigma_dot
    target = lib.fmin(lib.fmax(delta_cmd, -p.max_wheel_angle), p.max_wheel_angle)
    act_dot = (target - delta_act) / p.steer_lag
    if p.steer_rate_limit is not None:
        act_dot = lib.fmin(lib.fmax(act_dot, -p.steer_rate_limit), p.steer_rate_limit)
    lt_dot = (a_y - ay_lt) / p.roll_lag
    return [beta_dot, r_dot, sigma_dot, d_dot, phi_dot, cmd_rate, act_dot, lt_dot]


class PacejkaPlant(Plant):
    """The default black box ``F`` (paper sec. 3.4), stepped forward in batches.

    The step is RK4 with substeps of at most ``params.substep`` s; it runs as CasADi functions of
    up to ``CHUNK`` substeps mapped over the batch (built once per action, substep count and batch
    size), which are exactly the RK4 of :func:`pacejka_ode` (``step_numpy`` is the plain numpy
    reference).

    Args:
        track: the road.
        v_x: constant longitudinal speed (m/s).
        params: vehicle, tyre and actuator parameters, or a mapping of some of their fields;
            the rest keep their defaults.
        threads: threads a batch's RK4 substeps are split over (contiguous row ranges,
            :mod:`mpcil.native.casadi_c`; the same results as 1 bit for bit). Not in :meth:`describe`,
            which lists what changes the numbers.
        **overrides: :class:`PacejkaParams` fields given one by one (``plant.steer_lag=0.1`` in a
            config), applied on top of ``params``.
    """

    name = "pacejka"
    internal_state_names = INTERNAL_STATES
    CHUNK = 10

    cheap_to_build = True  # built in the config check (its CasADi functions come on first use)
    config_schema = PacejkaParams
    """The keyword arguments ``**overrides`` fill in (what ``conf/plant/pacejka.yaml`` sets)."""

    def __init__(
        self,
        track: Track,
        v_x: float = V_X,
        params: PacejkaParams | Mapping[str, float] | None = None,
        threads: int = 1,
        **overrides: float,
    ) -> None:
        super().__init__(track, v_x)
        if not self.v_x > 0:
            raise ValueError(f"v_x must be > 0 m/s, got {v_x}")
        self.threads = check_threads(threads, "pacejka ")
        self.params = coerce_params(PacejkaParams, params, **overrides)
        self.dynamics_params = self.params.dynamics(self.v_x)
        self._steps: dict[tuple[str, int], ca.Function] = {}
        self._maps: dict[tuple[str, int, int], ca.Function] = {}
        self._compiled: dict[tuple[str, int], BatchFunction] = {}

    @property
    def steering_ratio(self) -> float:
        """The car's steering ratio (``params.steering_ratio``)."""
        return self.params.steering_ratio

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the compiled CasADi functions (rebuilt on first use)."""
        state = self.__dict__.copy()
        state["_steps"], state["_maps"], state["_compiled"] = {}, {}, {}
        return state

    # ------------------------------------------------------------------ integration
    def _substeps(self, dt: float) -> int:
        return max(1, math.ceil(dt / self.params.substep - 1e-9))

    def _rk4(self, x: Any, rate: Any, h: Any, n: int, lib: Any, kappa: Any, stack: Any) -> Any:
        def f(z: Any) -> Any:
            return stack(pacejka_ode(z, rate, kappa(z[2]), self.dynamics_params, self.v_x, lib))

        for _ in range(n):
            k1 = f(x)
            k2 = f(x + (0.5 * h) * k1)
            k3 = f(x + (0.5 * h) * k2)
            k4 = f(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        return x

    def _symbolic_step(self, action: str, n: int) -> tuple[Any, Any, Any, Any]:
        """CasADi symbols ``(x, u, h)`` and ``x_next`` after ``n`` RK4 substeps of length ``h``
        (``action="delta"``: ``u`` replaces the commanded angle; ``"delta_rate"``: it is its rate)."""
        x = ca.SX.sym("x", len(INTERNAL_STATES))
        u = ca.SX.sym("u")
        h = ca.SX.sym("h")
        if action == "delta":
            x0 = ca.vertcat(x[:5], u, x[6:])
            rate: float | ca.SX = 0.0
        else:
            x0, rate = x, u
        xn = self._rk4(x0, rate, h, n, ca, self.track.kappa_casadi, lambda rows: ca.vertcat(*rows))
        return x, u, h, xn

    def _step_function(self, action: str, n: int, batch: int) -> ca.Function:
        """CasADi ``(x, u, h) -> x_next``: ``n`` RK4 substeps of length ``h``, mapped."""
        key = (action, n, batch)
        if key not in self._maps:
            if (action, n) not in self._steps:
                x, u, h, xn = self._symbolic_step(action, n)
                self._steps[(action, n)] = ca.Function(
                    f"pacejka_{action}_{n}", [x, u, h], [xn], ["x", "u", "h"], ["x_next"]
                )
            self._maps[key] = self._steps[(action, n)].map(batch)
        return self._maps[key]

    def _substep_function(self, action: str, n: int) -> BatchFunction:
        """One RK4 substep ``(x, u, h) -> x_next`` compiled to C and applied ``n`` times per
        sample (:mod:`mpcil.native.casadi_c`): the same operations as :meth:`_step_function`'s ``n``
        chained substeps, so the same numbers bit for bit."""
        key = (action, n)
        if key not in self._compiled:
            x, u, h, xn = self._symbolic_step(action, 1)
            fn = ca.Function(
                f"pacejka_{action}_substep",
                [x, u, h],
                [ca.densify(xn)],
                ["x", "u", "h"],
                ["x_next"],
            )
            self._compiled[key] = BatchFunction(fn, iterate=n, threads=self.threads)
        return self._compiled[key]

    def _check_step_inputs(
        self, state: np.ndarray, u: np.ndarray, action: str, dt: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        self._check_action(action)
        state = self._as_state(state)
        u = self._as_controls(u, state.shape[0])
        dt = self._check_dt(dt)
        return state, u, dt

    # ------------------------------------------------------------------ Plant API
    def _as_state(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=float)
        if state.ndim != 2 or state.shape[1] != len(INTERNAL_STATES):
            raise ValueError(
                f"pacejka state must have shape (B, {len(INTERNAL_STATES)}) with columns "
                f"{INTERNAL_STATES} (build it with initial_state), got shape {state.shape}"
            )
        return state

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        """Internal state from observations: the actuator at rest on ``delta`` and the load transfer
        settled on the current ``a_y``.

        Args:
            s0: observations ``(beta, yaw_rate, sigma, d, phi, delta)`` (B, 6).

        Returns:
            The internal state (B, 8), columns ``INTERNAL_STATES``.

        Raises:
            ValueError: a wrong shape or non-finite values.
        """
        s0 = self._as_batch(s0, 6, "s0 (beta, yaw_rate, sigma, d, phi, delta)")
        if not np.all(np.isfinite(s0)):
            raise ValueError("s0 contains non-finite values")
        x = np.concatenate([s0, s0[:, 5:6], np.zeros((s0.shape[0], 1))], axis=1).T
        for _ in range(5):  # fixed point a_y_lt = a_y(a_y_lt); the coupling is weak
            x[7] = self._lateral_acceleration_rows(x)
        return np.ascontiguousarray(x.T)

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        """Advance ``dt`` s (any ``dt > 0``) with RK4 substeps of at most ``params.substep`` s.

        ``action="delta"``: the commanded angle jumps to ``u`` and is held; ``"delta_rate"``: the
        commanded angle ramps at ``u`` rad/s. The actuator moves the wheel towards the command.

        Args:
            state: internal states (B, 8).
            u: controls (B,): rad or rad/s.
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, 8).

        Raises:
            ValueError: a bad state shape, non-finite controls, an unknown action or ``dt <= 0``.
        """
        state, u, dt = self._check_step_inputs(state, u, action, dt)
        b = state.shape[0]
        n = self._substeps(dt)
        fn = self._substep_function(action, n)
        if fn.compiled():
            return fn(state, u, dt / n)[0]
        h = np.full((1, b), dt / n)
        x = state.T
        chunks = [self.CHUNK] * (n // self.CHUNK) + ([n % self.CHUNK] if n % self.CHUNK else [])
        for m in chunks:
            x = self._step_function(action, m, b)(x, u[None, :], h)
        return np.ascontiguousarray(np.asarray(x).reshape(len(INTERNAL_STATES), b).T)

    def stepper(
        self, action: str, batch: int, dt: float = DT
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """:meth:`step` for one action and batch as a rollout calls it every step (see
        :meth:`Plant.stepper`): the compiled substeps called on buffers prepared once
        (:meth:`mpcil.native.casadi_c.BatchFunction.for_batch`); the controls are still checked finite
        every step, and a state of another shape is refused by the copy.

        Args:
            action: ``"delta"`` or ``"delta_rate"``.
            batch: samples per call.
            dt: step length (s).

        Returns:
            ``step(state, u) -> next state``.
        """
        action, dt = self._check_action(action), self._check_dt(dt)
        if type(self).step is not PacejkaPlant.step:  # a subclass steps otherwise
            return super().stepper(action, batch, dt)
        n = self._substeps(dt)
        call = self._substep_function(action, n).for_batch(batch, {2: dt / n})
        if call is None:
            return super().stepper(action, batch, dt)
        isfinite = np.isfinite

        def step(state: np.ndarray, u: np.ndarray) -> np.ndarray:
            if not isfinite(u).all():
                raise ValueError("u contains non-finite values")
            return call(state, u)

        return step

    def step_numpy(
        self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT
    ) -> np.ndarray:
        """The same RK4 step in plain numpy (reference for :meth:`step`; slower).

        Args:
            state: internal states (B, 8).
            u: controls (B,).
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, 8).
        """
        state, u, dt = self._check_step_inputs(state, u, action, dt)
        x = state.T.copy()
        rate = np.zeros_like(u) if action == "delta" else u
        if action == "delta":
            x[5] = u
        n = self._substeps(dt)
        out = self._rk4(x, rate, dt / n, n, np, self.track.kappa, np.stack)
        return np.ascontiguousarray(out.T)

    def observe(self, state: np.ndarray) -> np.ndarray:
        """See :meth:`Plant.observe`.

        Args:
            state: internal states (B, 8).

        Returns:
            The first six columns (B, 6), the command as ``delta``.
        """
        return self._as_state(state)[:, :6].copy()

    def wheel_angle(self, state: np.ndarray) -> np.ndarray:
        """Actual road-wheel angle after the actuator.

        Args:
            state: internal states (B, 8).

        Returns:
            The angle (B,) in rad.
        """
        return self._as_state(state)[:, 6].copy()

    def _lateral_acceleration_rows(self, x: np.ndarray) -> np.ndarray:
        fyf, fyr, _ = axle_forces(x, self.dynamics_params, self.v_x, np)
        return (fyf + fyr) / self.params.mass

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        """``a_y = (Fy_front cos(delta) + Fy_rear) / m`` at the current state.

        Args:
            state: internal states (B, 8).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """
        return self._lateral_acceleration_rows(self._as_state(state).T)

    def describe(self) -> dict:
        """Name, speed and every plant parameter.

        Returns:
            A flat mapping of plain values.
        """
        return {"name": self.name, "v_x": self.v_x, **self.params.as_dict()}
