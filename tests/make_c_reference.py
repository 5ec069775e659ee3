"""Record the compiled solvers' outputs on fixed inputs (tests/data/c_reference.npz).

Run once with the code before a refactor of the C sources; tests/test_mpc_csrc.py then checks
that the refactored code reproduces them to 1e-12:

    MPCIL_CACHE=.cache python tests/make_c_reference.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpcil.core.track import Track
from mpcil.mpc.casadi_backend import CasadiBackend
from mpcil.mpc.problem import MPCProblem
from mpcil.mpc.qp_backend import QPBackend

CONFIGS = (
    ("delta", "weights", 30.0),
    ("delta_rate", "setpoint", 30.0),
    ("delta_rate", "setpoint", 9.72),
)
OUT = Path(__file__).parent / "data" / "c_reference.npz"


def inputs(problem: MPCProblem, seed: int, batch: int = 19) -> tuple[np.ndarray, ...]:
    """Fixed states across the track and lane (a few far outside it) and random theta."""
    rng = np.random.default_rng(seed)
    x0 = np.zeros((batch, problem.nx))
    x0[:, 2] = rng.uniform(0, problem.track.length, batch)
    x0[:, 3] = rng.uniform(-2.5, 2.5, batch)
    x0[:, 4] = rng.normal(0, 0.03, batch)
    x0[:, 0] = rng.normal(0, 0.02, batch)
    if problem.nx > 5:
        x0[:, 5] = rng.normal(0, 0.02, batch)
    theta = rng.normal(0, 0.7, (batch, problem.n_theta))
    if problem.cost == "setpoint":
        theta[:, 0] = rng.uniform(-1.5, 1.5, batch)
        theta[:, 1] = rng.normal(0, 0.02, batch)
    grad = rng.normal(size=(batch, 1))
    return x0, theta, grad


def outputs(backend, x0, theta, grad) -> dict[str, np.ndarray]:
    u0, status, ctx = backend.solve(x0, theta)
    gx, gth = backend.vjp(ctx, grad)
    return {
        "u0": u0,
        "converged": status.converged,
        "iterations": status.iterations,
        "gx": gx,
        "gth": gth,
    }


def record() -> dict[str, np.ndarray]:
    """Every configuration on both compiled backends (batch 19: full SIMD blocks, a remainder
    of 3 samples, and 1-lane tails when split over 2 threads)."""
    track = Track.paper()
    out: dict[str, np.ndarray] = {}
    for i, (action, cost, d_la) in enumerate(CONFIGS):
        problem = MPCProblem(track, action, d_la, cost)
        x0, theta, grad = inputs(problem, seed=10 + i)
        for name, backend in (
            ("qp", QPBackend(problem, engine="c", threads=2)),
            ("casadi", CasadiBackend(problem, threads=2)),
        ):
            for key, val in outputs(backend, x0, theta, grad).items():
                out[f"{name}/{action}/{cost}/{d_la}/{key}"] = np.asarray(val)
        for key, val in (("x0", x0), ("theta", theta), ("grad", grad)):
            out[f"in/{action}/{cost}/{d_la}/{key}"] = val
    return out


if __name__ == "__main__":
    np.savez(OUT, **record())
    print(f"wrote {OUT}")
