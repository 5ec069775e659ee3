"""``python -m mpcil.bench --rollout``: the time of one closed-loop step, split into the MPC solve
and everything else (target: the rest at most half the solve, docs/benchmarks.md#targets).

For every policy of Table 1 (``nn``/delta, ``mpc``/delta, ``nnmpc``/delta, ``nnmpc``/delta_rate
at 30 m and 9.72 m) on the default ``pacejka`` plant and every batch size it measures, in one run
and interleaved, the median over repeats of the time per step of

- **fwd**: :func:`mpcil.sim.rollout.simulate` under ``no_grad`` (what an evaluation lap pays);
- **fwd+bwd**: what state cloning runs (:class:`mpcil.algos.sc.StateCloning`): the loss over a
  :func:`mpcil.sim.rollout.differentiable_rollout` and its ``backward()`` (BPTT with the model's
  Jacobians, paper eq. 4, eq:bptt).

The **solve** share is the wall time spent inside the MPC backend's ``solve`` and ``vjp`` (the
forward solve and the gradient of ``u0``), measured by wrapping those two methods; **other** is
the rest of the step: plant step, features, network, model Jacobians, tensor glue and autograd.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.plants.base import Plant
    from mpcil.policies.base import Policy

ROLLOUT_CASES = (  # (policy, action, d_la, Table 1 rows)
    ("nn", "delta", 30.0, "1, 7"),
    ("mpc", "delta", 30.0, "2"),
    ("nnmpc", "delta", 30.0, "3"),
    ("nnmpc", "delta_rate", 30.0, "4"),
    ("nnmpc", "delta_rate", 9.72, "5, 6, 8"),
)
ROLLOUT_STEPS = 100  # an SC window: T = 10 s at dt = 0.1 s (paper sec. 4.5)
PASSES = 3


class SolveClock:
    """Accumulates the wall time spent in a backend's ``solve`` and ``vjp`` while installed
    (instance attributes that shadow the methods; :meth:`remove` restores them)."""

    def __init__(self, backend: Any) -> None:
        """Install the timers on ``backend`` (instance attributes over ``solve`` and ``vjp``).

        Args:
            backend: the policy's MPC backend.
        """
        self.backend, self.seconds, self.cpu_seconds, self.calls = backend, 0.0, 0.0, 0

        def timed(method: Any) -> Any:
            def call(*args: Any, **kwargs: Any) -> Any:
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    return method(*args, **kwargs)
                finally:
                    self.seconds += time.perf_counter() - t0
                    self.cpu_seconds += time.process_time() - c0
                    self.calls += 1

            return call

        backend.solve = timed(type(backend).solve.__get__(backend))
        backend.vjp = timed(type(backend).vjp.__get__(backend))

    def take(self) -> tuple[float, float]:
        """Wall and process (CPU, all threads) seconds accumulated since the last call.

        Returns:
            ``(wall, cpu)`` in s.
        """
        s, c, self.seconds, self.cpu_seconds = self.seconds, self.cpu_seconds, 0.0, 0.0
        return s, c

    def remove(self) -> None:
        """Restore the backend's own ``solve`` and ``vjp``."""
        del self.backend.solve, self.backend.vjp


def case_name(kind: str, action: str, d_la: float) -> str:
    """A case as ``--cases`` takes it.

    Args:
        kind: the policy (``nn``, ``mpc``, ``nnmpc``).
        action: ``delta`` or ``delta_rate``.
        d_la: look-ahead (m).

    Returns:
        ``policy/action/d_la``, e.g. ``nnmpc/delta_rate/9.72``.
    """
    return f"{kind}/{action}/{d_la:g}"


def start_states(track: Track, batch: int, action: str, seed: int = 0) -> np.ndarray:
    """Start observations near the centreline, spread along the first part of the road (so that a
    100-step window stays on it).

    Args:
        track: the road.
        batch: samples B.
        action: the policy's action (``delta_rate`` also draws delta).
        seed: the draw's seed.

    Returns:
        Observations (B, 6).
    """
    rng = np.random.default_rng(seed)
    obs = np.zeros((batch, 6))
    obs[:, 2] = rng.uniform(0.0, track.length - 400.0, batch)
    obs[:, 3] = rng.normal(-0.3, 0.3, batch)
    obs[:, 4] = rng.normal(0.0, 0.005, batch)
    obs[:, 1] = rng.normal(0.0, 0.005, batch)
    if action == "delta_rate":
        obs[:, 5] = rng.normal(0.0, 0.005, batch)
    return obs


class RolloutTiming:
    """One (policy, batch) case, timed one repeat at a time."""

    def __init__(
        self, policy: Policy, plant: Plant, obs0: np.ndarray, n_steps: int, clock: SolveClock | None
    ) -> None:
        """Prepare one case: the policy, the plant, the start states and an SC batch from them (a
        target at d = -0.3 m).

        Args:
            policy: the policy timed.
            plant: the plant.
            obs0: start observations (B, 6).
            n_steps: steps per rollout.
            clock: the MPC backend's solve clock, or None (no MPC).
        """
        import torch

        from mpcil.algos.sc import StateCloning

        self.policy, self.plant, self.obs0, self.n = policy, plant, obs0, n_steps
        self.sc = StateCloning(plant)
        target = torch.zeros(len(obs0), n_steps + 1, policy.nx, dtype=torch.float64)
        target[:, :, 3] = -0.3
        self.batch = {"states": target, "obs0": torch.as_tensor(obs0)}
        self.clock = clock
        self.times: dict[str, list[float]] = {
            k: []
            for k in (
                "fwd",
                "fwd_solve",
                "fb",
                "fb_solve",
                "fb_fwd",
                "fb_bwd",
                "fb_cpu",
                "fb_solve_cpu",
            )
        }
        self.failures = 0

    def _solve(self) -> tuple[float, float]:
        return (0.0, 0.0) if self.clock is None else self.clock.take()

    def once(self, keep: bool = True) -> None:
        """One repeat: a no-grad closed-loop rollout (what evaluation pays), then the SC loss forward
        and backward (what training pays), each split into the MPC solve and the rest.

        Args:
            keep: record the times; False warms up.

        Raises:
            RuntimeError: a non-finite SC loss.
        """
        import torch

        from mpcil.sim.rollout import simulate

        policy = self.policy
        policy.mpc_failures()
        self._solve()
        t0 = time.perf_counter()
        simulate(policy, self.plant, self.obs0, n_steps=self.n)
        t1 = time.perf_counter()
        fwd_solve, _ = self._solve()
        policy.zero_grad(set_to_none=True)
        c2, t2 = time.process_time(), time.perf_counter()
        loss = self.sc.loss(policy, self.batch)
        t3 = time.perf_counter()
        loss.backward()
        t4, c4 = time.perf_counter(), time.process_time()
        fb_solve, fb_solve_cpu = self._solve()
        self.failures += policy.mpc_failures()
        if not torch.isfinite(loss):
            raise RuntimeError("non-finite SC loss in the rollout benchmark")
        if keep:
            for k, v in (
                ("fwd", t1 - t0),
                ("fwd_solve", fwd_solve),
                ("fb", t4 - t2),
                ("fb_solve", fb_solve),
                ("fb_fwd", t3 - t2),
                ("fb_bwd", t4 - t3),
                ("fb_cpu", c4 - c2),
                ("fb_solve_cpu", fb_solve_cpu),
            ):
                self.times[k].append(v / self.n)

    def summary(self) -> dict[str, Any]:
        """The case's medians per step.

        Returns:
            Microseconds per step of the forward and forward + backward, their MPC-solve and other
            shares (the other share per repeat, then its median), the CPU times and the failures.
        """
        med = statistics.median
        us = {k: 1e6 * med(v) for k, v in self.times.items()}
        # "other" per repeat, then the median (not the difference of two medians)
        fwd_other = [a - b for a, b in zip(self.times["fwd"], self.times["fwd_solve"])]
        fb_other = [a - b for a, b in zip(self.times["fb"], self.times["fb_solve"])]
        cpu_other = [a - b for a, b in zip(self.times["fb_cpu"], self.times["fb_solve_cpu"])]
        return {
            "fwd_us": us["fwd"],
            "fwd_solve_us": us["fwd_solve"],
            "fwd_other_us": 1e6 * med(fwd_other),
            "fwd_bwd_us": us["fb"],
            "fwd_bwd_solve_us": us["fb_solve"],
            "fwd_bwd_other_us": 1e6 * med(fb_other),
            "fwd_bwd_fwd_part_us": us["fb_fwd"],
            "fwd_bwd_bwd_part_us": us["fb_bwd"],
            "fwd_bwd_cpu_us": us["fb_cpu"],
            "fwd_bwd_solve_cpu_us": us["fb_solve_cpu"],
            "fwd_bwd_other_cpu_us": 1e6 * med(cpu_other),
            "failures": int(self.failures),
        }


def step_path(policy: Policy, batch: int) -> str:
    """What runs the forward loop's step of ``policy`` at ``batch`` in SC's rollout: the
    ``path`` of the step its ``numpy_step`` hook gives (for the built-in policies: C features
    and network, the path of record wherever a C compiler is), or ``torch`` (the policy called
    every step).

    Args:
        policy: a policy.
        batch: samples per step.

    Returns:
        A short description, e.g. ``C features, C network``.
    """
    from mpcil.sim import rollout

    layer = getattr(policy, "mpc", None)
    recorder = rollout.RecordedMPC(layer) if layer is not None else None
    step = rollout.numpy_step(policy, batch, recorder)
    return "torch" if step is None else str(step.path)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time one closed-loop step per (policy case, batch), the repeats spread over the passes of
    the run (paper sec. 4.5: SC windows of 100 steps).

    Args:
        args: the parsed command line.

    Returns:
        The report: the command, the machine, the settings and one result per case.
    """
    import torch

    from mpcil.bench.machine import machine
    from mpcil.config.factories import make_policy
    from mpcil.core.track import Track
    from mpcil.plants import make_plant

    torch.set_num_threads(args.threads)
    track = Track.paper()
    thread_counts = list(getattr(args, "plant_threads", None) or [None])
    plants = {
        t: make_plant(args.plant, track, **({} if t is None else {"threads": t}))
        for t in thread_counts
    }
    cases: list[tuple[dict[str, Any], RolloutTiming]] = []
    clocks: list[SolveClock | None] = []
    for kind, action, d_la, rows in ROLLOUT_CASES:
        if args.cases and case_name(kind, action, d_la) not in args.cases:
            continue
        kw: dict[str, Any] = {} if kind == "nn" else {"d_la": d_la, "backend": "qp"}
        policy = make_policy(kind, track, action=action, seed=0, **kw)
        if kind == "nnmpc":
            policy.learn_mpc_weights(True)  # as in SC (paper sec. 4.5)
        clock = SolveClock(policy.mpc.backend) if policy.mpc is not None else None
        clocks.append(clock)
        for batch in args.batches:
            for plant in plants.values():
                timing = RolloutTiming(
                    policy, plant, start_states(track, batch, action), args.steps, clock
                )
                timing.once(keep=False)  # warm-up: compilation, caches
                row = {
                    "path": step_path(policy, batch),
                    "policy": kind,
                    "action": action,
                    "d_la": d_la,
                    "rows": rows,
                    "horizon": policy.horizon,
                    "batch": batch,
                    "plant_threads": getattr(plant, "threads", 1),
                    "steps": args.steps,
                    "repeats": args.repeats,
                }
                cases.append((row, timing))
    for k in range(PASSES):  # repeats spread over passes of the whole run, as in mpcil.bench
        for _, timing in cases:
            share = args.repeats // PASSES + (k < args.repeats % PASSES)
            for _ in range(share):
                timing.once()
        print(f"# pass {k + 1} of {PASSES} done", file=sys.stderr)
    results = []
    for row, timing in cases:
        row.update(timing.summary())
        results.append(row)
    for clock in clocks:
        if clock is not None:
            clock.remove()
    command = "python -m mpcil.bench " + " ".join(sys.argv[1:])
    return {
        "machine": machine(),
        "threads": args.threads,
        "repeats": args.repeats,
        "plant": args.plant,
        "command": command.strip(),
        "results": results,
    }


def markdown(report: dict[str, Any]) -> str:
    """The report as the Markdown table of docs/benchmarks.md.

    Args:
        report: what :func:`run` returned.

    Returns:
        The Markdown text.
    """
    m = report["machine"]
    lines = [
        f"`{report['command']}`",
        "",
        f"Machine: {m['cpu']}, nproc {m['nproc']}, torch {m['torch']}; torch threads "
        f"{report['threads']}; plant {report['plant']}; us per closed-loop step (all samples "
        f"of the batch), medians of {report['repeats']} repeats of a "
        f"{report['results'][0]['steps']}-step window spread over {PASSES} passes; solve = "
        f"MPC backend solve + vjp, other = everything else; CPU = process time (all "
        f"threads: the qp backend solves a batch on 2).",
        "",
        "| policy | action | d_la (N) | rows | batch | plant threads | fwd us | fwd solve "
        "| fwd other | fwd+bwd us | fwd+bwd solve | fwd+bwd other | other / solve "
        "| CPU solve | CPU other | failures | SC step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        horizon = f"{r['d_la']:g} ({r['horizon']})" if r["horizon"] else "-"
        ratio = (
            f"{r['fwd_bwd_other_us'] / r['fwd_bwd_solve_us']:.2f}"
            if r["fwd_bwd_solve_us"] > 0
            else "-"
        )
        lines.append(
            f"| {r['policy']} | {r['action']} | {horizon} | {r['rows']} | {r['batch']} "
            f"| {r.get('plant_threads', 1)} | {r['fwd_us']:.0f} | {r['fwd_solve_us']:.0f} | {r['fwd_other_us']:.0f} "
            f"| {r['fwd_bwd_us']:.0f} | {r['fwd_bwd_solve_us']:.0f} "
            f"| {r['fwd_bwd_other_us']:.0f} | {ratio} | {r['fwd_bwd_solve_cpu_us']:.0f} "
            f"| {r['fwd_bwd_other_cpu_us']:.0f} | {r['failures']} | {r.get('path', '-')} |"
        )
    return "\n".join(lines)
