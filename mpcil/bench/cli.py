"""``python -m mpcil.bench``: time the MPC backends and check their gradients.

For every configuration (action, cost, lookahead), backend and batch size it measures, in one
run, the median over repeats of the forward time and of the forward + backward time of
``MPCLayer`` per sample, the ratio to cvxpylayers (the reference), and each backend's gradient
error against central finite differences (relative, the worst sample of a small batch).
Prints a Markdown table; ``--json PATH`` writes all results.

    python -m mpcil.bench                 # full run (a few minutes)
    python -m mpcil.bench --quick         # < 1 minute: fewer repeats, cvxpylayers at batch 1,
                                          # no qp-torch
    python -m mpcil.bench --backends qp --batches 64 --configs delta_rate/setpoint/30
    python -m mpcil.bench --rollout       # one closed-loop step per policy, solve vs the rest
                                          # (mpcil.bench.rollout; batches 1,10, 1 thread)
    python -m mpcil.bench --plants        # the plants' step time at batches 1,10 and the
                                          # human's laps on them (mpcil.bench.plants;
                                          # --quick: no human laps)
    python -m mpcil.bench --startup       # a job's fixed cost: skip a finished row, launch to
                                          # the first training step, a no-op 27-job sweep
                                          # (mpcil.bench.startup; --quick: no sweep)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcil.bench.machine import machine

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.mpc.problem import MPCProblem

DEFAULT_CONFIGS = ("delta/weights/30", "delta_rate/setpoint/30", "delta_rate/setpoint/9.72")
BACKENDS = ("qp", "qp-torch", "casadi", "cvxpylayers")  # qp-torch: the qp backend's torch engine


def parse_config(text: str) -> tuple[str, str, float]:
    """One benchmark configuration ``action/cost/d_la``.

    Args:
        text: e.g. ``delta_rate/setpoint/30``.

    Returns:
        ``(action, cost, d_la)`` with ``d_la`` in m.

    Raises:
        ValueError: not three parts, or a ``d_la`` that is not a number.
    """
    parts = text.split("/")
    if len(parts) != 3:
        raise ValueError(f"config {text!r} must read action/cost/d_la, e.g. delta_rate/setpoint/30")
    action, cost, d_la = parts
    try:
        return action, cost, float(d_la)
    except ValueError:
        raise ValueError(f"config {text!r}: d_la must be a number of metres") from None


def states(problem: MPCProblem, batch: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Representative inputs: starts near the centreline all along the track, theta near the
    paper's initial value.

    Args:
        problem: the MPC problem.
        batch: samples B.
        seed: the draw's seed.

    Returns:
        ``(x0, theta)`` of shapes (B, nx) and (B, n_theta).
    """
    rng = np.random.default_rng(seed)
    x0 = np.zeros((batch, problem.nx))
    x0[:, 2] = rng.uniform(0.0, problem.track.length, batch)
    x0[:, 3] = rng.normal(-0.3, 0.4, batch)
    x0[:, 4] = rng.normal(0.0, 0.01, batch)
    x0[:, 1] = rng.normal(0.0, 0.01, batch)
    if problem.action == "delta_rate":
        x0[:, 5] = rng.normal(0.0, 0.01, batch)
    theta = problem.default_theta() + rng.normal(0.0, 0.1, (batch, problem.n_theta))
    return x0, theta


PASSES = 3  # the repeats of every case are split over this many passes of the whole run


class Timing:
    """Timings of one (layer, batch) case, one repeat at a time (:func:`run` spreads each case's
    repeats over several passes of the whole run)."""

    def __init__(self, layer: Any, x0: np.ndarray, theta: np.ndarray) -> None:
        """Prepare the case's inputs as tensors.

        Args:
            layer: the MPC layer timed.
            x0: initial states (B, nx).
            theta: parameters (B, n_theta).
        """
        import torch

        self.layer, self.n = layer, len(x0)
        self.xt, self.tt = torch.as_tensor(x0), torch.as_tensor(theta)
        self.fwd: list[float] = []
        self.fb: list[float] = []
        self.cpu: list[float] = []
        self.nograd: list[float] = []
        self.failures = 0
        self.u: Any = None

    def once(self, keep: bool = True) -> None:
        """One repeat: a no-grad forward (what a rollout pays), a forward that prepares the backward,
        and forward + backward (wall and process time).

        Args:
            keep: record the times; False warms up.
        """
        import torch

        layer, xt, tt = self.layer, self.xt, self.tt
        with torch.no_grad():
            t0 = time.perf_counter()
            layer(xt, tt)
            t_ng = time.perf_counter() - t0
        a, b = xt.clone().requires_grad_(True), tt.clone().requires_grad_(True)
        t0 = time.perf_counter()
        self.u = layer(a, b)
        t1 = time.perf_counter()
        self.failures += layer.status.n_failed
        a, b = xt.clone().requires_grad_(True), tt.clone().requires_grad_(True)
        c2, t2 = time.process_time(), time.perf_counter()
        layer(a, b).sum().backward()
        t3, c3 = time.perf_counter(), time.process_time()
        if keep:
            self.nograd.append(t_ng)
            self.fwd.append(t1 - t0)
            self.fb.append(t3 - t2)
            self.cpu.append(c3 - c2)

    def summary(self) -> dict[str, Any]:
        """The case's medians and minima per sample.

        Returns:
            ``fwd_us``, ``fwd_bwd_us``, ``fwd_nograd_us`` (medians, microseconds per sample), their
            minima, the CPU time of forward + backward, the mean solver iterations, the failures and
            whether the last ``u0`` was finite.
        """
        n, med = self.n, statistics.median
        return {
            "fwd_us": 1e6 * med(self.fwd) / n,
            "fwd_bwd_us": 1e6 * med(self.fb) / n,
            "fwd_nograd_us": 1e6 * med(self.nograd) / n,
            "fwd_us_min": 1e6 * min(self.fwd) / n,
            "fwd_bwd_us_min": 1e6 * min(self.fb) / n,
            "fwd_bwd_cpu_us": 1e6 * med(self.cpu) / n,
            "iterations_mean": float(np.mean(self.layer.status.iterations)),
            "failures": int(self.failures),
            "u0_finite": bool(np.isfinite(self.u.detach().numpy()).all()),
        }


def gradient_error(backend: Any, x0: np.ndarray, theta: np.ndarray, h: float = 1e-4) -> float:
    """How far a backend's VJP is from central differences of ``u0``.

    Args:
        backend: the backend (``solve``, ``vjp``).
        x0: initial states (B, nx).
        theta: parameters (B, n_theta).
        h: the difference step.

    Returns:
        The worst per-sample ``max |g - g_fd| / max |g_fd|`` over ``x0`` and ``theta``; NaN when
        no sample has a nonzero gradient.
    """
    u0, status, ctx = backend.solve(x0, theta)
    gx, gth = backend.vjp(ctx, np.ones((len(x0), 1)))
    grad = np.concatenate([gx, gth], 1)
    fd = np.zeros_like(grad)
    inputs = [x0, theta]
    col = 0
    for which in (0, 1):
        for j in range(inputs[which].shape[1]):
            plus = [x0.copy(), theta.copy()]
            minus = [x0.copy(), theta.copy()]
            plus[which][:, j] += h
            minus[which][:, j] -= h
            fd[:, col] = (
                backend.solve(*plus, need_grad=False)[0] - backend.solve(*minus, need_grad=False)[0]
            )[:, 0] / (2 * h)
            col += 1
    scale = np.abs(fd).max(1)
    ok = status.converged & (scale > 0)
    if not ok.any():
        return float("nan")
    return float((np.abs(grad - fd).max(1)[ok] / scale[ok]).max())


def make_layer(
    track: Track, action: str, cost: str, d_la: float, name: str, threads: int, casadi_warm: bool
) -> Any:
    """The MPC layer of one benchmark case.

    Args:
        track: the road.
        action: ``delta`` or ``delta_rate``.
        cost: ``weights`` or ``setpoint``.
        d_la: look-ahead (m).
        name: the backend (``qp``, ``qp-torch``: the qp backend's torch engine, ``casadi``,
            ``cvxpylayers``).
        threads: the backend's threads.
        casadi_warm: warm-start the CasADi backend.

    Returns:
        The :class:`mpcil.mpc.MPCLayer`.
    """
    from mpcil.mpc import MPCLayer

    opts: dict[str, Any] = {}
    if name == "casadi":
        opts = {"threads": threads, "warm_start": casadi_warm}
    elif name == "qp":
        opts = {"threads": threads}
    elif name == "qp-torch":
        name, opts = "qp", {"engine": "torch"}
    return MPCLayer(track, action, d_la, cost, backend=name, **opts)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time every (configuration, backend, batch) case, the repeats spread over :data:`PASSES`
    passes of the whole run, and check each backend's gradient against finite differences.

    Args:
        args: the parsed command line.

    Returns:
        The report: the command, the machine, the settings and one result per case.
    """
    import torch

    from mpcil.core.track import Track

    torch.set_num_threads(args.threads)
    track = Track.paper()
    configs = [parse_config(c) for c in args.configs]
    cases = []  # (row without timings, Timing, repeats)
    for action, cost, d_la in configs:
        for name in args.backends:
            try:
                layer = make_layer(track, action, cost, d_la, name, args.threads, args.casadi_warm)
            except Exception as exc:  # noqa: BLE001 - report a missing backend, keep going
                print(f"# {name} unavailable for {action}/{cost}/{d_la}: {exc}", file=sys.stderr)
                continue
            p = layer.problem
            x_fd, t_fd = states(p, 4, seed=1)
            grad_err = gradient_error(layer.backend, x_fd, t_fd)
            for batch in args.batches:
                if name == "cvxpylayers" and batch > args.cvxpy_max_batch:
                    continue
                x0, theta = states(p, batch)
                reps = args.repeats if name != "cvxpylayers" else max(1, min(args.repeats, 3))
                timing = Timing(layer, x0, theta)
                timing.once(keep=False)  # warm-up: compilation, caches, thread pools
                cases.append(
                    (
                        {
                            "action": action,
                            "cost": cost,
                            "d_la": d_la,
                            "horizon": p.horizon,
                            "backend": name,
                            "batch": batch,
                            "repeats": reps,
                            "grad_rel_err": grad_err,
                        },
                        timing,
                        reps,
                    )
                )
    # PASSES passes over all cases, each case timed back to back within a pass (warm caches,
    # after one untimed call) and its repeats spread over the whole run, so that a disturbance
    # of the shared machine does not fall on one case alone; medians over all passes
    for k in range(PASSES):
        for _, timing, reps in cases:
            share = reps // PASSES + (k < reps % PASSES)
            if share:
                timing.once(keep=False)
                for _ in range(share):
                    timing.once()
        print(f"# pass {k + 1} of {PASSES} done", file=sys.stderr)
    results = []
    for row, timing, _ in cases:
        row.update(timing.summary())
        results.append(row)
        print(
            f"# {row['backend']:11s} {row['action']}/{row['cost']}/{row['d_la']:g} "
            f"N={row['horizon']} B={row['batch']}: fwd {row['fwd_us']:.0f} us, "
            f"fwd+bwd {row['fwd_bwd_us']:.0f} us per sample",
            file=sys.stderr,
        )
    for row in results:
        ref = [
            r
            for r in results
            if r["backend"] == "cvxpylayers"
            and r["batch"] == row["batch"]
            and (r["action"], r["cost"], r["d_la"]) == (row["action"], row["cost"], row["d_la"])
        ]
        row["speedup_vs_cvxpylayers"] = ref[0]["fwd_bwd_us"] / row["fwd_bwd_us"] if ref else None
    command = "python -m mpcil.bench " + " ".join(sys.argv[1:])
    return {
        "machine": machine(),
        "threads": args.threads,
        "repeats": args.repeats,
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
        f"Machine: {m['cpu']}, nproc {m['nproc']}, torch {m['torch']}; "
        f"threads {report['threads']}; wall-clock medians of {report['repeats']} repeats "
        f"(cvxpylayers at most 3) spread over {PASSES} passes of the run; gradient error: worst of 4 samples vs central differences "
        f"(h = 1e-4); CPU = process time summed over threads.",
        "",
        "| action | cost | d_la (N) | backend | batch | fwd no-grad us/sample | fwd us/sample "
        "| fwd+bwd us/sample | fwd+bwd CPU us/sample | x faster than cvxpylayers "
        "| grad rel. err vs FD | failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        ratio = "" if r["speedup_vs_cvxpylayers"] is None else f"{r['speedup_vs_cvxpylayers']:.1f}"
        lines.append(
            f"| {r['action']} | {r['cost']} | {r['d_la']:g} ({r['horizon']}) | {r['backend']} "
            f"| {r['batch']} | {r['fwd_nograd_us']:.0f} | {r['fwd_us']:.0f} | {r['fwd_bwd_us']:.0f} "
            f"| {r['fwd_bwd_cpu_us']:.0f} | {ratio} "
            f"| {r['grad_rel_err']:.1e} | {r['failures']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m mpcil.bench``: time the MPC backends (or, with ``--rollout``, ``--plants`` or
    ``--startup``, the other benchmarks) and print or write the report.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    ap = argparse.ArgumentParser(prog="python -m mpcil.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--rollout",
        action="store_true",
        help="time one closed-loop step per policy (fwd, and fwd+bwd as state cloning "
        "runs it), split into the MPC solve and everything else",
    )
    ap.add_argument(
        "--plants",
        action="store_true",
        help="time the plants' step per batch size (mpcil.bench.plants)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="--rollout: steps of the timed window (default 100, an SC window)",
    )
    ap.add_argument(
        "--startup",
        action="store_true",
        help="time a job's fixed cost: skip a finished row, launch to the first training "
        "step, a no-op rerun of a finished 27-job sweep (mpcil.bench.startup)",
    )
    ap.add_argument(
        "--store",
        metavar="DIR",
        default=None,
        help="--startup: the scratch directory, kept (its finished runs are reused by the next "
        "call; default: a temporary one)",
    )
    ap.add_argument("--plant", default="pacejka", help="--rollout: the plant (default pacejka)")
    ap.add_argument(
        "--cases",
        default=None,
        help="--rollout: comma list of policy/action/d_la (default: all Table 1 "
        "policies, e.g. nnmpc/delta_rate/9.72)",
    )
    ap.add_argument(
        "--quick", action="store_true", help="fewer repeats, cvxpylayers at batch 1 only"
    )
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    ap.add_argument(
        "--plant-threads",
        default="",
        help="--plants: comma list of thread counts, one extra 'commonroad threads=t' row each "
        "(commonroad's own row runs its default, plant.threads=2); --rollout: every case once "
        "per plant thread count, interleaved in the run (default: the plant's default)",
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch and casadi threads (default 2; --rollout: torch threads, default 1 "
        "as in a training run)",
    )
    ap.add_argument(
        "--backends",
        default=None,
        help="comma list of qp, qp-torch, casadi, cvxpylayers "
        "(default: all; --quick: all but qp-torch)",
    )
    ap.add_argument(
        "--batches",
        default=None,
        help="comma list of batch sizes (default 1,10,64; --rollout: 1,10)",
    )
    ap.add_argument(
        "--configs",
        default=",".join(DEFAULT_CONFIGS),
        help="comma list of action/cost/d_la (default: %(default)s)",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timing repeats (default 15, quick 3; --startup: launches per figure, default 3)",
    )
    ap.add_argument(
        "--cvxpy-max-batch",
        type=int,
        default=None,
        help="largest batch timed with cvxpylayers (default 64, quick 1)",
    )
    ap.add_argument(
        "--casadi-warm",
        action="store_true",
        help="let the casadi backend warm-start from its previous solution (default: cold)",
    )
    args = ap.parse_args(argv)
    if args.threads is None:
        args.threads = 1 if args.rollout else 2
    if args.batches is None:
        args.batches = "1,10" if args.rollout or args.plants else "1,10,64"
    if args.startup:
        return _main_startup(ap, args)
    if args.rollout:
        return _main_rollout(ap, args)
    if args.plants:
        return _main_plants(ap, args)
    if args.backends is None:
        args.backends = ",".join(b for b in BACKENDS if not (args.quick and b == "qp-torch"))
    try:
        args.backends = [b for b in args.backends.split(",") if b]
        bad = sorted(set(args.backends) - set(BACKENDS))
        if bad:
            raise ValueError(f"unknown backend(s) {bad}; accepted: {', '.join(BACKENDS)}")
        args.batches = [int(b) for b in args.batches.split(",") if b]
        if not args.batches or min(args.batches) < 1:
            raise ValueError("batch sizes must be positive integers")
        args.configs = [c for c in args.configs.split(",") if c]
        for c in args.configs:
            parse_config(c)
        if args.threads < 1:
            raise ValueError("--threads must be >= 1")
    except ValueError as exc:
        ap.error(str(exc))
    if args.repeats is None:
        args.repeats = 3 if args.quick else 15
    if args.cvxpy_max_batch is None:
        args.cvxpy_max_batch = 1 if args.quick else 64
    report = run(args)
    print(markdown(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


def _plant_threads(text: str) -> tuple[int, ...]:
    """``--plant-threads``: a comma list of thread counts (ValueError if not integers >= 1)."""
    try:
        counts = tuple(int(t) for t in text.split(",") if t)
    except ValueError:
        counts = (0,)
    if counts and min(counts) < 1:
        raise ValueError(f"--plant-threads must be a comma list of integers >= 1, got {text!r}")
    return counts


def _main_rollout(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from mpcil.bench import rollout as bench_rollout

    try:
        args.batches = [int(b) for b in args.batches.split(",") if b]
        if not args.batches or min(args.batches) < 1:
            raise ValueError("batch sizes must be positive integers")
        if args.threads < 1:
            raise ValueError("--threads must be >= 1")
        known = [bench_rollout.case_name(*c[:3]) for c in bench_rollout.ROLLOUT_CASES]
        args.cases = [c for c in (args.cases or "").split(",") if c]
        bad = sorted(set(args.cases) - set(known))
        if bad:
            raise ValueError(f"unknown case(s) {bad}; accepted: {', '.join(known)}")
        args.steps = bench_rollout.ROLLOUT_STEPS if args.steps is None else args.steps
        if args.steps < 1:
            raise ValueError("--steps must be >= 1")
        from mpcil.plants import PLANTS

        if args.plant not in PLANTS:
            raise ValueError(f"unknown plant {args.plant!r}; accepted: {', '.join(sorted(PLANTS))}")
        args.plant_threads = list(_plant_threads(args.plant_threads))
    except ValueError as exc:
        ap.error(str(exc))
    if args.repeats is None:
        args.repeats = 3 if args.quick else 9
    report = bench_rollout.run(args)
    print(bench_rollout.markdown(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


def _main_startup(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from pathlib import Path

    from mpcil.bench import startup as bench_startup

    repeats = 3 if args.repeats is None else args.repeats
    if repeats < 1:
        ap.error("--repeats must be >= 1")
    store = Path(args.store) if args.store else None
    report = bench_startup.run(repeats, store, sweep=not args.quick)
    report["command"] = ("python -m mpcil.bench " + " ".join(sys.argv[1:])).strip()
    print(bench_startup.markdown(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


def _main_plants(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from mpcil.bench import plants as bench_plants

    try:
        batches = tuple(int(b) for b in args.batches.split(",") if b)
        if not batches or min(batches) < 1:
            raise ValueError("batch sizes must be positive integers")
        steps = bench_plants.STEPS if args.steps is None else args.steps
        if steps < 1:
            raise ValueError("--steps must be >= 1")
        plant_threads = _plant_threads(args.plant_threads)
    except ValueError as exc:
        ap.error(str(exc))
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 9)
    report = bench_plants.run(
        bench_plants.PLANT_CASES,
        batches,
        repeats,
        steps,
        human=not args.quick,
        plant_threads=plant_threads,
    )
    print(bench_plants.markdown(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0
