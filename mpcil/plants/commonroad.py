"""``plant=commonroad``: the high-fidelity third-party black box, the multi-body model (MB) of
the BSD-licensed ``commonroad-vehicle-models`` package (Althoff & Wuersching, "CommonRoad:
Vehicle Models", 2020): 29 states with sprung and unsprung masses, roll, pitch, suspension and
tyre compliance, wheel spin and combined-slip magic-formula tyres.

mpcil puts it behind a steering servo (its steering-rate input tracks the commanded road-wheel
angle: ``ddelta/dt = (delta_cmd - delta) / steer_lag``, limited by the package's own steering
constraints) and a PI speed loop (its acceleration input holds ``v_x``), integrates it with RK4
substeps, and converts its global pose to Frenet coordinates with the track (a local projection
near the previous ``sigma``). The package's right-hand side is scalar Python; mpcil steps its
array port (:mod:`mpcil.plants.mb_dynamics`) over the whole batch at once: one RK4 substep as a
CasADi function compiled to C, 4 samples per AVX2 instruction (:mod:`mpcil.native.casadi_simd`; else
CasADi's scalar C, :mod:`mpcil.native.casadi_c`), and applied to every sample in one call,
or CasADi's virtual machine without a compiler; :meth:`CommonRoadPlant.step_numpy` is the same
step in numpy and :meth:`CommonRoadPlant.step_scalar` the package's own function sample by sample
(the references of the tests).

One change to the package's tyre set: its lateral magic formula multiplies the offsets ``p_hy1``
and ``p_vy1`` by ``sign(camber)``, so the lateral force jumps when the camber crosses zero, which
it does all the time when driving straight; at 50 km/h this sustains a 0.7 Hz roll and lateral
limit cycle of about +-0.3 m/s^2 (measured). mpcil sets both offsets to 0 (the smooth
camber terms ``p_hy3``, ``p_vy3`` stay); ``tyre_offsets=True`` keeps the package's values.

Internal state, one row per sample: ``(sigma, delta_cmd, speed_error_integral, *mb_state)``.
"""

from __future__ import annotations

import inspect
import math
from typing import Any, Callable

import casadi as ca
import numpy as np

from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X
from mpcil.native.casadi_c import BatchFunction, check_threads
from mpcil.native.casadi_simd import batch_function
from mpcil.plants.base import Plant
from mpcil.plants.mb_dynamics import CASADI as MB_CASADI
from mpcil.plants.mb_dynamics import N_MB, WHEEL_SPEEDS, init_mb_rows, mb_rhs
from mpcil.plants.mb_dynamics import NUMPY as MB_NUMPY

VEHICLES = {"ford_escort": 1, "bmw_320i": 2, "vw_vanagon": 3}
"""The package's parameter sets for passenger cars (``parameters_vehicle<id>``)."""

MAX_SUBSTEP = 0.005
FRENET_ITERATIONS = 2
"""Newton iterations of the Frenet projection after a step (started at the previous sigma)."""
_HEAD = 3  # sigma, delta_cmd, speed error integral
# MB states kept from a settled straight run when a car is placed (suspension, wheels, compliance)
_SETTLED = [6, 7, 8, 9, 11, 12, 13, 14, 16, 17, 18, 19, 21, 22, 23, 24, 25, 26, 27, 28]


def _import_commonroad() -> tuple[Callable, Callable, Callable]:
    try:
        from vehiclemodels.init_mb import init_mb
        from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
        from vehiclemodels.vehicle_parameters import setup_vehicle_parameters
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "plant=commonroad needs the 'commonroad-vehicle-models' package; install the extra "
            "with `pip install mpcil[plants]` (or `pip install commonroad-vehicle-models`)"
        ) from err
    return init_mb, vehicle_dynamics_mb, setup_vehicle_parameters


def _package_version() -> str:
    """The installed ``commonroad-vehicle-models`` (its parameter files are read at run time;
    the port follows 3.0.2's equations, checked against the installed package by the tests)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("commonroad-vehicle-models")
    except PackageNotFoundError:  # pragma: no cover - importable but not installed as a dist
        return "unknown"


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _check_options(
    v_x: float,
    vehicle: str,
    steer_lag: float,
    substep: float,
    steering_ratio: float,
    threads: Any,
) -> None:
    """Raise ``ValueError`` naming the first impossible option of :class:`CommonRoadPlant`."""
    check_threads(threads, "commonroad ")
    if vehicle not in VEHICLES:
        raise ValueError(f"unknown vehicle {vehicle!r}; accepted: {', '.join(VEHICLES)}")
    for what, value in (
        ("v_x", v_x),
        ("steer_lag", steer_lag),
        ("substep", substep),
        ("steering_ratio", steering_ratio),
    ):
        if not value > 0:
            raise ValueError(f"{what} must be > 0, got {value}")
    if substep > MAX_SUBSTEP:
        raise ValueError(
            f"substep must be <= {MAX_SUBSTEP} s (RK4 on the MB model is unstable near "
            f"0.01 s), got {substep}"
        )


class CommonRoadPlant(Plant):
    """CommonRoad's multi-body model as the black box ``F``.

    Args:
        track: the road.
        v_x: speed held by the speed loop (m/s, body longitudinal velocity).
        vehicle: one of ``VEHICLES`` (default the Ford Escort, the package's C-segment car).
        steer_lag: time constant (s) of the steering servo.
        speed_gains: ``(k_p, k_i)`` of the PI speed loop (1/s, 1/s^2).
        substep: largest RK4 substep (s), at most ``MAX_SUBSTEP``: the MB model's stiff
            suspension and tyre modes put RK4 at its stability edge near 0.01 s; 0.005 s agrees
            with 0.001 s to 3e-6 m/s^2 in a_y.
        steering_ratio: steering-wheel / road-wheel angle (only used by SRR).
        tyre_offsets: keep the package's ``p_hy1``, ``p_vy1`` (see the module docstring).
        threads: threads a batch's RK4 substeps are split over (contiguous row ranges, the same
            results as 1 bit for bit); default 2 like the qp backend. Not in :meth:`describe`,
            which lists what changes the numbers.
        simd: evaluate the substep 4 samples per AVX2 instruction with glibc's vector math
            (:mod:`mpcil.native.casadi_simd`; a sample's share of a batch costs 2.5 x less CPU, a
            batch of one 1.3 x more, docs/plants.md) where the host has AVX2 and libmvec;
            ``False``: CasADi's scalar C. The two differ in the last bits (libmvec's functions
            are within 4 ulp, not 1), like the virtual machine does; as the choice of compiled
            or VM code it is not in :meth:`describe`.
    """

    name = "commonroad"

    def __init__(
        self,
        track: Track,
        v_x: float = V_X,
        vehicle: str = "ford_escort",
        steer_lag: float = 0.05,
        speed_gains: tuple[float, float] = (2.0, 1.0),
        substep: float = 0.005,
        steering_ratio: float = 15.0,
        tyre_offsets: bool = False,
        threads: int = 2,
        simd: bool = True,
    ) -> None:
        super().__init__(track, v_x)
        _check_options(
            v_x=self.v_x,
            vehicle=vehicle,
            steer_lag=steer_lag,
            substep=substep,
            steering_ratio=steering_ratio,
            threads=threads,
        )
        _, _, setup = _import_commonroad()
        self.vehicle = vehicle
        self.p = setup(vehicle_id=VEHICLES[vehicle])  # a fresh object, ours to modify
        self.tyre_offsets = bool(tyre_offsets)
        if not self.tyre_offsets:
            self.p.tire.p_hy1 = 0.0
            self.p.tire.p_vy1 = 0.0
        self.steer_lag = float(steer_lag)
        self.speed_gains = (float(speed_gains[0]), float(speed_gains[1]))
        self.substep = float(substep)
        self.threads = int(threads)
        self.simd = bool(simd)
        self._steering_ratio = float(steering_ratio)
        self._symbolic: dict[str, ca.Function] = {}
        self._compiled: dict[Any, BatchFunction] = {}
        self._settled = self._settle()

    @classmethod
    def check_options(cls, **options: Any) -> None:
        """Check the constructor's options without building the plant (no compile, no settle):
        the config check of a sweep calls it before any job is launched.

        Args:
            **options: the constructor's keyword arguments but ``track`` (defaults filled in).

        Raises:
            TypeError: an unknown option.
            ValueError: an impossible value, named with what is accepted.
        """
        bound = inspect.signature(cls.__init__).bind(None, None, **options)
        bound.apply_defaults()
        values = dict(bound.arguments)
        _check_options(
            v_x=values["v_x"],
            vehicle=values["vehicle"],
            steer_lag=values["steer_lag"],
            substep=values["substep"],
            steering_ratio=values["steering_ratio"],
            threads=values["threads"],
        )

    @property
    def steering_ratio(self) -> float:
        """Steering-wheel angle over road-wheel angle (the ``steering_ratio`` option)."""
        return self._steering_ratio

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the compiled substeps (rebuilt on first use)."""
        state = self.__dict__.copy()
        state["_symbolic"], state["_compiled"] = {}, {}
        return state

    # ------------------------------------------------------------------ dynamics
    def _rhs_rows(self, z: Any, rate: Any, lib: Any) -> list[Any]:
        """Time derivatives of the internal state rows ``z`` (``_HEAD + N_MB`` rows): the servo
        sets the MB steering rate, the PI loop its acceleration (``lib``: numpy or CasADi)."""
        mb = z[_HEAD:]
        steer_rate = (z[1] - mb[2]) / self.steer_lag
        accel = self.speed_gains[0] * (self.v_x - mb[3]) + self.speed_gains[1] * z[2]
        f = mb_rhs(mb, [steer_rate, accel], self.p, lib)
        return [0.0, rate, self.v_x - mb[3], *f]

    def _symbolic_substep(self, action: str) -> ca.Function:
        """One RK4 substep ``(z, u, h) -> z_next`` in CasADi (``action="delta"``: ``u`` is the
        held command; ``"delta_rate"``: the command's rate), wheel speeds kept >= 0."""
        z = ca.SX.sym("z", _HEAD + N_MB)
        u = ca.SX.sym("u")
        h = ca.SX.sym("h")
        if action == "delta":
            z0, rate = ca.vertcat(z[0], u, z[2:]), ca.SX(0.0)
        else:
            z0, rate = z, u

        def f(x: Any) -> Any:
            return ca.vertcat(*self._rhs_rows(ca.vertsplit(x), rate, MB_CASADI))

        k1 = f(z0)
        k2 = f(z0 + 0.5 * h * k1)
        k3 = f(z0 + 0.5 * h * k2)
        k4 = f(z0 + h * k3)
        zn = z0 + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        rows = ca.vertsplit(zn)
        for i in range(_HEAD + WHEEL_SPEEDS.start, _HEAD + WHEEL_SPEEDS.stop):
            rows[i] = ca.fmax(rows[i], 0.0)
        z_next = ca.cse(ca.densify(ca.vertcat(*rows)))  # shared subexpressions computed once
        name = f"commonroad_{self.vehicle}_{action}_substep"
        return ca.Function(name, [z, u, h], [z_next], ["z", "u", "h"], ["z_next"])

    def _substep_function(self, action: str, n: int) -> BatchFunction:
        """The RK4 substep compiled to C and applied ``n`` times per sample, the batch split over
        ``threads`` (or run in CasADi's virtual machine without a compiler: the same numbers to rounding)."""
        key = (action, n)
        if key not in self._compiled:
            if action not in self._symbolic:
                self._symbolic[action] = self._symbolic_substep(action)
            self._compiled[key] = batch_function(
                self._symbolic[action], iterate=n, threads=self.threads, simd=self.simd
            )
        return self._compiled[key]

    def _substeps(self, dt: float) -> int:
        return max(1, math.ceil(dt / self.substep - 1e-9))

    def _advance(self, state: np.ndarray, u: np.ndarray, action: str, dt: float) -> np.ndarray:
        """``state`` (B, n) after ``dt`` s of RK4 substeps, the whole batch in one call."""
        n = self._substeps(dt)
        out = self._substep_function(action, n)(state, u, dt / n)[0]
        if not np.all(np.isfinite(out)):
            raise FloatingPointError("the commonroad MB model diverged (non-finite state)")
        return out

    def _settle(self, seconds: float = 3.0) -> np.ndarray:
        """MB state after driving straight at ``v_x`` until suspension and wheels settle."""
        mb0 = init_mb_rows(0.0, 0.0, 0.0, self.v_x, 0.0, 0.0, 0.0, self.p)
        z = np.concatenate([[0.0, 0.0, 0.0], mb0.ravel()])[None, :]
        return self._advance(z, np.zeros(1), "delta", seconds)[0, _HEAD:]

    # ------------------------------------------------------------------ Plant API
    def _as_state(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=float)
        if state.ndim != 2 or state.shape[1] != _HEAD + N_MB:
            raise ValueError(
                f"commonroad state must have shape (B, {_HEAD + N_MB}) = (sigma, delta_cmd, "
                f"speed integral, 29 MB states) (build it with initial_state), got {state.shape}"
            )
        return state

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        """Place the car at the observed pose with body longitudinal speed ``v_x``, suspension and
        wheels as on a settled straight run.

        Args:
            s0: observations ``(beta, yaw_rate, sigma, d, phi, delta)`` (B, 6).

        Returns:
            The internal states (B, 3 + 29): sigma, the commanded angle, the speed controller's
            integral, then the multi-body model's 29 states.

        Raises:
            ValueError: a wrong shape or non-finite values.
        """
        s0 = self._as_batch(s0, 6, "s0 (beta, yaw_rate, sigma, d, phi, delta)")
        if not np.all(np.isfinite(s0)):
            raise ValueError("s0 contains non-finite values")
        beta, r, sigma, d, phi, delta = s0.T
        x, y = self.track.to_cartesian(sigma, d)
        yaw = self.track.heading(sigma) + phi
        mb = init_mb_rows(x, y, delta, self.v_x / np.cos(beta), yaw, r, beta, self.p).T
        mb[:, _SETTLED] = self._settled[_SETTLED]
        head = np.stack([sigma, delta, np.zeros_like(sigma)], axis=1)
        return np.ascontiguousarray(np.concatenate([head, mb], axis=1))

    def _check_step_inputs(
        self, state: np.ndarray, u: np.ndarray, action: str, dt: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        self._check_action(action)
        state = self._as_state(state)
        u = self._as_controls(u, state.shape[0])
        return state, u, self._check_dt(dt)

    def _with_frenet(self, out: np.ndarray, previous: np.ndarray) -> np.ndarray:
        mb = out[:, _HEAD:]
        # two Newton steps from the previous foot point: over a lap at 0.1 s steps they agree
        # with four to 1.4e-12 m in sigma and d (one step: 8e-6 m)
        out[:, 0], _ = self.track.to_frenet(
            mb[:, 0], mb[:, 1], sigma_guess=previous[:, 0], iterations=FRENET_ITERATIONS
        )
        return out

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        """Advance ``dt`` s; ``action="delta"`` holds the command ``u``, ``"delta_rate"`` ramps it at
        ``u`` rad/s; the servo drives the road wheels towards the command. The whole batch is stepped
        at once (compiled RK4 substeps of at most ``substep`` s), then sigma is found again by
        projecting the position on the road.

        Args:
            state: internal states (B, 32).
            u: controls (B,): rad or rad/s.
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, 32).

        Raises:
            ValueError: a bad state shape, non-finite controls, an unknown action or ``dt <= 0``.
        """
        state, u, dt = self._check_step_inputs(state, u, action, dt)
        return self._with_frenet(self._advance(state, u, action, dt), state)

    def step_numpy(
        self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT
    ) -> np.ndarray:
        """The same step with the right-hand side in numpy over the batch (a reference).

        Args:
            state: internal states (B, 32).
            u: controls (B,).
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, 32).
        """
        state, u, dt = self._check_step_inputs(state, u, action, dt)
        z = state.T.copy()
        rate = np.zeros_like(u) if action == "delta" else u
        if action == "delta":
            z[1] = u
        n = self._substeps(dt)
        h = dt / n

        def f(x: np.ndarray) -> np.ndarray:
            return np.stack(np.broadcast_arrays(*self._rhs_rows(x, rate, MB_NUMPY)))

        with np.errstate(divide="ignore", invalid="ignore"):  # unselected branches only
            for _ in range(n):
                k1 = f(z)
                k2 = f(z + 0.5 * h * k1)
                k3 = f(z + 0.5 * h * k2)
                k4 = f(z + h * k3)
                z = z + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
                wheels = slice(_HEAD + WHEEL_SPEEDS.start, _HEAD + WHEEL_SPEEDS.stop)
                z[wheels] = np.maximum(z[wheels], 0.0)
        return self._with_frenet(np.ascontiguousarray(z.T), state)

    def step_scalar(
        self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT
    ) -> np.ndarray:
        """The same step with the package's own scalar ``vehicle_dynamics_mb``, one sample after the
        other (the reference of the tests; about 4 s per sample and lap).

        Args:
            state: internal states (B, 32).
            u: controls (B,).
            action: ``"delta"`` or ``"delta_rate"``.
            dt: step length (s).

        Returns:
            The next internal states (B, 32).
        """
        state, u, dt = self._check_step_inputs(state, u, action, dt)
        _, vehicle_dynamics_mb, _ = _import_commonroad()
        n = self._substeps(dt)
        h = dt / n

        def f(z: np.ndarray, rate: float) -> np.ndarray:
            mb = z[_HEAD:].tolist()
            steer_rate = (z[1] - mb[2]) / self.steer_lag
            accel = self.speed_gains[0] * (self.v_x - mb[3]) + self.speed_gains[1] * z[2]
            rhs = vehicle_dynamics_mb(mb, [float(steer_rate), float(accel)], self.p)
            return np.array([0.0, rate, self.v_x - mb[3], *rhs])

        out = state.copy()
        for i in range(state.shape[0]):
            z = state[i].copy()
            if action == "delta":
                z[1], rate = u[i], 0.0
            else:
                rate = float(u[i])
            for _ in range(n):
                k1 = f(z, rate)
                k2 = f(z + 0.5 * h * k1, rate)
                k3 = f(z + 0.5 * h * k2, rate)
                k4 = f(z + h * k3, rate)
                z = z + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
                z[_HEAD + 23 : _HEAD + 27] = np.maximum(z[_HEAD + 23 : _HEAD + 27], 0.0)
            out[i] = z
        return self._with_frenet(out, state)

    def observe(self, state: np.ndarray) -> np.ndarray:
        """The policy's observation of the multi-body state (see :meth:`Plant.observe`).

        Args:
            state: internal states (B, 32).

        Returns:
            ``(beta, yaw_rate, sigma, d, phi, delta)`` (B, 6): side slip from the body velocities,
            d and phi about the road at the state's sigma, ``delta`` the command.
        """
        state = self._as_state(state)
        mb = state[:, _HEAD:]
        # sigma is the foot point found by initial_state / step: project once for d
        sigma = state[:, 0].copy()
        cx, cy = self.track.to_cartesian(sigma, 0.0)
        psi = self.track.heading(sigma)
        d = -(mb[:, 0] - cx) * np.sin(psi) + (mb[:, 1] - cy) * np.cos(psi)
        beta = np.arctan2(mb[:, 10], mb[:, 3])
        phi = _wrap(mb[:, 4] - psi)
        return np.stack([beta, mb[:, 5], sigma, d, phi, state[:, 1]], axis=1)

    def wheel_angle(self, state: np.ndarray) -> np.ndarray:
        """Actual road-wheel angle (the MB steering state, behind the servo).

        Args:
            state: internal states (B, 32).

        Returns:
            The angles (B,) in rad.
        """
        return self._as_state(state)[:, _HEAD + 2].copy()

    def speed(self, state: np.ndarray) -> np.ndarray:
        """Body longitudinal velocity.

        Args:
            state: internal states (B, 32).

        Returns:
            The speeds (B,) in m/s.
        """
        return self._as_state(state)[:, _HEAD + 3].copy()

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        """Lateral acceleration of the sprung mass in the body frame, ``dv_y/dt + r v_x``, from the
        MB model's own right-hand side (compiled on first use).

        Args:
            state: internal states (B, 32).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """
        state = self._as_state(state)
        if "a_y" not in self._compiled:
            z = ca.SX.sym("z", _HEAD + N_MB)
            a_y = self._lateral_acceleration_rows(ca.vertsplit(z), MB_CASADI)
            fn = ca.Function(f"commonroad_{self.vehicle}_a_y", [z], [ca.cse(a_y)], ["z"], ["a_y"])
            self._compiled["a_y"] = batch_function(fn, simd=self.simd)
        return self._compiled["a_y"](state)[0][:, 0]

    def lateral_acceleration_numpy(self, state: np.ndarray) -> np.ndarray:
        """:meth:`lateral_acceleration` in numpy (a reference).

        Args:
            state: internal states (B, 32).

        Returns:
            ``a_y`` (B,) in m/s^2.
        """
        z = self._as_state(state).T
        with np.errstate(divide="ignore", invalid="ignore"):  # unselected branches only
            return np.asarray(self._lateral_acceleration_rows(z, MB_NUMPY), dtype=float)

    def _lateral_acceleration_rows(self, z: Any, lib: Any) -> Any:
        f = self._rhs_rows(z, 0.0, lib)
        return f[_HEAD + 10] + z[_HEAD + 5] * z[_HEAD + 3]

    def describe(self) -> dict[str, Any]:
        """What the run logs about the plant (docs/plants.md).

        Returns:
            The model and package version, the vehicle, speed (m/s), servo lag (s), speed gains,
            substep (s), steering ratio, mass (kg), wheelbase (m), steering rate limit (rad/s) and
            tyre offsets.
        """
        return {
            "name": self.name,
            "v_x": self.v_x,
            "vehicle": self.vehicle,
            "model": "commonroad-vehicle-models multi-body (vehicle_dynamics_mb), array port",
            "package_version": _package_version(),
            "steer_lag": self.steer_lag,
            "speed_gains": list(self.speed_gains),
            "substep": self.substep,
            "steering_ratio": self._steering_ratio,
            "mass": float(self.p.m),
            "wheelbase": float(self.p.a + self.p.b),
            "steering_rate_limit": float(self.p.steering.v_max),
            "tyre_offsets": self.tyre_offsets,
        }
