"""Parity of the MPC backends: ``qp`` against ``cvxpylayers`` (the same QP: tight) and against
``casadi`` (the nonlinear problem: agreement up to the linearisation error)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mpcil.core.track import Track
from mpcil.mpc import MPCProblem, make_backend

CONFIGS = [(a, c) for a in ("delta", "delta_rate") for c in ("weights", "setpoint")]
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


@pytest.fixture(scope="module")
def track() -> Track:
    torch.set_num_threads(1)
    return Track.paper()


def near_centreline(p: MPCProblem, n: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Starts within 0.5 m of the centreline, small heading error, on curves and straights."""
    rng = np.random.default_rng(seed)
    x0 = np.zeros((n, p.nx))
    x0[:, 2] = np.linspace(150.0, 1050.0, n) + rng.uniform(-20, 20, n)
    x0[:, 3] = rng.uniform(-0.5, 0.5, n)
    x0[:, 4] = rng.uniform(-0.02, 0.02, n)
    x0[:, 1] = rng.uniform(-0.01, 0.01, n)
    if p.action == "delta_rate":
        x0[:, 5] = rng.uniform(-0.01, 0.01, n)
    th = rng.normal(0.0, 0.3, (n, p.n_theta))
    if p.cost == "setpoint":
        th[:, 1] *= 0.05  # phi_bar in rad
    return x0, th


def solve_and_grad(be, x0: np.ndarray, th: np.ndarray):
    u0, status, ctx = be.solve(x0, th)
    gx, gth = be.vjp(ctx, np.ones((len(x0), 1)))
    return u0, status, gx, gth


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("config", CONFIGS)
def test_qp_equals_cvxpylayers_near_centreline(track: Track, config: tuple) -> None:
    p = MPCProblem(track, config[0], 30.0, config[1])
    x0, th = near_centreline(p)
    uq, sq, gxq, gtq = solve_and_grad(make_backend("qp", p), x0, th)
    uc, sc, gxc, gtc = solve_and_grad(make_backend("cvxpylayers", p), x0, th)
    assert sq.converged.all() and sc.converged.all()
    np.testing.assert_allclose(uq, uc, atol=1e-5)
    assert rel(gxq, gxc) < 1e-5 and rel(gtq, gtc) < 1e-5


def test_qp_equals_cvxpylayers_with_lane_active(track: Track) -> None:
    p = MPCProblem(track, "delta_rate", 30.0, "setpoint")
    x0 = np.array([[-0.0131, -0.0487, 474.3787, 1.8583, -0.0234, -0.1367]])
    th = np.array([[0.513, 0.018, 1.412]])
    uq, _, gxq, gtq = solve_and_grad(make_backend("qp", p), x0, th)
    uc, _, gxc, gtc = solve_and_grad(make_backend("cvxpylayers", p), x0, th)
    np.testing.assert_allclose(uq, uc, atol=1e-5)
    assert rel(gxq, gxc) < 1e-4 and rel(gtq, gtc) < 1e-4


@pytest.mark.parametrize("config", CONFIGS)
def test_qp_close_to_casadi_near_centreline(track: Track, config: tuple) -> None:
    """The QP linearises f about the centreline reference; near it the states stay within
    ~0.5 m / 0.02 rad of the linearisation point, where the RK4 model's Jacobian changes by
    well under 1 % (test_mpc_qp checks the prediction error: < 2e-3 m over the horizon), so the
    first controls agree to 1 % of their size (plus 1e-4 rad for the solvers' tolerances) and the
    gradients to 3 %."""
    p = MPCProblem(track, config[0], 30.0, config[1])
    x0, th = near_centreline(p, n=8, seed=1)
    uq, sq, gxq, gtq = solve_and_grad(make_backend("qp", p), x0, th)
    un, sn, gxn, gtn = solve_and_grad(make_backend("casadi", p), x0, th)
    assert sq.converged.all() and sn.converged.all()
    assert np.abs(uq - un).max() <= 0.01 * np.abs(un).max() + 1e-4
    assert rel(gxq[:, [0, 1, 3, 4]], gxn[:, [0, 1, 3, 4]]) < 0.03
    assert rel(gtq, gtn) < 0.03


@pytest.mark.parametrize("name", ["qp", "cvxpylayers", "casadi"])
def test_start_outside_lane_steers_back_on_every_backend(track: Track, name: str) -> None:
    p = MPCProblem(track, "delta_rate", 9.72, "setpoint")
    x0 = np.zeros((2, p.nx))
    x0[:, 2] = [300.0, 700.0]
    x0[:, 3] = [2.8, -2.6]
    u0, status, gx, gth = solve_and_grad(make_backend(name, p), x0, np.zeros((2, 3)))
    assert status.converged.all() and np.isfinite(u0).all()
    assert np.isfinite(gx).all() and np.isfinite(gth).all()
    assert u0[0, 0] < 0 < u0[1, 0]


def test_layer_backward_through_cvxpylayers_equals_qp(track: Track) -> None:
    from mpcil.mpc import MPCLayer

    grads = []
    for name in ("qp", "cvxpylayers"):
        layer = MPCLayer(track, "delta", 30.0, "weights", backend=name)
        x0 = torch.tensor([[0.0, 0.01, 200.0, 0.4, -0.01]], dtype=torch.float64, requires_grad=True)
        th = torch.zeros(1, 4, dtype=torch.float64, requires_grad=True)
        layer(x0, th).sum().backward()  # MPCLayer runs the backends under no_grad
        grads.append((x0.grad.clone(), th.grad.clone()))
    for a, b in zip(*grads):
        assert torch.abs(a - b).max() <= 1e-5 * torch.abs(b).max()
