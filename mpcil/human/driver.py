"""The synthetic human driver that produces the demonstrations (paper sec. 4.1).

A stochastic lane-keeping driver built from the driver-modelling literature (docs/human.md):

* **Two-level steering** (Donges 1978): an *anticipatory* open-loop part that steers the
  curvature of the preferred path previewed over the next ``far_time`` seconds (the far point,
  Salvucci & Gray 2004), ``delta_ff = G * mean(kappa_path)``, plus a *compensatory* part of
  discrete corrections. ``G`` is the car's steady-state steering gain (the driver knows its car).
* **Intermittent corrections from an evidence accumulator** (Markkula et al. 2018). The driver
  predicts, with an internal model of its car, the lateral error from its preferred path
  ``anticipation`` seconds ahead (counting the corrections already launched); the prediction is
  accumulated, ``dA = (k_A e - lambda A) dt + s_A dW`` (``lambda``: leak, which makes small errors
  tolerable: satisficing, Boer 1999); when ``|A| >= 1`` a correction is launched, ``A`` is reset
  and held at 0 for a ``refractory`` period.
* **Pulse corrections** (the pulse control model of Zhang et al. 2018): a correction is a
  heading pulse (a raised-cosine wheel-angle pulse, duration ``pulse_duration``:
  a change of course) plus a lateral pulse (a smooth zero-area wheel-angle doublet, duration
  ``lateral_pulse``: a shift of lateral position); the steering *rate* of each is a sequence of
  bell-shaped lobes (Benderius & Markkula 2014). Their amplitudes null ``correction_gain`` times
  the predicted course and lateral errors at the end of the pulses, with signal-dependent motor
  noise ``(1 + s_m xi)`` (Harris & Wolpert 1998).
* The internal model is the car's measured response (course ``phi + beta`` and ``d``) to a
  steering impulse, like ``G`` (:class:`CarResponse`).
* A **perception-action delay** ``delay`` (the driver sees the state that many seconds late) and a
  first-order **neuromuscular lag** ``tau_nm`` between the motor command and the wheel.
* A **preferred lateral position** ``d_ref = o_lap + w(t) + c * v^2 kbar(sigma)``: a per-lap
  offset ``o_lap ~ N(offset_mean, offset_std)``, a slow smoothed Ornstein-Uhlenbeck drift ``w``
  and curve cutting proportional to the curve's lateral acceleration (``kbar`` = mean curvature
  over the next ``v * cut_preview`` metres), bent softly to stay ``edge_margin`` inside the lane
  line (drivers keep a margin to the lane edge; Godthelp 1986); positive ``d`` is to the left,
  so cutting moves inside.

The car is simulated at ``internal_dt`` (0.02 s) on the plant and recorded at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpcil.core.track import Track
from mpcil.core.trajectory import Trajectory
from mpcil.core.vehicle import DT
from mpcil.human import laps
from mpcil.human.params import DriverParams, calibrated_params
from mpcil.plants.base import Plant

INTERNAL_DT = 0.02
RESPONSE_HORIZON = 4.0  # s, measured length of the car's impulse response (settled by ~1 s)
PAST_WINDOW = 2.0  # s, commands older than this have settled into the seen course
SETTLE = 0.5  # s, after the end of a pulse at which its course/position errors are nulled
EDGE_SOFT = 0.4  # m, width of the zone in which the preferred position bends towards its limit


@dataclass(frozen=True)
class RoadPreview:
    """Tables along the road for the driver's look-ahead (grid ``ds``, extended ``beyond``).

    ``K1(s) = int_0^s kappa``; the preferred path's cut ``cut(s) = c v^2 (K1(s+L) - K1(s)) / L``
    (mean curvature over the cutting window ``L``), its slope ``cut1 = d cut / ds``, and the
    mean *path* curvature ``kappa + cut''`` over the anticipation window ``L_f`` ahead.
    """

    sigma: np.ndarray
    k1: np.ndarray
    kappa: np.ndarray

    @classmethod
    def of(cls, track: Track, beyond: float = 300.0, ds: float = 0.25) -> "RoadPreview":
        """Tabulate ``track``'s curvature and its integral ``K1`` (trapezoidal rule).

        Args:
            track: the road the driver previews.
            beyond: m, how far past the road's end the tables reach (the look-ahead near the
                finish reads there).
            ds: m, grid step along the centreline.

        Returns:
            The tables on the grid ``0, ds, ..., length + beyond``.
        """
        s = np.arange(0.0, track.length + beyond + ds, ds)
        k = track.kappa(s)
        k1 = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * ds)])
        return cls(s, k1, k)

    def K1(self, s: np.ndarray) -> np.ndarray:
        """``K1(s) = int_0^s kappa`` (rad), the road's heading change, interpolated at ``s``.

        Args:
            s: m, arc lengths along the centreline.

        Returns:
            The heading change from the start to each ``s`` (rad), shaped as ``s``.
        """
        return np.interp(s, self.sigma, self.k1)

    def mean_kappa(self, s: np.ndarray, length: float) -> np.ndarray:
        """Mean curvature over ``[s, s + length]``.

        Args:
            s: m, window starts along the centreline.
            length: m, window length (> 0).

        Returns:
            ``(K1(s + length) - K1(s)) / length`` (1/m), shaped as ``s``.
        """
        return (self.K1(s + length) - self.K1(s)) / length

    def kappa_at(self, s: np.ndarray) -> np.ndarray:
        """The road's curvature at ``s``, interpolated on the grid.

        Args:
            s: m, arc lengths along the centreline.

        Returns:
            Curvature (1/m, positive to the left), shaped as ``s``.
        """
        return np.interp(s, self.sigma, self.kappa)


def heading_pulse(duration: float, dt: float) -> np.ndarray:
    """Per-step wheel angle of a unit heading pulse: ``sin^2(pi t / T)`` sampled at step centres
    over ``duration`` (peak 1; its rate is two bell-like lobes of ``T/2``).

    Args:
        duration: s, the pulse length ``T`` (the driver's ``pulse_duration``).
        dt: s, the driver's step.

    Returns:
        ``round(duration / dt)`` wheel angles of the pulse (peak 1; scaled by its amplitude).

    Raises:
        ValueError: the pulse spans fewer than 2 steps.
    """
    n = int(round(duration / dt))
    if n < 2:
        raise ValueError(f"pulse duration {duration} s must span at least 2 steps of {dt} s")
    t = (np.arange(n) + 0.5) / n
    return np.sin(np.pi * t) ** 2


def lateral_pulse(duration: float, dt: float) -> np.ndarray:
    """Per-step wheel angle of a unit lateral pulse: the zero-area doublet
    ``d/dt sin^4(pi t / T)`` (out one way, then the other; peak |.| 1, zero rate at both ends).

    Args:
        duration: s, the pulse length ``T`` (the driver's ``lateral_pulse``).
        dt: s, the driver's step.

    Returns:
        ``round(duration / dt)`` wheel angles of the doublet, with zero mean and peak
        magnitude 1.

    Raises:
        ValueError: the pulse spans fewer than 4 steps.
    """
    n = int(round(duration / dt))
    if n < 4:
        raise ValueError(
            f"lateral pulse duration {duration} s must span at least 4 steps of {dt} s"
        )
    t = (np.arange(n) + 0.5) / n
    x = np.sin(np.pi * t) ** 3 * np.cos(np.pi * t)
    x -= x.mean()
    return x / np.abs(x).max()


def steady_state_gain(
    plant: Plant, delta: float = 0.004, settle: float = 6.0, dt: float = INTERNAL_DT
) -> float:
    """The car's steady-state steering gain ``G = v delta / r`` (m): road-wheel angle per unit
    path curvature, measured by holding ``delta`` on the plant (the driver knows its car).

    Args:
        plant: the car, driven at its constant speed ``v_x``.
        delta: rad, the road-wheel angle held (small: the linear range).
        settle: s, how long it is held before the yaw rate is read.
        dt: s, the simulation step.

    Returns:
        ``G`` in m (rad of wheel angle per 1/m of path curvature), the anticipatory steering's
        gain.

    Raises:
        RuntimeError: the plant gave no positive yaw rate for the left steer.
    """
    state = plant.initial_state(np.zeros((1, 6)))
    for _ in range(int(round(settle / dt))):
        state = plant.step(state, np.array([delta]), "delta", dt=dt)
    yaw_rate = float(plant.observe(state)[0, 1])
    if not np.isfinite(yaw_rate) or yaw_rate <= 0:
        raise RuntimeError(f"plant {plant.name!r} gave no positive yaw rate for a left steer")
    return plant.v_x * delta / yaw_rate


@dataclass(frozen=True)
class CarResponse:
    """The driver's internal model: the car's response to a unit-area motor-command impulse.

    ``chi(t)``: change of course ``phi + beta`` (rad per rad s), ``d(t)``: of lateral position
    (m per rad s), ``t`` after the impulse, through the neuromuscular lag ``tau_nm``; measured on
    the plant (difference of two runs, one with a small impulse), extrapolated beyond the
    measured horizon as settled (constant course, ``d`` growing at ``v chi``). Measured past the
    road's finish, where the road is straight.
    """

    t: np.ndarray
    g_chi: np.ndarray
    g_d: np.ndarray
    v: float

    @classmethod
    def measure(
        cls,
        plant: Plant,
        tau_nm: float,
        dt: float = INTERNAL_DT,
        horizon: float = RESPONSE_HORIZON,
        size: float = 1e-3,
    ) -> "CarResponse":
        """Measure the response on ``plant``: two runs past the finish, one with an impulse.

        Args:
            plant: the car the driver knows.
            tau_nm: s, the neuromuscular lag between motor command and wheel.
            dt: s, the simulation step.
            horizon: s, how long after the impulse the response is measured.
            size: rad s, the impulse's area (small: the linear range).

        Returns:
            The course and lateral responses per unit impulse area on ``0, dt, ..., horizon``.

        Raises:
            RuntimeError: the plant gave no positive course response to a left steer.
        """
        n = int(round(horizon / dt))
        lag = 1.0 - np.exp(-dt / tau_nm)
        s0 = np.zeros((2, 6))
        s0[:, 2] = plant.track.length + 1.0  # past the finish the road is straight
        state = plant.initial_state(s0)
        wheel = np.zeros(2)
        chi, d = np.zeros(n + 1), np.zeros(n + 1)
        for k in range(n):
            command = np.array([0.0, size / dt if k == 0 else 0.0])
            wheel += lag * (command - wheel)
            state = plant.step(state, wheel, "delta", dt=dt)
            obs = plant.observe(state)
            chi[k + 1] = (obs[1, 4] + obs[1, 0] - obs[0, 4] - obs[0, 0]) / size
            d[k + 1] = (obs[1, 3] - obs[0, 3]) / size
        if not (np.all(np.isfinite(chi)) and chi[-1] > 0):
            raise RuntimeError(f"plant {plant.name!r}: no positive course response to a left steer")
        return cls(np.arange(n + 1) * dt, chi, d, plant.v_x)

    def chi(self, x: np.ndarray) -> np.ndarray:
        """Course response ``chi`` (rad per rad s) ``x`` s after a unit impulse.

        Args:
            x: s, times after the impulse (before it: 0; past the horizon: the settled value).

        Returns:
            The change of ``phi + beta`` per unit impulse area, shaped as ``x``.
        """
        return np.interp(x, self.t, self.g_chi, left=0.0)

    def d(self, x: np.ndarray) -> np.ndarray:
        """Lateral response ``d`` (m per rad s) ``x`` s after a unit impulse.

        Args:
            x: s, times after the impulse (before it: 0; past the horizon: extrapolated as
                growing at ``v chi``).

        Returns:
            The change of lateral position per unit impulse area, shaped as ``x``.
        """
        x = np.asarray(x, dtype=float)
        tail = self.g_d[-1] + self.v * self.g_chi[-1] * (x - self.t[-1])
        return np.where(x <= self.t[-1], np.interp(x, self.t, self.g_d, left=0.0), tail)

    def prediction_weights(
        self, horizon: float, n_past: int, n_future: int, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Weights ``(w_chi, w_d)`` over the motor commands from ``n_past`` steps before the seen
        instant to ``n_future`` after it: the change of course and of ``d`` (beyond ``v chi T``)
        that they cause between the seen instant and ``horizon`` s later.

        Args:
            horizon: s, how far ahead of the seen instant the errors are predicted.
            n_past: commands before the seen instant (already launched, still acting).
            n_future: commands after it (up to the prediction's end).
            dt: s, the driver's step.

        Returns:
            ``w_chi`` (rad of course per rad of command) and ``w_d`` (m per rad), each of length
            ``n_past + n_future``: dotted with the commands, the predicted change of course and
            of lateral position.
        """
        tr = (np.arange(-n_past, n_future) + 0.5) * dt  # command times after the seen instant
        w_chi = (self.chi(horizon - tr) - self.chi(-tr)) * dt
        w_d = (self.d(horizon - tr) - self.d(-tr) - self.v * horizon * self.chi(-tr)) * dt
        return w_chi, w_d

    def effect(self, pulse: np.ndarray, start: float, horizon: float, dt: float) -> np.ndarray:
        """``(course, d)`` change at ``horizon`` of a unit ``pulse`` of commands from ``start``.

        Args:
            pulse: per-step motor commands of the unit pulse (:func:`heading_pulse` or
                :func:`lateral_pulse`).
            start: s, when the pulse starts.
            horizon: s, when its effect is read.
            dt: s, the driver's step.

        Returns:
            The change of course (rad) and of lateral position (m) at ``horizon``, shape (2,).
        """
        tt = start + (np.arange(pulse.size) + 0.5) * dt
        return (
            np.array([np.sum(pulse * self.chi(horizon - tt)), np.sum(pulse * self.d(horizon - tt))])
            * dt
        )


class HumanDriver:
    """A stochastic human lane-keeping driver on ``plant`` (see the module docstring).

    Args:
        plant: the black-box simulator the driver steers (``action="delta"``).
        params: driver parameters; ``None`` uses the calibrated set for this plant.
        internal_dt: simulation step (s); ``record_dt`` (0.1 s) must be a multiple of it.
        gain: the car's steady-state steering gain (m); ``None`` measures it on the plant.
    """

    def __init__(
        self,
        plant: Plant,
        params: DriverParams | None = None,
        internal_dt: float = INTERNAL_DT,
        record_dt: float = DT,
        gain: float | None = None,
    ) -> None:
        self.plant = plant
        self.track = plant.track
        self.params = (
            params
            if params is not None
            else calibrated_params(plant.name, plant_config=plant.describe())
        ).validate()
        ratio = record_dt / internal_dt
        if internal_dt <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"record_dt ({record_dt}) must be a positive integer multiple of "
                f"internal_dt ({internal_dt})"
            )
        self.h = float(internal_dt)
        self.record_dt = float(record_dt)
        self.every = int(round(ratio))
        if self.track.lane_width / 2.0 <= self.params.edge_margin:
            raise ValueError(
                f"edge_margin ({self.params.edge_margin} m) must be smaller than half "
                f"the lane width ({self.track.lane_width / 2.0} m)"
            )
        self.preview = RoadPreview.of(self.track)
        self.gain = float(gain) if gain is not None else steady_state_gain(plant, dt=self.h)
        self.response = CarResponse.measure(plant, self.params.tau_nm, dt=self.h)
        self._heading = heading_pulse(self.params.pulse_duration, self.h)
        self._lateral = lateral_pulse(self.params.lateral_pulse, self.h)
        self._build_tables()

    # ------------------------------------------------------------------ perception
    def _build_tables(self) -> None:
        """Preferred-path tables along the road: cut, its slope, anticipatory path curvature."""
        p, pv, v = self.params, self.preview, self.plant.v_x
        s = pv.sigma
        length_c, length_f = v * p.cut_preview, v * p.far_time
        scale = p.cut_gain * v**2

        def cut1_at(x: np.ndarray) -> np.ndarray:  # d cut / d sigma
            return scale * (pv.kappa_at(x + length_c) - pv.kappa_at(x)) / length_c

        self._cut = scale * pv.mean_kappa(s, length_c)
        self._cut1 = cut1_at(s)
        # mean of kappa + cut'' over the anticipation window
        self._ff_kappa = (
            pv.mean_kappa(s, length_f) + (cut1_at(s + length_f) - self._cut1) / length_f
        )

    def _edge_limit(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Soft limit of a preferred position to ``|d| < lane_width / 2 - edge_margin``: the
        identity up to ``EDGE_SOFT`` m before the limit, then a tanh bend; and its slope."""
        b = self.track.lane_width / 2.0 - self.params.edge_margin
        a = max(0.0, b - EDGE_SOFT)
        over = np.abs(x) > a
        t = np.tanh((np.abs(x) - a) / (b - a))
        y = np.where(over, np.sign(x) * (a + (b - a) * t), x)
        return y, np.where(over, 1.0 - t**2, 1.0)

    def preferred_offset(self, sigma: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """``d_ref``: per-lap offset (+ drift, passed in ``offset``) plus curve cutting, kept
        ``edge_margin`` inside the lane line.

        Args:
            sigma: m, the laps' arc lengths along the centreline.
            offset: m, each lap's offset plus its current drift (positive: left).

        Returns:
            The preferred lateral position ``d_ref`` (m), shaped as ``sigma``.
        """
        return self._edge_limit(offset + np.interp(sigma, self.preview.sigma, self._cut))[0]

    def anticipatory_steering(self, sigma: np.ndarray) -> np.ndarray:
        """``delta_ff = G * mean path curvature over the next v * far_time`` m (Donges 1978).

        Args:
            sigma: m, the laps' arc lengths along the centreline.

        Returns:
            The anticipatory (open-loop) road-wheel angle (rad), shaped as ``sigma``.
        """
        return self.gain * np.interp(sigma, self.preview.sigma, self._ff_kappa)

    def errors(
        self, obs: np.ndarray, offset: np.ndarray, offset_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Course error ``phi + beta - d_ref'`` (rad) and lateral error ``d - d_ref`` (m).

        Args:
            obs: the plant's observations of the laps, shape ``(laps, 6)`` (as seen by the
                driver, after its delay).
            offset: m, each lap's offset plus drift.
            offset_rate: m/s, the drift's rate (it turns the preferred path).

        Returns:
            The course error (rad) and lateral error (m) per lap, the compensatory part's
            inputs.
        """
        sigma = obs[:, 2]
        d_ref, slope = self._edge_limit(offset + np.interp(sigma, self.preview.sigma, self._cut))
        e_d = obs[:, 3] - d_ref
        e_chi = (
            obs[:, 4]
            + obs[:, 0]
            - slope
            * (np.interp(sigma, self.preview.sigma, self._cut1) + offset_rate / self.plant.v_x)
        )
        return e_chi, e_d

    # ------------------------------------------------------------------ driving
    def drive(
        self, n_laps: int = 10, seed: int = 0, progress: bool = False, max_time: float | None = None
    ) -> list[Trajectory]:
        """Drive ``n_laps`` independent laps (batched) from ``sigma = 0`` to the road's end.

        The per-lap offsets are drawn by stratified sampling (each lap's offset is marginally
        ``N(offset_mean, offset_std)``; the strata spread them evenly over the laps).
        The laps are the demonstrations of paper sec. 4.1.

        Args:
            n_laps: laps driven, as one batch (>= 1).
            seed: seed of the laps' random draws (offsets, drift, accumulator and motor noise).
            progress: show a progress bar over the road's length.
            max_time: s, the simulated time limit (default: 1.25 times the lap time at ``v_x``
                plus 5 s).

        Returns:
            One :class:`Trajectory` per lap at ``record_dt``, ``action`` = recorded delta.

        Raises:
            ValueError: ``n_laps`` is below 1.
        """
        p, h, b = self.params, self.h, int(n_laps)
        length, v = self.track.length, self.plant.v_x
        horizon, n_max = laps.time_limit(n_laps, length, v, h, max_time)
        rng = np.random.default_rng(seed)
        lap_offset, wander, wander_drive = laps.draw_population(rng, p, b)
        wander_rate = np.zeros(b)
        acc_noise = rng.standard_normal((n_max, b))
        motor_noise = rng.standard_normal((n_max, 2, b))
        wander_noise = rng.standard_normal((n_max, b))

        n_delay = int(round(p.delay / h))
        n_past = int(round(PAST_WINDOW / h))
        heading, lateral = self._heading, self._lateral
        n_pulse = max(heading.size, lateral.size)
        t_cue = p.delay + p.anticipation
        t_end = p.delay + n_pulse * h + SETTLE
        n_cue, n_end = int(round(t_cue / h)), int(round(t_end / h))
        cue_chi, cue_d = self.response.prediction_weights(t_cue, n_past, n_cue, h)
        end_chi, end_d = self.response.prediction_weights(t_end, n_past, n_end, h)
        effect = np.column_stack(
            [
                self.response.effect(heading, p.delay, t_end, h),
                self.response.effect(lateral, p.delay, t_end, h),
            ]
        )
        sizing = -p.correction_gain * np.linalg.inv(effect)  # amplitudes from (course, d) errors

        lag = 1.0 - np.exp(-h / p.tau_nm)
        drift = laps.Wander(p, h)
        n_refractory = int(round(p.refractory / h))

        s0 = np.zeros((b, 6))
        s0[:, 3] = self.preferred_offset(np.zeros(b), lap_offset + wander)
        state = self.plant.initial_state(s0)
        obs = self.plant.observe(state)
        history = np.repeat(obs[None], n_delay + 1, axis=0)  # ring of past observations
        # motor commands of the corrections, per step; index base + k is step k
        base = n_past + n_delay + 1
        commands = np.zeros((base + n_max + n_end + n_pulse + 1, b))
        accumulator = np.zeros(b)
        hold = np.zeros(b, dtype=int)
        delta = np.zeros(b)  # wheel angle after the neuromuscular lag
        records: list[np.ndarray] = []
        decision_sigma: list[list[float]] = [[] for _ in range(b)]

        bar = laps.Progress(progress, length, f"human laps x{b}")
        for k in range(n_max):
            seen = history[(k - n_delay) % (n_delay + 1)] if n_delay else obs
            offset = lap_offset + wander
            e_chi, e_d = self.errors(seen, offset, wander_rate)
            k0 = base + k - n_delay - n_past
            cue = e_d + v * t_cue * e_chi + cue_d @ commands[k0 : k0 + cue_d.size]
            accumulator += (
                p.acc_gain * cue - p.acc_leak * accumulator
            ) * h + p.acc_noise * np.sqrt(h) * acc_noise[k]
            accumulator[hold > 0] = 0.0
            hold -= 1
            decide = np.abs(accumulator) >= 1.0
            if decide.any():
                idx = np.flatnonzero(decide)
                window = commands[k0 : k0 + end_d.size, idx]
                pred = np.vstack(
                    [
                        e_chi[idx] + end_chi @ window,
                        e_d[idx] + v * t_end * e_chi[idx] + end_d @ window,
                    ]
                )
                amp = (sizing @ pred) * (1.0 + p.motor_noise * motor_noise[k, :, idx].T)
                commands[base + k : base + k + heading.size, idx] += heading[:, None] * amp[0]
                commands[base + k : base + k + lateral.size, idx] += lateral[:, None] * amp[1]
                accumulator[idx] = 0.0
                hold[idx] = n_refractory
                for i in idx:
                    decision_sigma[i].append(float(seen[i, 2]))
            # the driver extrapolates its progress over the delay (it knows its speed)
            command = self.anticipatory_steering(seen[:, 2] + v * p.delay) + commands[base + k]
            delta += lag * (command - delta)

            if k % self.every == 0:
                a_y = self.plant.lateral_acceleration(state)
                records.append(np.column_stack([obs[:, :5], delta, a_y]))
                if np.all(obs[:, 2] >= length):
                    break
            state = self.plant.step(state, delta, "delta", dt=h)
            obs = self.plant.observe(state)
            if n_delay:
                history[(k + 1) % (n_delay + 1)] = obs
            step, wander_drive = drift.step(wander, wander_drive, wander_noise[k])
            wander_rate = step / h
            bar.update(k, obs[:, 2])
        bar.close()
        data = laps.stack_records(records, length, horizon, "driver", p)
        return [
            self._trajectory(data[i], i, seed, lap_offset[i], decision_sigma[i]) for i in range(b)
        ]

    def _trajectory(
        self, rec: np.ndarray, lap: int, seed: int, offset: float, decisions: list[float]
    ) -> Trajectory:
        meta = {
            "source": "synthetic",
            "lap": lap,
            "seed": seed,
            "plant": self.plant.name,
            "lap_offset": float(offset),
            "n_corrections": len(decisions),
            "correction_sigma": [round(x, 2) for x in decisions],
        }
        return laps.lap_trajectory(rec, self.track, self.plant, self.record_dt, meta)
