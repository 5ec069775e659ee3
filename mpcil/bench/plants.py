"""``python -m mpcil.bench --plants``: the plants' step time per batch size, in one run.

For every plant and batch size it times a window of closed-loop-like plant calls (``step`` at
0.1 s with ``action="delta"``, then ``observe`` and ``lateral_acceleration``, as a rollout
makes them) on ``Track.paper()``, round robin over plants and batches in each repeat so that a
change of machine load hits all alike, and reports the medians over repeats of the wall time and
of the CPU time (this process's, all its threads) per step, with each plant's ratio of batch B to
batch 1 (the cost of the batch). ``commonroad`` splits a batch over ``plant.threads`` threads
(default 2), so its wall time is the measure (CPU time adds the threads up); on a machine whose
other jobs keep every core busy the wall time mostly measures them, and the CPU time of the
single-threaded plants is the steadier number. ``commonroad/package`` is the same plant stepped
by the package's own scalar ``vehicle_dynamics_mb``, sample after sample
(:meth:`mpcil.plants.commonroad.CommonRoadPlant.step_scalar`, what ``plant=commonroad`` did
before it was batched). ``plant_threads`` adds a ``commonroad threads=t`` row per ``t``.
"""

from __future__ import annotations

import os
import statistics
import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

if TYPE_CHECKING:
    from mpcil.core.track import Track

PLANT_CASES = ("bicycle", "pacejka", "commonroad", "commonroad/package")
STEPS = 20


def _stepper(name: str, track: Track) -> tuple[Any, Callable[..., np.ndarray]]:
    """The plant of a case name (``commonroad threads=1``: that option) and its step."""
    from mpcil.plants import make_plant

    base, _, opt = name.partition(" threads=")
    base = base.split("/")[0]
    plant: Any = make_plant(base, track, **({"threads": int(opt)} if opt else {}))
    step = plant.step_scalar if name.endswith("/package") else plant.step
    return plant, step


def _threads(plant: Any, name: str) -> int:
    return 1 if name.endswith("/package") else int(getattr(plant, "threads", 1))


def _package_stepped(track: Track) -> Any:
    """``commonroad`` whose step and a_y are the package's scalar functions, per sample (what
    the plant was before it was batched), for the human-lap timing."""
    from mpcil.plants.commonroad import CommonRoadPlant

    class PackageStepped(CommonRoadPlant):
        def step(self, state: Any, u: Any, action: str, dt: float = 0.1) -> np.ndarray:
            return self.step_scalar(state, u, action, dt)

        def lateral_acceleration(self, state: Any) -> np.ndarray:
            from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

            out = []
            for z in self._as_state(state):
                mb = z[3:].tolist()
                steer = (z[1] - mb[2]) / self.steer_lag
                acc = self.speed_gains[0] * (self.v_x - mb[3]) + self.speed_gains[1] * z[2]
                out.append(vehicle_dynamics_mb(mb, [steer, acc], self.p)[10] + mb[5] * mb[3])
            return np.array(out)

    return PackageStepped(track)


def human_laps(
    plants: tuple[str, ...] = PLANT_CASES, laps: tuple[int, ...] = (1, 10), repeats: int = 3
) -> dict[str, dict[int, float]]:
    """Median CPU seconds of the calibrated human driving ``laps`` laps (batched) on each plant
    (``*/package``: one lap, once: it costs seconds per lap).

    Args:
        plants: the plant cases.
        laps: batch sizes (laps driven at once).
        repeats: repeats of each case.

    Returns:
        ``{plant: {laps: seconds}}``.
    """
    import warnings

    from mpcil.core.track import Track
    from mpcil.human.driver import HumanDriver
    from mpcil.plants import make_plant

    track = Track.paper()
    with warnings.catch_warnings():  # plants without a calibration borrow pacejka's
        warnings.simplefilter("ignore", UserWarning)
        drivers = {
            name: HumanDriver(
                _package_stepped(track) if name.endswith("/package") else make_plant(name, track)
            )
            for name in plants
        }
    times: dict[str, dict[int, list[float]]] = {n: {b: [] for b in laps} for n in plants}
    for r in range(repeats):
        for name, driver in drivers.items():
            for b in laps:
                if name.endswith("/package") and (b != laps[0] or r > 0):
                    continue
                c0 = time.process_time()
                driver.drive(n_laps=b, seed=0)
                times[name][b].append(time.process_time() - c0)
    return {n: {b: statistics.median(v) for b, v in t.items() if v} for n, t in times.items()}


def _window(
    plant: Any, step: Callable[..., np.ndarray], state: np.ndarray, n: int
) -> tuple[float, float]:
    """CPU and wall seconds per step over ``n`` steps of a gentle lane keeper."""
    wheelbase = 2.6
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(n):
        obs = plant.observe(state)
        plant.lateral_acceleration(state)
        u = wheelbase * plant.track.kappa(obs[:, 2] + 10.0) - 0.04 * obs[:, 3] - 0.5 * obs[:, 4]
        state = step(state, u, "delta", 0.1)
    return (time.process_time() - c0) / n, (time.perf_counter() - t0) / n


def run(
    plants: tuple[str, ...] = PLANT_CASES,
    batches: tuple[int, ...] = (1, 10),
    repeats: int = 9,
    steps: int = STEPS,
    human: bool = True,
    plant_threads: tuple[int, ...] = (),
) -> dict[str, Any]:
    """Time the plants' step: median wall and CPU time per step (us) for each (plant, batch), the
    batch ratios and (``human``) the CPU time of the human's laps on each plant.

    Args:
        plants: the plant cases.
        batches: batch sizes.
        repeats: repeats of each case.
        steps: steps per repeat.
        human: also time the human's laps.
        plant_threads: extra ``commonroad threads=t`` cases.

    Returns:
        The report: the machine, the settings and the figures per case.

    Raises:
        ValueError: a thread count that is not an integer >= 1.
    """
    from mpcil.bench.machine import machine
    from mpcil.core.track import Track

    if any(isinstance(t, bool) or not isinstance(t, int) or t < 1 for t in plant_threads):
        raise ValueError(f"plant threads must be integers >= 1, got {list(plant_threads)}")
    human_plants = plants
    plants = tuple(plants) + tuple(f"commonroad threads={t}" for t in plant_threads)
    track = Track.paper()
    rigs = {}
    threads = {}
    for name in plants:
        plant, step = _stepper(name, track)
        threads[name] = _threads(plant, name)
        for b in batches:
            s0 = np.zeros((b, 6))
            s0[:, 3] = np.linspace(-0.3, 0.3, b)
            state = plant.initial_state(s0)
            _window(plant, step, state, 2)  # builds and loads the compiled functions
            rigs[(name, b)] = (plant, step, state)
    cpu: dict[tuple[str, int], list[float]] = {k: [] for k in rigs}
    wall: dict[tuple[str, int], list[float]] = {k: [] for k in rigs}
    for _ in range(repeats):
        for key, (plant, step, state) in rigs.items():
            c, w = _window(plant, step, state, steps)
            cpu[key].append(c)
            wall[key].append(w)
    rows = []
    for name in plants:
        med = {b: statistics.median(cpu[(name, b)]) * 1e6 for b in batches}
        wmed = {b: statistics.median(wall[(name, b)]) * 1e6 for b in batches}
        rows.append(
            {
                "plant": name,
                "threads": threads[name],
                "us_per_step": med,
                "wall_us_per_step": wmed,
                "ratio_to_batch_1": {b: med[b] / med[batches[0]] for b in batches},
                "wall_ratio_to_batch_1": {b: wmed[b] / wmed[batches[0]] for b in batches},
                "lap_seconds": {b: med[b] * 864 * 1e-6 for b in batches},
                "wall_lap_seconds": {b: wmed[b] * 864 * 1e-6 for b in batches},
            }
        )
    laps = human_laps(human_plants) if human else {}
    return {
        "human_lap_cpu_seconds": laps,
        "machine": machine(),
        "load": [round(x, 2) for x in os.getloadavg()],
        "repeats": repeats,
        "steps": steps,
        "batches": list(batches),
        "rows": rows,
    }


def markdown(report: dict[str, Any]) -> str:
    """The report as a Markdown table (docs/plants.md).

    Args:
        report: what :func:`run` returned.

    Returns:
        The Markdown text.
    """
    bs = report["batches"]
    head = " | ".join(f"B={b} (us)" for b in bs)
    ratio = " | ".join(f"B={b} / B={bs[0]}" for b in bs[1:])
    n_cols = 3 + 2 * (len(bs) + max(0, len(bs) - 1))
    lines = [
        f"plant step + observe + a_y per 0.1 s step: wall time, and CPU time of this process "
        f"(all its threads), medians of {report['repeats']} windows of {report['steps']} steps "
        f"(load average {report['load'][0]})",
        "",
        f"| plant | threads | wall: {head} | wall: {ratio} | CPU: {head} | CPU: {ratio} "
        f"| 864-step lap at B={bs[0]} (wall s) |",
        "|---" * n_cols + "|",
    ]
    for r in report["rows"]:
        wall = " | ".join(f"{r['wall_us_per_step'][b]:.0f}" for b in bs)
        wratio = " | ".join(f"{r['wall_ratio_to_batch_1'][b]:.2f}" for b in bs[1:])
        cells = " | ".join(f"{r['us_per_step'][b]:.0f}" for b in bs)
        ratios = " | ".join(f"{r['ratio_to_batch_1'][b]:.2f}" for b in bs[1:])
        lines.append(
            f"| {r['plant']} | {r['threads']} | {wall} | {wratio} | {cells} | {ratios} "
            f"| {r['wall_lap_seconds'][bs[0]]:.2f} |"
        )
    laps = report.get("human_lap_cpu_seconds") or {}
    if laps:
        lines += [
            "",
            "| plant | the synthetic human: 1 lap (CPU s, all threads) | 10 laps, batched (CPU s) |",
            "|---|---|---|",
        ]
        for name, t in laps.items():
            ten = f"{t[10]:.2f}" if 10 in t else "(not run)"
            lines.append(f"| {name} | {t.get(1, float('nan')):.2f} | {ten} |")
    return "\n".join(lines)
