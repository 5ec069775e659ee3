"""CasADi backend of the MPC layer: exact model and curvature, implicit gradients against central
finite differences (in the lane and with active constraints), robustness, warm start, engines."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mpcil.core.track import Track
from mpcil.mpc import MPCLayer, MPCProblem, codegen
from mpcil.mpc.casadi_backend import CasadiBackend

TRACK = Track.paper()
TIGHT = {"tol": 1e-10, "threads": 1}
HW = 0.5 * TRACK.lane_width

# --------------------------------------------------------------------------- cases
# Free samples (no inequality active over the horizon) and samples with active constraints over
# the horizon (u0 itself free), found by a random search and pinned here.
IN_LANE = {
    "delta": [
        [0.0, 0.01, 120.0, 0.15, 0.005],
        [0.002, -0.02, 505.0, -0.2, -0.01],
        [0.0, 0.0, 980.0, 0.1, 0.0],
    ],
    "delta_rate": [
        [0.0, 0.01, 120.0, 0.15, 0.005, 0.01],
        [0.002, -0.02, 505.0, -0.2, -0.01, -0.02],
        [0.0, 0.0, 980.0, 0.1, 0.0, 0.0],
    ],
}
THETA_IN_LANE = {
    "weights": [[0.3, -0.2, 1.5, -0.2], [-0.5, 0.4, 1.0, 0.3], [0.0, 0.0, 1.0, 0.0]],
    "setpoint": [[-0.2, 0.01, 1.2], [0.3, -0.02, 0.8], [0.0, 0.0, 1.0]],
}
ACTIVE = {  # (x0, theta, what is active in the horizon)
    ("delta", "weights"): (
        [0.0, -0.0671, 452.5373, 0.7032, 0.0069],
        [-0.776, -0.8555, 0.0586, 1.7255],
        "lane",
    ),
    ("delta", "setpoint"): (
        [0.0, 0.062, 779.6538, 0.9697, 0.0101],
        [1.4539, 0.7246, -0.2733],
        "lane",
    ),
    ("delta_rate", "weights"): (
        [0.0, 0.0201, 203.5123, -1.3904, 0.0662, 0.0903],
        [1.3229, 2.2947, 0.7409, 0.4373],
        "u",
    ),
    ("delta_rate", "setpoint"): (
        [0.0, -0.0423, 329.7436, 0.557, -0.0061, 0.0007],
        [1.6975, 2.0003, 1.5813],
        "lane",
    ),
}
CONFIGS = [(a, c) for a in ("delta", "delta_rate") for c in ("weights", "setpoint")]


@pytest.fixture(scope="module")
def layers():
    """One tightly solved float64 layer per (action, cost); cost is a runtime input, so two
    compiled libraries serve all four."""
    return {(a, c): MPCLayer(TRACK, a, 30.0, c, backend="casadi", **TIGHT) for a, c in CONFIGS}


def fd_relative_error(layer: MPCLayer, x0: np.ndarray, theta: np.ndarray, eps: float = 1e-4):
    """max |IFT gradient - central FD| / max |FD| over the batch, for d(sum u0)/d(x0, theta)."""
    x = torch.tensor(x0, dtype=torch.float64, requires_grad=True)
    th = torch.tensor(theta, dtype=torch.float64, requires_grad=True)
    layer(x, th).sum().backward()
    grad = torch.cat([x.grad, th.grad], dim=1).numpy()
    fd = np.zeros_like(grad)
    with torch.no_grad():
        for j in range(x.shape[1] + th.shape[1]):
            for sign in (1.0, -1.0):
                xp, tp = x.clone(), th.clone()
                if j < x.shape[1]:
                    xp[:, j] += sign * eps
                else:
                    tp[:, j - x.shape[1]] += sign * eps
                fd[:, j] += sign * layer(xp, tp)[:, 0].numpy() / (2 * eps)
    return float(np.max(np.abs(grad - fd)) / np.max(np.abs(fd))), grad, fd


# --------------------------------------------------------------------------- model
def test_curvature_window_is_exact():
    problem = MPCProblem(TRACK, "delta", 30.0)
    win = codegen.CurvatureWindow.for_problem(problem)
    rng = np.random.default_rng(0)
    sigma0 = rng.uniform(-20.0, TRACK.length + 20.0, 500)
    kp = win.coefficients(sigma0)
    k = win.n_knots
    for frac in (0.0, 0.37, 1.0):
        s = sigma0 - win.back + frac * (win.back + win.ahead)
        kappa = (
            kp[:, 0]
            + kp[:, 1] * s
            + sum(kp[:, 2 + j] * np.maximum(0.0, s - kp[:, 2 + k + j]) for j in range(k))
        )
        np.testing.assert_allclose(kappa, TRACK.kappa(s), atol=1e-15)


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_generated_model_equals_mpc_model(action):
    problem = MPCProblem(TRACK, action, 30.0)
    win = codegen.CurvatureWindow.for_problem(problem)
    f_step, f_jac, _ = codegen.model_functions(problem, win)
    rng = np.random.default_rng(1)
    x = np.zeros((20, problem.nx))
    x[:, 0], x[:, 1] = rng.uniform(-0.05, 0.05, 20), rng.uniform(-0.3, 0.3, 20)
    x[:, 2], x[:, 3], x[:, 4] = (
        rng.uniform(0, TRACK.length, 20),
        rng.uniform(-2, 2, 20),
        rng.uniform(-0.3, 0.3, 20),
    )
    if action == "delta_rate":
        x[:, 5] = rng.uniform(-0.3, 0.3, 20)
    u = rng.uniform(-0.4, 0.4, (20, 1))
    kp = win.coefficients(x[:, 2])
    ours = np.array([np.asarray(f_step(x[i], u[i], kp[i])).ravel() for i in range(20)])
    np.testing.assert_allclose(ours, problem.model.step(x, u), rtol=1e-13, atol=1e-13)
    a_ref, b_ref = problem.model.jacobians(x, u)
    jac = np.array([np.asarray(f_jac(x[i], u[i], kp[i])[1]) for i in range(20)])
    np.testing.assert_allclose(jac[:, :, :-1], a_ref, atol=1e-12)
    np.testing.assert_allclose(jac[:, :, -1:], b_ref, atol=1e-12)


# --------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("action,cost", CONFIGS)
def test_gradients_match_finite_differences_in_lane(layers, action, cost):
    layer = layers[(action, cost)]
    x0, theta = np.array(IN_LANE[action]), np.array(THETA_IN_LANE[cost])
    rel, grad, _ = fd_relative_error(layer, x0, theta)
    assert layer.status.converged.all()
    sol = layer.backend.last_solution()
    for what in ("u_bound", "state_box", "lane"):
        assert not sol[what].any(), f"{what} active: not an in-lane case"
    assert np.abs(grad[:, :5]).max() > 1e-2
    assert rel <= 1e-4, rel


@pytest.mark.parametrize("action,cost", CONFIGS)
def test_gradients_match_finite_differences_with_active_constraints(layers, action, cost):
    layer = layers[(action, cost)]
    x0, theta, what = ACTIVE[(action, cost)]
    x0, theta = np.array([x0]), np.array([theta])
    rel, grad, _ = fd_relative_error(layer, x0, theta)
    problem = layer.problem
    sol = layer.backend.last_solution()
    X, U = sol["x"][0], sol["u"][0]
    if what == "lane":
        assert sol["lane"].any() and np.any(np.abs(np.abs(X[1:, 3]) - HW) < 1e-8), "lane not active"
    else:
        assert sol["u_bound"][0, 1:].any(), "steering bound not active"
        assert np.any(np.abs(np.abs(U[1:]) - problem.u_max) < 1e-8)
    assert not sol["u_bound"][0, 0] and abs(abs(U[0]) - problem.u_max) > 1e-3  # u0 free
    assert np.abs(grad).max() > 1e-2
    assert rel <= 1e-3, rel


def test_gradients_short_horizon():
    layer = MPCLayer(TRACK, "delta_rate", 9.72, "setpoint", backend="casadi", **TIGHT)
    assert layer.horizon == 7
    rel, _, _ = fd_relative_error(
        layer, np.array(IN_LANE["delta_rate"]), np.array(THETA_IN_LANE["setpoint"])
    )
    assert rel <= 1e-4, rel


def test_active_u0_bound_gives_zero_gradient(layers):
    layer = layers[("delta_rate", "setpoint")]
    x0 = torch.tensor([[0.0, 0.0, 100.0, 1.6, 0.03, 0.0]], dtype=torch.float64, requires_grad=True)
    th = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    u = layer(x0, th)
    assert abs(abs(u.item()) - layer.problem.u_max) < 1e-8
    u.sum().backward()
    assert torch.all(x0.grad == 0) and torch.all(th.grad == 0)


# --------------------------------------------------------------------------- engines
def test_compiled_engine_matches_interpreted_ipopt():
    problem = MPCProblem(TRACK, "delta_rate", 30.0, "setpoint")
    fast = CasadiBackend(problem, **TIGHT)
    ref = CasadiBackend(problem, codegen=False, tol=1e-10)
    assert fast.engine == "c" and ref.engine == "ipopt"
    x0 = np.array(IN_LANE["delta_rate"] + [ACTIVE[("delta_rate", "setpoint")][0]])
    th = np.array(THETA_IN_LANE["setpoint"] + [ACTIVE[("delta_rate", "setpoint")][1]])
    u_f, st_f, ctx_f = fast.solve(x0, th)
    u_r, st_r, ctx_r = ref.solve(x0, th)
    assert st_f.converged.all() and st_r.converged.all()
    np.testing.assert_allclose(u_f, u_r, atol=1e-7)
    g = np.array([[1.0], [-0.5], [2.0], [0.7]])
    for a, b in zip(fast.vjp(ctx_f, g), ref.vjp(ctx_r, g)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6 * np.abs(b).max())


def test_missing_compiler_falls_back_with_warning(monkeypatch):
    problem = MPCProblem(TRACK, "delta", 30.0, "weights")
    compiled = CasadiBackend(problem, **TIGHT)
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        backend = CasadiBackend(problem, cache_dir="/nonexistent-never-created", tol=1e-9)
    assert backend.engine == "ipopt"
    x0, th = np.array(IN_LANE["delta"][:1]), np.array(THETA_IN_LANE["weights"][:1])
    u, status, _ = backend.solve(x0, th)
    u_c, _, _ = compiled.solve(x0, th)
    assert compiled.engine == "c"
    assert status.converged.all()
    np.testing.assert_allclose(u, u_c, atol=1e-7)


def test_threads_give_identical_results():
    problem = MPCProblem(TRACK, "delta", 30.0, "weights")
    rng = np.random.default_rng(3)
    x0 = np.zeros((9, 5))
    x0[:, 2], x0[:, 3], x0[:, 4] = (
        rng.uniform(0, 1100, 9),
        rng.uniform(-1, 1, 9),
        rng.uniform(-0.02, 0.02, 9),
    )
    th = rng.normal(0, 0.3, (9, 4))
    one = CasadiBackend(problem, threads=1, warm_start=False)
    two = CasadiBackend(problem, threads=2, warm_start=False)
    u1, _, c1 = one.solve(x0, th)
    u2, _, c2 = two.solve(x0, th)
    np.testing.assert_array_equal(u1, u2)
    g = rng.normal(size=(9, 1))
    for a, b in zip(one.vjp(c1, g), two.vjp(c2, g)):
        np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- robustness
@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_start_outside_the_lane_steers_back(action):
    layer = MPCLayer(TRACK, action, 30.0, "weights", backend="casadi")
    model = layer.problem.model
    x = np.zeros((2, layer.nx))
    x[:, 2] = [300.0, 640.0]
    x[:, 3] = [2.6, -2.4]  # |d| > w/2 = 1.75
    th = torch.zeros(2, 4, dtype=torch.float64)
    d = [np.abs(x[:, 3])]
    with torch.no_grad():
        for _ in range(40):
            u = layer(torch.tensor(x), th).numpy()
            assert np.all(np.isfinite(u)) and not layer.status.fallback.any()
            x = model.step(x, u)
            d.append(np.abs(x[:, 3]))
    d = np.array(d)
    assert np.all(d[10] < d[0] - 0.5)  # steering back within a second
    assert np.all(d[-1] < HW)  # back in the lane after 4 s
    assert layer.failures == 0


def test_failure_injection_falls_back_without_raising():
    layer = MPCLayer(TRACK, "delta_rate", 30.0, "setpoint", backend="casadi", max_iter=0)
    x0 = torch.tensor(IN_LANE["delta_rate"], dtype=torch.float64, requires_grad=True)
    th = torch.tensor(THETA_IN_LANE["setpoint"], dtype=torch.float64, requires_grad=True)
    u = layer(x0, th)
    expected = layer.problem.fallback_control(x0.detach().numpy())
    np.testing.assert_array_equal(u.detach().numpy(), expected)
    assert layer.status.fallback.all() and not layer.status.converged.any()
    assert layer.failures == 3
    u.sum().backward()
    assert torch.all(x0.grad == 0) and torch.all(th.grad == 0)
    assert layer.reset_failures() == 3 and layer.failures == 0


def test_infeasible_sample_falls_back_alone():
    layer = MPCLayer(TRACK, "delta", 30.0, "weights", backend="casadi")
    x0 = np.array(IN_LANE["delta"])
    x0[1, 4] = 1.5  # heading error far beyond the hard box |phi| <= 0.8: no x_1 satisfies it
    x0 = torch.tensor(x0, requires_grad=True)
    th = torch.zeros(3, 4, dtype=torch.float64, requires_grad=True)
    u = layer(x0, th)
    assert layer.status.fallback.tolist() == [False, True, False]
    assert layer.failures == 1 and u[1, 0].item() == 0.0
    assert torch.isfinite(u).all()
    u.sum().backward()
    assert torch.all(x0.grad[1] == 0) and torch.all(th.grad[1] == 0)
    assert x0.grad[0].abs().max() > 0 and x0.grad[2].abs().max() > 0


# --------------------------------------------------------------------------- warm start, dtypes
def test_warm_start_is_consistent_with_cold_start():
    problem = MPCProblem(TRACK, "delta_rate", 30.0, "setpoint")
    warm = CasadiBackend(problem, tol=1e-10, threads=1)
    cold = CasadiBackend(problem, tol=1e-10, threads=1, warm_start=False)
    x0, th = np.array(IN_LANE["delta_rate"]), np.array(THETA_IN_LANE["setpoint"])
    u_a, st_a, _ = warm.solve(x0, th)
    u_b, st_b, _ = warm.solve(x0, th)  # same problem again: starts at the solution
    np.testing.assert_allclose(u_a, u_b, atol=1e-9)
    assert np.all(st_b.iterations <= 1) and np.all(st_a.iterations >= 2)
    # closed loop: the next state is the predicted one, the shifted guess is used
    x1 = problem.model.step(x0, u_a)
    u_w, st_w, _ = warm.solve(x1, th)
    u_c, st_c, _ = cold.solve(x1, th)
    np.testing.assert_allclose(u_w, u_c, atol=1e-8)
    assert st_w.iterations.sum() < st_c.iterations.sum()
    # a different batch size falls back to the cold guess
    u_1, st_1, _ = warm.solve(x1[:1], th[:1])
    np.testing.assert_allclose(u_1, u_c[:1], atol=1e-8)


def test_float32_inputs(layers):
    layer = layers[("delta", "setpoint")]
    x64 = torch.tensor(IN_LANE["delta"], dtype=torch.float64, requires_grad=True)
    t64 = torch.tensor(THETA_IN_LANE["setpoint"], dtype=torch.float64, requires_grad=True)
    x32 = x64.detach().float().requires_grad_(True)
    t32 = t64.detach().float().requires_grad_(True)
    u32 = layer(x32, t32)
    u32.sum().backward()
    layer(x64, t64).sum().backward()
    assert u32.dtype == torch.float32 and x32.grad.dtype == torch.float32
    assert t32.grad.dtype == torch.float32
    assert torch.allclose(x32.grad.double(), x64.grad, rtol=1e-3, atol=1e-5)
    assert torch.allclose(t32.grad.double(), t64.grad, rtol=1e-3, atol=1e-5)


def test_bad_options_are_rejected():
    problem = MPCProblem(TRACK, "delta", 30.0)
    with pytest.raises(ValueError, match="accepted: tol, max_iter"):
        CasadiBackend(problem, tolerance=1e-6)
    with pytest.raises(ValueError, match="threads"):
        CasadiBackend(problem, threads=0)
    backend = CasadiBackend(problem)
    with pytest.raises(ValueError, match=r"x0 must have shape \(B, 5\)"):
        backend.solve(np.zeros((2, 6)), np.zeros((2, 4)))


def test_layer_survives_deepcopy(layers):
    import copy

    layer = copy.deepcopy(layers[("delta", "weights")])
    x0 = torch.tensor(IN_LANE["delta"], dtype=torch.float64)
    th = torch.tensor(THETA_IN_LANE["weights"], dtype=torch.float64)
    np.testing.assert_allclose(
        layer(x0, th).numpy(), layers[("delta", "weights")](x0, th).numpy(), atol=1e-9
    )


def test_wide_random_starts_rarely_fail_and_match_ipopt():
    """Far-off starts (|d| up to 4 m, |phi| up to 0.3 rad, random theta): the SQP converges for
    nearly all of them, to IPOPT's solution."""
    problem = MPCProblem(TRACK, "delta_rate", 30.0, "weights")
    rng = np.random.default_rng(11)
    b = 300
    x0 = np.column_stack(
        [
            rng.uniform(-0.1, 0.1, b),
            rng.uniform(-0.5, 0.5, b),
            rng.uniform(-50, 1250, b),
            rng.uniform(-4, 4, b),
            rng.uniform(-0.3, 0.3, b),
            rng.uniform(-0.3, 0.3, b),
        ]
    )
    th = rng.normal(0.0, 1.0, (b, 4))
    backend = CasadiBackend(problem, warm_start=False)
    u, status, _ = backend.solve(x0, th)
    assert np.all(np.isfinite(u))
    assert status.fallback.sum() <= 3
    pick = np.flatnonzero(status.converged)[:3]
    u_ref, st_ref, _ = CasadiBackend(problem, codegen=False).solve(x0[pick], th[pick])
    assert st_ref.converged.all()
    np.testing.assert_allclose(u[pick], u_ref, atol=1e-6)


def test_library_cache_is_reused_and_unwritable_cache_is_tolerated(tmp_path):
    problem = MPCProblem(TRACK, "delta", 9.72, "weights")
    win = codegen.CurvatureWindow.for_problem(problem)
    source = codegen.library_source(problem, win)
    first = codegen.build_library(source, directory=tmp_path)
    assert first is not None and first.parent == tmp_path
    mtime = first.stat().st_mtime_ns
    assert codegen.build_library(source, directory=tmp_path) == first  # cached, not rebuilt
    assert first.stat().st_mtime_ns == mtime
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    other = codegen.build_library(source, directory=blocked / "cache")
    assert other is not None and other.exists()
