"""How far the MPC model f is from a plant F: steady-state yaw gain, the human's lateral
accelerations, and f's prediction error along a human lap (paper sec. 4.2; docs/plants.md).

    python -m mpcil.bench.mismatch --plant pacejka
    python -m mpcil.bench.mismatch --plant commonroad vehicle=bmw_320i   # plant options

:func:`measure_mismatch` returns a :class:`Mismatch`; the CLI prints it as Markdown tables.

- Steady-state yaw-rate gain ``r / delta`` at ``v_x`` (50 km/h) on a straight road, after holding
  a road-wheel angle for ``settle`` s, for the angles at which f reaches the lateral
  accelerations ``a_y_targets`` (0.5 ... 6 m/s^2), beside f's gain at the same angle. The yaw rate
  of a zero-steer run of the same duration is subtracted (a plant may pull slightly).
- The lateral-acceleration range of the calibrated synthetic human's laps on the plant.
- f's prediction error on the plant's own states along a human lap: from every recorded state
  (the plant's full internal state, hidden ones included), plant and f are stepped with the
  human's recorded command held over each 0.1 s step; RMS errors of yaw rate and ``d`` after one
  step and after 1 s of open-loop prediction.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from mpcil.core.model import MPCModel
from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X, VehicleParams
from mpcil.plants import PLANTS, Plant, make_plant
from mpcil.plants.bicycle import BicyclePlant

A_Y_TARGETS = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
"""Lateral accelerations (m/s^2) of f at which the steady-state gains are compared."""

SMALL_ANGLE = 0.002
"""Road-wheel angle (rad) of the linear-range gain (f reaches about 0.11 m/s^2)."""


@dataclass(frozen=True)
class GainPoint:
    """Steady-state cornering at one road-wheel angle: f against the plant.

    Attributes:
        delta: commanded road-wheel angle (rad).
        r_model, a_y_model: f's yaw rate (rad/s) and lateral acceleration (m/s^2).
        r_plant, a_y_plant: the plant's.
        ratio: ``r_plant / r_model``, the plant's yaw gain relative to f's.
        steady: the plant's yaw rate changed by less than 1 % over the last second.
    """

    delta: float
    r_model: float
    a_y_model: float
    r_plant: float
    a_y_plant: float
    ratio: float
    steady: bool


@dataclass(frozen=True)
class Mismatch:
    """The mismatch of f against one plant (see the module docstring).

    Attributes:
        plant: the plant's ``describe()``.
        v_x: speed (m/s).
        small_angle_ratio: the plant's yaw gain over f's at ``SMALL_ANGLE`` (the linear range).
        gains: one :class:`GainPoint` per angle, f's lateral acceleration rising.
        human_laps: laps driven by the synthetic human; ``human_seed`` its seed.
        human_a_y_p99, human_a_y_max: 99th percentile and maximum of ``|a_y|`` over the laps.
        human_a_y_min, human_a_y_max_signed: the signed range of ``a_y`` (m/s^2).
        yaw_rate_rms: RMS yaw rate along the lap (the scale of the errors below).
        one_step_yaw_rms, one_step_d_rms: RMS error of f's 0.1 s prediction (rad/s, m).
        one_second_yaw_rms, one_second_d_rms: the same after 1 s (10 steps) open loop.
    """

    plant: dict[str, Any]
    v_x: float
    small_angle_ratio: float
    gains: tuple[GainPoint, ...]
    human_laps: int
    human_seed: int
    human_a_y_p99: float
    human_a_y_max: float
    human_a_y_min: float
    human_a_y_max_signed: float
    yaw_rate_rms: float
    one_step_yaw_rms: float
    one_step_d_rms: float
    one_second_yaw_rms: float
    one_second_d_rms: float

    def as_dict(self) -> dict[str, Any]:
        """The measurement as plain values (the report's JSON).

        Returns:
            The dataclass's fields, nested dataclasses as dicts.
        """
        return asdict(self)


def _straight(v_x: float, seconds: float) -> Track:
    return Track.from_curves([], [v_x * seconds + 200.0], name="straight")


def _hold(plant: Plant, deltas: np.ndarray, seconds: float) -> tuple[np.ndarray, ...]:
    """Hold each commanded angle from rest on ``plant``: final yaw rate, final ``a_y`` and the
    yaw rate one second before the end (batched, one sample per angle)."""
    n = int(round(seconds / DT))
    state = plant.initial_state(np.zeros((deltas.size, 6)))
    r_before = np.full(deltas.size, np.nan)
    for k in range(n):
        state = plant.step(state, deltas, "delta", dt=DT)
        if k == n - 1 - int(round(1.0 / DT)):
            r_before = plant.observe(state)[:, 1]
    return plant.observe(state)[:, 1], plant.lateral_acceleration(state), r_before


def steady_gains(
    plant: str,
    model_params: VehicleParams | None = None,
    a_y_targets: tuple[float, ...] = A_Y_TARGETS,
    settle: float = 12.0,
    plant_kwargs: dict[str, Any] | None = None,
    v_x: float = V_X,
) -> tuple[float, tuple[GainPoint, ...]]:
    """The small-angle gain ratio and one :class:`GainPoint` per target of f's ``a_y``, for the
    plant ``plant`` against f (the bicycle plant with ``model_params``).

    Both cars run on a straight road (the yaw rate does not depend on the road).

    Args:
        plant: a name of ``mpcil.plants.PLANTS``.
        model_params: f's car (default ``VehicleParams()``).
        a_y_targets: f's steady lateral accelerations compared (m/s^2).
        settle: seconds each angle is held (>= 2: the last second is checked for steadiness).
        plant_kwargs: the plant's options.
        v_x: speed (m/s).

    Returns:
        ``(ratio, points)``: the plant's yaw-rate gain over f's at a small angle, and per target
        the angle, both cars' yaw rate and a_y, their ratio and whether both were steady.

    Raises:
        ValueError: ``settle < 2``.
    """
    if settle < 2.0:
        raise ValueError(
            f"settle must be at least 2 s (1 s is compared for steadiness), got {settle}"
        )
    v = v_x
    road = _straight(v, settle)
    model = BicyclePlant(road, v_x=v, params=model_params)
    rig = make_plant(plant, road, v_x=v, **(plant_kwargs or {}))
    r0_f, _, _ = _hold(model, np.array([0.0, SMALL_ANGLE]), settle)
    gain_f = (r0_f[1] - r0_f[0]) / SMALL_ANGLE  # f's linear gain (1/s)
    deltas = np.array([0.0, SMALL_ANGLE, *[a / (v * gain_f) for a in a_y_targets]])
    r_f, ay_f, _ = _hold(model, deltas, settle)
    r_p, ay_p, r_p_before = _hold(rig, deltas, settle)
    r_f, r_p_net = r_f - r_f[0], r_p - r_p[0]
    small = float(r_p_net[1] / r_f[1])
    points = []
    for i in range(2, deltas.size):
        change = abs(r_p[i] - r_p_before[i]) / max(abs(r_p_net[i]), 1e-12)
        points.append(
            GainPoint(
                delta=float(deltas[i]),
                r_model=float(r_f[i]),
                a_y_model=float(ay_f[i]),
                r_plant=float(r_p_net[i]),
                a_y_plant=float(ay_p[i]),
                ratio=float(r_p_net[i] / r_f[i]),
                steady=bool(change < 0.01),
            )
        )
    return small, tuple(points)


class _Recorder(Plant):
    """Delegates to ``plant`` and keeps the internal state of every ``lateral_acceleration``
    call (the human driver calls it once per recorded sample, on the state it records)."""

    def __init__(self, plant: Plant) -> None:
        super().__init__(plant.track, plant.v_x)
        self.inner = plant
        self.name = plant.name
        self.states: list[np.ndarray] = []

    @property
    def steering_ratio(self) -> float:
        return self.inner.steering_ratio

    def initial_state(self, s0: np.ndarray) -> np.ndarray:
        return self.inner.initial_state(s0)

    def step(self, state: np.ndarray, u: np.ndarray, action: str, dt: float = DT) -> np.ndarray:
        return self.inner.step(state, u, action, dt)

    def observe(self, state: np.ndarray) -> np.ndarray:
        return self.inner.observe(state)

    def wheel_angle(self, state: np.ndarray) -> np.ndarray:
        return self.inner.wheel_angle(state)

    def lateral_acceleration(self, state: np.ndarray) -> np.ndarray:
        self.states.append(np.array(state, copy=True))
        return self.inner.lateral_acceleration(state)

    def describe(self) -> dict:
        return self.inner.describe()


def human_laps(plant: Plant, n_laps: int, seed: int) -> tuple[list[Any], list[np.ndarray]]:
    """The calibrated human's laps on ``plant`` and the plant's internal states along them.

    Args:
        plant: the plant.
        n_laps: laps.
        seed: the driver's seed.

    Returns:
        ``(laps, states)``: the laps, and per lap the plant's internal state at each recorded
        sample (T, n_internal).
    """
    from mpcil.human.driver import HumanDriver

    recorder = _Recorder(plant)
    with warnings.catch_warnings():  # a plant without its own calibration borrows pacejka's
        warnings.simplefilter("ignore", UserWarning)
        driver = HumanDriver(recorder)
    recorder.states.clear()
    laps = driver.drive(n_laps=n_laps, seed=seed)
    stacked = np.stack(recorder.states, axis=1)  # (B, T_all, n)
    return laps, [stacked[i, : lap.t.size] for i, lap in enumerate(laps)]


def prediction_errors(
    plant: Plant, states: np.ndarray, commands: np.ndarray, model: MPCModel, horizon: int = 10
) -> tuple[float, float, float, float]:
    """RMS errors of f against the plant after one step and after ``horizon`` steps, from every
    state of one lap, the recorded commands held over each step.

    Args:
        plant: the plant.
        states: its internal states along the lap (T, n_internal).
        commands: the steering commands (T,, rad).
        model: f.
        horizon: steps of the longer prediction.

    Returns:
        ``(yaw_1, d_1, yaw_N, d_N)``: RMS yaw-rate (rad/s) and d (m) errors after 1 and N steps.
    """
    obs = plant.observe(states)
    n = states.shape[0] - horizon
    x_p = states[:n]
    x_f = obs[:n, :5]
    out = []
    for k in range(horizon):
        u = commands[k : k + n]
        x_p = plant.step(x_p, u, "delta", dt=model.dt)
        x_f = model.step(x_f, u.reshape(-1, 1))
        if k in (0, horizon - 1):
            o = plant.observe(x_p)
            out.append(float(np.sqrt(np.mean((x_f[:, 1] - o[:, 1]) ** 2))))
            out.append(float(np.sqrt(np.mean((x_f[:, 3] - o[:, 3]) ** 2))))
    return out[0], out[1], out[2], out[3]


def measure_mismatch(
    plant: str = "pacejka",
    track: Track | None = None,
    model_params: VehicleParams | None = None,
    n_laps: int = 10,
    seed: int = 0,
    plant_kwargs: dict[str, Any] | None = None,
    a_y_targets: tuple[float, ...] = A_Y_TARGETS,
) -> Mismatch:
    """Measure f (``model_params``, the top-level ``model`` config) against ``plant``.

    Args:
        plant: a plant name of ``mpcil.plants.PLANTS``.
        track: the road of the human's laps (default ``Track.paper()``).
        model_params: f's car (default ``VehicleParams()``).
        n_laps, seed: the human's laps (all give the a_y range; the first the prediction errors).
        plant_kwargs: the plant's options when ``plant`` is a name.
        a_y_targets: f's lateral accelerations of the steady-state comparison (m/s^2).

    Returns:
        The :class:`Mismatch`: steady-state gains, the laps' a_y range and f's prediction errors.

    Raises:
        ValueError: ``n_laps < 1``.
    """
    if n_laps < 1:
        raise ValueError(f"n_laps must be >= 1, got {n_laps}")
    track = track if track is not None else Track.paper()
    params = VehicleParams.coerce(model_params)
    small, gains = steady_gains(plant, params, a_y_targets, plant_kwargs=plant_kwargs)
    black_box = make_plant(plant, track, **(plant_kwargs or {}))
    laps, states = human_laps(black_box, n_laps, seed)
    a_y = np.concatenate([lap.a_y for lap in laps])
    model = MPCModel(track, "delta", params, dt=DT, v_x=black_box.v_x)
    errors = prediction_errors(black_box, states[0], laps[0].action, model)
    return Mismatch(
        plant=black_box.describe(),
        v_x=black_box.v_x,
        small_angle_ratio=small,
        gains=gains,
        human_laps=int(n_laps),
        human_seed=int(seed),
        human_a_y_p99=float(np.percentile(np.abs(a_y), 99)),
        human_a_y_max=float(np.max(np.abs(a_y))),
        human_a_y_min=float(np.min(a_y)),
        human_a_y_max_signed=float(np.max(a_y)),
        yaw_rate_rms=float(np.sqrt(np.mean(laps[0].yaw_rate ** 2))),
        one_step_yaw_rms=errors[0],
        one_step_d_rms=errors[1],
        one_second_yaw_rms=errors[2],
        one_second_d_rms=errors[3],
    )


def markdown(m: Mismatch) -> str:
    """The measurement as two Markdown tables (docs/plants.md).

    Args:
        m: the measurement.

    Returns:
        The Markdown text.
    """
    lines = [
        f"plant `{m.plant.get('name')}` against f at v_x = {m.v_x * 3.6:.0f} km/h; "
        f"small-angle yaw-gain ratio {m.small_angle_ratio:.4f}",
        "",
        "| delta (rad) | f: r (rad/s), a_y (m/s^2) | plant: r, a_y | r ratio | steady |",
        "|---|---|---|---|---|",
    ]
    for g in m.gains:
        lines.append(
            f"| {g.delta:.4f} | {g.r_model:.4f}, {g.a_y_model:.2f} | {g.r_plant:.4f}, "
            f"{g.a_y_plant:.2f} | {g.ratio:.4f} | {'yes' if g.steady else 'no'} |"
        )
    lines += [
        "",
        f"| human laps (seed {m.human_seed}) | value |",
        "|---|---|",
        f"| a_y range (m/s^2) | {m.human_a_y_min:.3f} ... {m.human_a_y_max_signed:.3f} |",
        f"| abs(a_y): 99th percentile / max (m/s^2) | {m.human_a_y_p99:.3f} / "
        f"{m.human_a_y_max:.3f} |",
        f"| RMS yaw rate along lap 0 (rad/s) | {m.yaw_rate_rms:.2e} |",
        f"| f's 0.1 s prediction: RMS error of yaw rate (rad/s) / d (m) | "
        f"{m.one_step_yaw_rms:.2e} / {m.one_step_d_rms:.2e} |",
        f"| f's 1 s open-loop prediction: RMS error of yaw rate (rad/s) / d (m) | "
        f"{m.one_second_yaw_rms:.2e} / {m.one_second_d_rms:.2e} |",
    ]
    return "\n".join(lines)


def _parse_option(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ValueError(f"plant option {text!r} must be key=value (for example vehicle=bmw_320i)")
    key, value = text.split("=", 1)
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    if value.lower() in ("true", "false"):
        return key, value.lower() == "true"
    return key, value


def main(argv: list[str] | None = None) -> int:
    """``python -m mpcil.bench.mismatch``: measure f against a plant, print the tables (and write
    the JSON with ``--json``).

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    ap = argparse.ArgumentParser(
        prog="python -m mpcil.bench.mismatch", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--plant", default="pacejka", help=f"one of {', '.join(sorted(PLANTS))}")
    ap.add_argument("--laps", type=int, default=10, help="human laps (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="the human's seed (default 0)")
    ap.add_argument("--json", metavar="PATH", help="also write the measurement as JSON")
    ap.add_argument("options", nargs="*", help="plant options key=value")
    args = ap.parse_args(argv)
    try:
        kwargs = dict(_parse_option(o) for o in args.options)
        m = measure_mismatch(args.plant, n_laps=args.laps, seed=args.seed, plant_kwargs=kwargs)
    except (ValueError, TypeError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown(m))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(m.as_dict(), fh, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
