"""What every synthetic driver family does around its steering law when it drives laps.

The population of preferred positions (stratified per-lap offsets plus a smooth drift), the
simulated time limit, the progress bar, the end-of-road check and the recorded
:class:`~mpcil.core.trajectory.Trajectory`: shared by :class:`mpcil.human.driver.HumanDriver`
and :class:`mpcil.human.two_point.TwoPointDriver` (docs/human.md), which add their own steering.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import ndtri

from mpcil.core.track import Track
from mpcil.core.trajectory import Trajectory
from mpcil.plants.base import Plant


def time_limit(
    n_laps: int, length: float, v: float, h: float, max_time: float | None
) -> tuple[float, int]:
    """The simulated time limit of a batch of laps.

    Args:
        n_laps: laps to drive (>= 1).
        length: m, the road's length.
        v: m/s, the car's speed.
        h: s, the internal step.
        max_time: s, the limit asked for; ``None``: 1.25 lap times at ``v`` plus 5 s.

    Returns:
        ``(horizon, n_max)``: the limit (s) and the internal steps it allows.

    Raises:
        ValueError: ``n_laps`` is below 1.
    """
    if n_laps < 1:
        raise ValueError(f"n_laps must be >= 1, got {n_laps}")
    horizon = max_time if max_time is not None else 1.25 * length / v + 5.0
    return horizon, int(np.ceil(horizon / h))


def draw_population(
    rng: np.random.Generator, params: Any, b: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The laps' preferred positions: per-lap offsets by stratified sampling (each marginally
    ``N(offset_mean, offset_std)``, the strata spread evenly over the laps) and the drift's
    start in its stationary distribution (the first draws of ``rng``, in this order).

    Args:
        rng: the laps' random generator.
        params: driver parameters with ``offset_mean``, ``offset_std``, ``wander_std`` (m).
        b: number of laps.

    Returns:
        ``(lap_offset, wander, wander_drive)``, each (b,) (m).
    """
    strata = (rng.permutation(b) + rng.uniform(size=b)) / b
    lap_offset = params.offset_mean + params.offset_std * ndtri(strata)
    wander = params.wander_std * rng.standard_normal(b)
    wander_drive = wander + params.wander_std * rng.standard_normal(b)
    return lap_offset, wander, wander_drive


class Wander:
    """The drift of the preferred position: an Ornstein-Uhlenbeck process low-passed once more
    (both with time constant ``wander_tau``), a smooth path whose stationary std is
    ``wander_std``.

    Args:
        params: driver parameters with ``wander_std`` (m) and ``wander_tau`` (s).
        h: s, the internal step.
    """

    def __init__(self, params: Any, h: float) -> None:
        self.decay = np.exp(-h / params.wander_tau)
        self.kick = np.sqrt(2.0) * params.wander_std * np.sqrt(1.0 - self.decay**2)

    def step(
        self, wander: np.ndarray, drive: np.ndarray, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the drift one internal step (``wander`` in place).

        Args:
            wander: m, the drift (B,), updated in place.
            drive: m, the OU process behind it (B,).
            noise: standard normal draws of this step (B,).

        Returns:
            ``(change, drive)``: the drift's change over the step (m) and the next OU value.
        """
        change = (1.0 - self.decay) * (drive - wander)
        wander += change
        return change, drive * self.decay + self.kick * noise


class Progress:
    """An optional tqdm bar over the road's length, moved every 50 internal steps.

    Args:
        enabled: show the bar.
        length: m, the road's length.
        desc: the bar's label.
    """

    def __init__(self, enabled: bool, length: float, desc: str) -> None:
        self.length, self.bar = length, None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=round(length), desc=desc, unit="m", leave=False)

    def update(self, k: int, sigma: np.ndarray) -> None:
        """Show the slowest lap's progress at internal step ``k``.

        Args:
            k: the internal step.
            sigma: m, the laps' arc lengths (B,).
        """
        if self.bar is not None and k % 50 == 0:
            self.bar.n = int(min(self.length, sigma.min()))
            self.bar.refresh()

    def close(self) -> None:
        """Fill and close the bar."""
        if self.bar is not None:
            self.bar.n = round(self.length)
            self.bar.close()


def stack_records(
    records: list[np.ndarray], length: float, horizon: float, label: str, params: Any
) -> np.ndarray:
    """The recorded rows of every lap as one array, checked to have reached the road's end.

    Args:
        records: one (B, 7) array per recording step (beta, yaw_rate, sigma, d, phi, delta, a_y).
        length: m, the road's length.
        horizon: s, the simulated time limit.
        label: the driver's name in the error (e.g. ``"driver"``).
        params: the driver's parameters (their ``as_dict()`` is in the error).

    Returns:
        The records (B, T, 7).

    Raises:
        RuntimeError: a lap is not finite or stopped before the road's end (the line names the
            lap, where it stopped and the parameters).
    """
    data = np.stack(records, axis=1)  # (B, T, 7)
    if not (np.all(np.isfinite(data)) and np.all(data[:, -1, 2] >= length)):
        finite = np.where(np.isfinite(data[:, :, 2]), data[:, :, 2], -np.inf)
        worst = int(np.argmin(finite.max(axis=1)))
        raise RuntimeError(
            f"lap {worst} did not reach the road's end ({length:.0f} m) within {horizon:.0f} s:"
            f" it stopped at sigma = {finite[worst].max():.1f} m with max |d| = "
            f"{np.nanmax(np.abs(data[worst, :, 3])):.2f} m ({label} parameters "
            f"{params.as_dict()})"
        )
    return data


def lap_trajectory(
    rec: np.ndarray, track: Track, plant: Plant, record_dt: float, meta: dict[str, Any]
) -> Trajectory:
    """One lap's records up to the road's end as a :class:`Trajectory` (action = delta).

    Args:
        rec: the lap's records (T, 7) (beta, yaw_rate, sigma, d, phi, delta, a_y).
        track: the road.
        plant: the plant driven (its steering ratio).
        record_dt: s, the recording step.
        meta: the lap's provenance.

    Returns:
        The lap, cut after its first sample at or beyond the road's end (at least 2 samples).
    """
    n = int(np.searchsorted(rec[:, 2], track.length, side="right"))
    rec = rec[: max(n, 2)]
    return Trajectory(
        t=np.arange(rec.shape[0]) * record_dt,
        beta=rec[:, 0],
        yaw_rate=rec[:, 1],
        sigma=rec[:, 2],
        d=rec[:, 3],
        phi=rec[:, 4],
        delta=rec[:, 5],
        a_y=rec[:, 6],
        action=rec[:, 5].copy(),
        dt=record_dt,
        lane_width=track.lane_width,
        steering_ratio=plant.steering_ratio,
        meta=meta,
    )


def shadow_start(obs0: np.ndarray, n_steps: int) -> np.ndarray:
    """Check where a shadow driver (DAgger's labeller) starts.

    Args:
        obs0: observations (B, 6) at the start (or one (6,)).
        n_steps: internal steps that will be perceived.

    Returns:
        ``obs0`` as a float array (B, 6).

    Raises:
        ValueError: ``obs0`` is not finite of shape (B, 6), or ``n_steps`` is not a positive
            integer.
    """
    obs0 = np.atleast_2d(np.asarray(obs0, dtype=float))
    if obs0.ndim != 2 or obs0.shape[1] != 6 or not np.all(np.isfinite(obs0)):
        raise ValueError(
            f"obs0 must be finite plant observations of shape (B, 6) "
            f"(beta, yaw_rate, sigma, d, phi, delta), got shape {obs0.shape}"
        )
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive number of internal steps, got {n_steps}")
    return obs0
