"""A second synthetic human driver: the two-point visual control model (docs/human.md).

Salvucci & Gray (2004, "A two-point visual control model of steering", Perception 33) steer
from the visual angles of two points on the road ahead, a *near* point a fixed distance ahead
(lane keeping) and a *far* point (anticipation of the road's course):

    d delta / dt = k_far * d theta_far / dt + k_near * d theta_near / dt + k_int * theta_near

Here both points lie on the driver's preferred lateral position (a per-lap offset plus a slow
drift, as drawn by :class:`mpcil.human.driver.HumanDriver`), the near point ``near_distance`` m
ahead along the road, the far point ``far_time`` s ahead; the angles are measured from the car's
heading with the road's exact geometry. Control is **intermittent** (the ACT-R driver of
Salvucci 2006 applies the law once per cognitive cycle; intermittent control, Gawthrop et al.
2011): the law is applied in its discrete form at update instants ``t_j`` separated by
gamma-distributed intervals (mean ``update_interval``, coefficient of variation ``update_cv``),

    u_j = u_{j-1} + (k_far Delta theta_far + k_near Delta theta_near
          + k_int theta_near (t_j - t_{j-1})) (1 + s_m xi_j),        delta_cmd = u_j + s_a zeta_j

and the command is held in between. ``u`` is the steering the driver intends; ``s_m``
(``motor_noise``) is signal-dependent noise of each adjustment (Harris & Wolpert 1998), which
accumulates in ``u``; ``s_a`` (``steer_noise``) the error with which the hands hold the wheel at
``u`` (positional motor noise, van Beers et al. 2004), drawn anew at each update. The driver sees the car ``delay`` s late and the wheel follows
the command through a first-order neuromuscular lag ``tau_nm``. There is no internal model of
the car, no feed-forward steering and no explicit curve cutting (the far point's geometry
gives a cut of its own): a different structure from the Donges driver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpcil.core.track import Track
from mpcil.core.trajectory import Trajectory
from mpcil.core.vehicle import DT
from mpcil.human import laps
from mpcil.human.two_point_params import TwoPointParams
from mpcil.plants.base import Plant

INTERNAL_DT = 0.02
EDGE_SOFT = 0.4  # m, width of the zone in which the preferred position bends towards its limit
FAMILY = "two_point"


def edge_limit(x: np.ndarray, lane_width: float, margin: float) -> np.ndarray:
    """A preferred position softly limited to ``|d| < lane_width / 2 - margin``: the identity up
    to ``EDGE_SOFT`` m before the limit, then a tanh bend (drivers keep a margin to the lane
    line; Godthelp 1986).

    Args:
        x: preferred positions (m).
        lane_width: the lane's width (m).
        margin: the margin kept to the lane line (m).

    Returns:
        The limited positions (m).
    """
    b = lane_width / 2.0 - margin
    a = max(0.0, b - EDGE_SOFT)
    over = np.abs(x) > a
    return np.where(over, np.sign(x) * (a + (b - a) * np.tanh((np.abs(x) - a) / (b - a))), x)


def visual_angles(
    track: Track, obs: np.ndarray, lateral: np.ndarray, near: float, far: float
) -> tuple[np.ndarray, np.ndarray]:
    """Visual angles (rad, positive to the left) of the near and far points from the car's
    heading: the points at ``near`` and ``far`` m ahead along the road, ``lateral`` m from its
    centreline (beyond the road's end it continues straight).

    Args:
        track: the road.
        obs: plant observations (B, 6) (beta, yaw_rate, sigma, d, phi, delta).
        lateral: lateral positions (B,) of the two points (m).
        near: distance of the near point (m).
        far: distance of the far point (m).

    Returns:
        ``(theta_near, theta_far)``, each (B,).
    """
    sigma, d, phi = obs[:, 2], obs[:, 3], obs[:, 4]
    px, py = track.to_cartesian(sigma, d)
    heading = track.heading(sigma) + phi
    out = []
    for ahead in (near, far):
        qx, qy = track.to_cartesian(sigma + ahead, lateral)
        angle = np.arctan2(qy - py, qx - px) - heading
        out.append((angle + np.pi) % (2.0 * np.pi) - np.pi)
    return out[0], out[1]


@dataclass
class ControlState:
    """The two-point controller's memory, one entry per lap (B,): the angles and the time of
    the last update, the time of the next one, the intended steering, the held command, the
    wheel angle and the number of updates."""

    theta_near: np.ndarray
    theta_far: np.ndarray
    last: np.ndarray
    next: np.ndarray
    intended: np.ndarray
    command: np.ndarray
    wheel: np.ndarray
    updates: np.ndarray


class TwoPointDriver:
    """A stochastic two-point visual control driver on ``plant`` (module docstring).

    Args:
        plant: the black-box simulator the driver steers (``action="delta"``).
        params: driver parameters; ``None`` uses the calibrated set for this plant.
        internal_dt: simulation step (s); ``record_dt`` (0.1 s) must be a multiple of it.
        record_dt: recording step (s).
        gain: unused (the two-point driver has no model of its car); accepted so the
            calibration builds either family alike.
    """

    family = FAMILY

    def __init__(
        self,
        plant: Plant,
        params: TwoPointParams | None = None,
        internal_dt: float = INTERNAL_DT,
        record_dt: float = DT,
        gain: float | None = None,
    ) -> None:
        if params is None:
            from mpcil.human.params import calibrated_params

            params = calibrated_params(plant.name, plant_config=plant.describe(), family=FAMILY)
        if not isinstance(params, TwoPointParams):
            raise ValueError(
                f"the two_point driver takes TwoPointParams, got {type(params).__name__}"
            )
        self.params = params.validate()
        self.plant = plant
        self.track = plant.track
        ratio = record_dt / internal_dt
        if internal_dt <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"record_dt ({record_dt}) must be a positive integer multiple of "
                f"internal_dt ({internal_dt})"
            )
        if self.track.lane_width / 2.0 <= self.params.edge_margin:
            raise ValueError(
                f"edge_margin ({self.params.edge_margin} m) must be smaller than half "
                f"the lane width ({self.track.lane_width / 2.0} m)"
            )
        self.h = float(internal_dt)
        self.record_dt = float(record_dt)
        self.every = int(round(ratio))

    # ------------------------------------------------------------------ control
    def preferred(self, offset: np.ndarray) -> np.ndarray:
        """The preferred lateral position (m) for a per-lap offset plus drift ``offset``.

        Args:
            offset: m, per-lap offset plus drift (B,) (positive: left).

        Returns:
            ``offset`` bent softly to stay ``edge_margin`` inside the lane line (m), shape (B,).
        """
        return edge_limit(offset, self.track.lane_width, self.params.edge_margin)

    def angles(self, seen: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(theta_near, theta_far)`` of what the driver sees, the points on its preferred
        position.

        Args:
            seen: the observations the driver sees (B, 6), ``delay`` s old.
            offset: m, per-lap offset plus drift (B,).

        Returns:
            The visual angles (rad) of the near point (``near_distance`` m ahead) and of the far
            point (``v_x * far_time`` m ahead), each shape (B,) (Salvucci & Gray 2004).
        """
        p = self.params
        far = self.plant.v_x * p.far_time
        return visual_angles(self.track, seen, self.preferred(offset), p.near_distance, far)

    def start(self, seen: np.ndarray, offset: np.ndarray, wheel: np.ndarray) -> ControlState:
        """The controller at ``t = 0``: the first update is due, the command held at ``wheel``.

        Args:
            seen: the first observations the driver sees (B, 6).
            offset: m, per-lap offset plus drift (B,).
            wheel: rad, the road-wheel angle at the start (B,).

        Returns:
            The controller's memory: the current visual angles, update times at 0, the
            intended angle, command and wheel at ``wheel``, and no updates yet.
        """
        near, far = self.angles(seen, offset)
        b = seen.shape[0]
        return ControlState(
            near,
            far,
            np.zeros(b),
            np.zeros(b),
            wheel.copy(),
            wheel.copy(),
            wheel.copy(),
            np.zeros(b, int),
        )

    def control(
        self,
        state: ControlState,
        t: float,
        seen: np.ndarray,
        offset: np.ndarray,
        interval: np.ndarray,
        motor: np.ndarray,
        steer: np.ndarray,
    ) -> np.ndarray:
        """One internal step at time ``t``: the laps whose update is due apply the discrete
        two-point law (module docstring) to what they see, then the wheel follows the command
        through the neuromuscular lag.

        Args:
            state: the controller's memory (updated in place).
            t: time (s).
            seen: the observations the driver sees (B, 6), ``delay`` s old.
            offset: per-lap preferred offset plus drift (B,) (m).
            interval: the interval to the next update for a lap updating now (B,) (s).
            motor: standard normal draws of the motor noise (B,).
            steer: standard normal draws of the steering noise (B,).

        Returns:
            The wheel angle (B,) (rad) over the step.
        """
        p = self.params
        due = t >= state.next - 1e-9
        if due.any():
            near, far = self.angles(seen[due], offset[due])
            elapsed = t - state.last[due]
            change = (
                p.k_far * (far - state.theta_far[due])
                + p.k_near * (near - state.theta_near[due])
                + p.k_int * near * elapsed
            )
            state.intended[due] += change * (1.0 + p.motor_noise * motor[due])
            state.command[due] = state.intended[due] + p.steer_noise * steer[due]
            state.theta_near[due], state.theta_far[due] = near, far
            state.last[due] = t
            state.next[due] = t + interval[due]
            state.updates[due] += 1
        state.wheel += (1.0 - np.exp(-self.h / p.tau_nm)) * (state.command - state.wheel)
        return state.wheel

    def intervals(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Gamma-distributed update intervals (s): mean ``update_interval``, coefficient of
        variation ``update_cv`` (0: regular), at least one internal step.

        Args:
            rng: the laps' random generator.
            shape: shape of the draws (e.g. steps x laps).

        Returns:
            The intervals (s), each at least the internal step ``h``.
        """
        p = self.params
        if p.update_cv == 0:
            raw = np.full(shape, p.update_interval)
        else:
            k = 1.0 / p.update_cv**2
            raw = rng.standard_gamma(k, size=shape) * p.update_interval / k
        return np.maximum(raw, self.h)

    def shadow(self, obs0: np.ndarray, n_steps: int) -> "TwoPointShadow":
        """This driver in shadow mode (DAgger's labeller): :class:`TwoPointShadow`.

        Args:
            obs0: the observations where the shadow starts (B, 6).
            n_steps: the internal steps it will be asked for (a positive integer).

        Returns:
            A noise-free copy of this driver's control that labels the states a policy visits.
        """
        return TwoPointShadow(self, obs0, n_steps)

    # ------------------------------------------------------------------ driving
    def drive(
        self, n_laps: int = 10, seed: int = 0, progress: bool = False, max_time: float | None = None
    ) -> list[Trajectory]:
        """Drive ``n_laps`` independent laps (batched) from ``sigma = 0`` to the road's end.

        The per-lap offsets are drawn by stratified sampling (each lap's offset is marginally
        ``N(offset_mean, offset_std)``, the strata spread them evenly over the laps) and the
        drift is the smoothed Ornstein-Uhlenbeck process of :class:`HumanDriver`, the same
        population of preferred positions.

        Args:
            n_laps: laps to drive.
            seed: seed of the driver's randomness.
            progress: show a tqdm bar.
            max_time: longest simulated time (s); default 1.25 lap times + 5 s.

        Returns:
            One :class:`Trajectory` per lap at ``record_dt``, ``action`` = recorded delta.
        """
        p, h, b = self.params, self.h, int(n_laps)
        length, v = self.track.length, self.plant.v_x
        horizon, n_max = laps.time_limit(n_laps, length, v, h, max_time)
        rng = np.random.default_rng(seed)
        lap_offset, wander, wander_drive = laps.draw_population(rng, p, b)
        wander_noise = rng.standard_normal((n_max, b))
        intervals = self.intervals(rng, (n_max, b))
        motor_noise = rng.standard_normal((n_max, b))
        steer_noise = rng.standard_normal((n_max, b))
        drift = laps.Wander(p, h)
        n_delay = int(round(p.delay / h))

        s0 = np.zeros((b, 6))
        s0[:, 3] = self.preferred(lap_offset + wander)
        state = self.plant.initial_state(s0)
        obs = self.plant.observe(state)
        history = np.repeat(obs[None], n_delay + 1, axis=0)
        ctl = self.start(obs, lap_offset + wander, np.zeros(b))
        records: list[np.ndarray] = []
        bar = laps.Progress(progress, length, f"two-point laps x{b}")
        for k in range(n_max):
            seen = history[(k - n_delay) % (n_delay + 1)] if n_delay else obs
            j = np.minimum(ctl.updates, n_max - 1)
            cols = np.arange(b)
            delta = self.control(
                ctl,
                k * h,
                seen,
                lap_offset + wander,
                intervals[j, cols],
                motor_noise[j, cols],
                steer_noise[j, cols],
            )
            if k % self.every == 0:
                a_y = self.plant.lateral_acceleration(state)
                records.append(np.column_stack([obs[:, :5], delta, a_y]))
                if np.all(obs[:, 2] >= length):
                    break
            state = self.plant.step(state, delta, "delta", dt=h)
            obs = self.plant.observe(state)
            if n_delay:
                history[(k + 1) % (n_delay + 1)] = obs
            _, wander_drive = drift.step(wander, wander_drive, wander_noise[k])
            bar.update(k, obs[:, 2])
        bar.close()
        data = laps.stack_records(records, length, horizon, "two_point driver", p)
        return [
            self._trajectory(data[i], i, seed, lap_offset[i], int(ctl.updates[i])) for i in range(b)
        ]

    def _trajectory(
        self, rec: np.ndarray, lap: int, seed: int, offset: float, updates: int
    ) -> Trajectory:
        meta = {
            "source": "synthetic",
            "driver": FAMILY,
            "lap": lap,
            "seed": seed,
            "plant": self.plant.name,
            "lap_offset": float(offset),
            "n_updates": updates,
        }
        return laps.lap_trajectory(rec, self.track, self.plant, self.record_dt, meta)


class TwoPointShadow:
    """A noise-free copy of ``driver`` that perceives a car it does not steer (DAgger's labels).

    The definition of :class:`mpcil.human.shadow.ShadowDriver` for this family: from the start
    of a rollout the controller's memory (what it has seen over its delay, the angles of its
    last update, the intended steering, the wheel behind the neuromuscular lag) is propagated
    along the car's trajectory, perceiving the car's true observation at every internal step as
    :meth:`TwoPointDriver.drive` does; noise-free: updates at regular ``update_interval``s, no
    motor or steering noise, the preferred position at ``offset_mean`` without drift. On the
    driver's own noise-free lap the labels are the lap's actions.

    Args:
        driver: the two-point driver.
        obs0: observations (B, 6) at the start; the wheel starts at their ``delta`` column.
        n_steps: internal steps that will be perceived.
    """

    def __init__(self, driver: TwoPointDriver, obs0: np.ndarray, n_steps: int) -> None:
        obs0 = laps.shadow_start(obs0, n_steps)
        p = driver.params
        self.driver, self.n_max, self.k = driver, int(n_steps), 0
        b = obs0.shape[0]
        self.n_delay = int(round(p.delay / driver.h))
        self.history = np.repeat(obs0[None], self.n_delay + 1, axis=0)
        self.offset = np.full(b, p.offset_mean)
        self.interval = np.full(b, max(p.update_interval, driver.h))
        self.zeros = np.zeros(b)
        self.state = driver.start(obs0, self.offset, obs0[:, 5])

    def perceive(self, obs: np.ndarray) -> np.ndarray:
        """One internal step: see ``obs`` (B, 6) (the car now; the driver acts on what it saw
        ``delay`` s ago) and return the wheel angle (B,) it commands over the step.

        Args:
            obs: the plant's observations now, shape (B, 6).

        Returns:
            The commanded road-wheel angle (rad) per lap, shape (B,).

        Raises:
            RuntimeError: called more often than the ``n_steps`` it was sized for.
        """
        if self.k >= self.n_max:
            raise RuntimeError(f"the shadow driver was sized for {self.n_max} internal steps")
        k, n = self.k, self.n_delay
        if n:
            if k > 0:  # drive() stores the observation after stepping at (k + 1) % (n + 1)
                self.history[k % (n + 1)] = obs
            seen = self.history[(k - n) % (n + 1)]
        else:
            seen = obs
        wheel = self.driver.control(
            self.state, k * self.driver.h, seen, self.offset, self.interval, self.zeros, self.zeros
        )
        self.k += 1
        return wheel.copy()
