"""The ``qp`` backend: linearisation table, condensing, batched IPM, KKT adjoint, failures."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import torch

from mpcil.core.track import Track
from mpcil.mpc import MPCLayer, MPCProblem, qp_kernel
from mpcil.mpc.condense import Condenser, reference_numpy
from mpcil.mpc.qp_backend import BatchedIPM, QPBackend

CONFIGS = [(a, c) for a in ("delta", "delta_rate") for c in ("weights", "setpoint")]

# One sample per constraint regime, found by a search over random starts and parameters and
# frozen here; each test re-checks the regime it claims, so a change of the QP cannot silently
# turn an "active" case into an easy one. Keys: none (strictly inside every constraint), lane
# (soft lane active), box (hard box on yaw rate / sideslip, or on the steering rate at k >= 1,
# with u0 itself interior).
CASES = {
    ("delta", "weights"): {
        "none": ([-0.0008, 0.023, 1076.6566, -1.2622, 0.0767], [1.542, 3.983, 1.264, -0.677]),
        "lane": ([-0.0139, 0.063, 1003.4647, -1.735, -0.0705], [-1.265, -0.9, 4.081, -0.589]),
        "box": ([0.0175, 0.0368, 14.1528, 1.0016, -0.1247], [1.655, -0.592, -0.458, 0.452]),
    },
    ("delta", "setpoint"): {
        "none": ([0.0038, -0.0247, 712.3784, 1.4601, -0.077], [0.907, -0.076, -0.343]),
        "lane": ([0.0158, -0.0442, 644.4663, -1.7719, -0.0769], [-0.104, -0.026, 4.824]),
        "box": ([0.0054, -0.0547, 715.3182, 0.1446, -0.1282], [-0.291, 0.03, -3.185]),
    },
    ("delta_rate", "weights"): {
        "none": (
            [-0.0125, 0.0261, 233.4896, -0.4882, 0.0643, 0.1012],
            [1.565, 2.807, 0.173, 0.307],
        ),
        "lane": (
            [-0.002, 0.0128, 41.4253, 1.9589, -0.0353, -0.1706],
            [-1.425, -1.301, 0.364, -0.667],
        ),
        "box": (
            [-0.0113, -0.0238, 576.0262, -1.4939, 0.0471, 0.2563],
            [0.839, 0.477, 0.466, 0.762],
        ),
    },
    ("delta_rate", "setpoint"): {
        "none": ([-0.0116, 0.0727, 452.5398, -0.163, 0.1366, -0.0352], [0.318, -0.056, -0.169]),
        "lane": ([-0.0131, -0.0487, 474.3787, 1.8583, -0.0234, -0.1367], [0.513, 0.018, 1.412]),
        "box": ([0.0009, -0.0212, 815.4034, -0.6926, -0.0885, 0.1868], [0.676, 0.099, -0.499]),
    },
}


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


ENGINES = ["c", "torch"] if qp_kernel.find_compiler() is not None else ["torch"]


@pytest.fixture(scope="module")
def all_backends(track: Track) -> dict:
    torch.set_num_threads(1)
    return {
        (a, c, e): QPBackend(MPCProblem(track, a, 30.0, c), engine=e, threads=1)
        for a, c in CONFIGS
        for e in ENGINES
    }


@pytest.fixture(scope="module", params=ENGINES)
def backends(request, all_backends: dict) -> dict:
    return {(a, c): be for (a, c, e), be in all_backends.items() if e == request.param}


def final_iterate(ctx) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(u, s, t)`` of the final IPM iterate, whichever engine produced ``ctx``."""
    if ctx.arrays is not None:
        return tuple(torch.as_tensor(ctx.arrays[k]) for k in ("u", "s", "t"))
    return ctx.result.u, ctx.result.s, ctx.result.t


def regime(be: QPBackend, ctx, i: int) -> dict[str, bool]:
    """Which constraints are active at sample ``i``'s solution (and whether any is borderline)."""
    _, s, t = final_iterate(ctx)
    nv, nl = be.condenser.nv, be.problem.horizon
    tmin = torch.minimum(t[i, :nv], t[i, nv : 2 * nv])
    act = tmin < 1e-7
    act[:nl] |= s[i] > 1e-7
    sl = be.condenser.row_slices()
    hard = act.clone()
    hard[sl["d"]] = False
    return {
        "lane": bool(act[sl["d"]].any()),
        "hard": bool(hard.any()),
        "u0": bool(act[sl["u"]][0]),
        "borderline": bool(((tmin < 1e-3) & ~act).any()),
    }


def central_fd(be: QPBackend, x0: np.ndarray, th: np.ndarray, h: float = 1e-6):
    fx, ft = np.zeros_like(x0), np.zeros_like(th)
    for j in range(x0.shape[1]):
        e = np.zeros_like(x0)
        e[:, j] = h
        fx[:, j] = (be.solve(x0 + e, th)[0] - be.solve(x0 - e, th)[0])[:, 0] / (2 * h)
    for j in range(th.shape[1]):
        e = np.zeros_like(th)
        e[:, j] = h
        ft[:, j] = (be.solve(x0, th + e)[0] - be.solve(x0, th - e)[0])[:, 0] / (2 * h)
    return fx, ft


# ---------------------------------------------------------------------- linearisation
@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_table_matches_exact_rk4_jacobians(track: Track, action: str) -> None:
    p = MPCProblem(track, action, 30.0, "weights")
    cd = Condenser(p)
    s = np.random.default_rng(0).uniform(-20.0, track.length + 20.0, 500)
    x_ref, u_ref = reference_numpy(p, s)
    a, b = p.model.jacobians(x_ref, u_ref[:, None])
    e = (
        p.model.step(x_ref, u_ref[:, None])
        - reference_numpy(p, s + p.v_x * p.dt)[0]
        - b[:, :, 0] * u_ref[:, None]
    )
    ai, bi, ei = (t.numpy() for t in cd.table.interp(torch.as_tensor(s)))
    # kinks of kappa(sigma) make A(s) jump by ~dt v kappa'; linear interpolation smooths them
    # over one 0.25 m cell only: errors stay at the 1e-5 level, far below the linearisation's
    assert np.abs(ai - a).max() < 1e-4
    assert np.abs(bi - b[:, :, 0]).max() < 1e-6
    assert np.abs(ei - e).max() < 1e-4


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_condensed_outputs_equal_linear_rollout_and_track_nonlinear_model(
    track: Track, action: str
) -> None:
    p = MPCProblem(track, action, 30.0, "weights")
    cd = Condenser(p)
    rng = np.random.default_rng(1)
    x0 = np.zeros((5, p.nx))
    x0[:, 2] = rng.uniform(0, track.length, 5)
    x0[:, 3] = rng.uniform(-1, 1, 5)
    x0[:, 4] = rng.uniform(-0.03, 0.03, 5)
    u = rng.uniform(-0.01, 0.01, (5, p.horizon))
    if action == "delta":
        u += reference_numpy(p, x0[:, 2])[1][:, None]
    qp = cd(torch.as_tensor(x0), torch.zeros(5, p.n_theta, dtype=torch.float64))
    v = (qp.Y @ torch.as_tensor(u).unsqueeze(2)).squeeze(2) + qp.y0
    lin = cd.predict(torch.as_tensor(x0), torch.as_tensor(u)).numpy()
    sl = cd.row_slices()
    names = p.state_names
    for ch in cd.channels:
        np.testing.assert_allclose(v[:, sl[ch]].numpy(), lin[:, :, names.index(ch)], atol=1e-12)
    np.testing.assert_allclose(v[:, sl["u"]].numpy(), u, atol=1e-15)
    x = x0.copy()
    for k in range(p.horizon):  # linearisation error of the nonlinear RK4 model
        x = p.model.step(x, u[:, k : k + 1])
        assert np.abs(x[:, [3, 4]] - lin[:, k, [3, 4]]).max() < 2e-3


# ---------------------------------------------------------------------- solution
@pytest.mark.parametrize("config", CONFIGS)
def test_ipm_solution_matches_clarabel(backends: dict, config: tuple) -> None:
    be = backends[config]
    cases = CASES[config]
    x0 = np.array([v[0] for v in cases.values()])
    th = np.array([v[1] for v in cases.values()])
    u0, status, ctx = be.solve(x0, th)
    assert status.converged.all()
    q = be.build(torch.as_tensor(x0), torch.as_tensor(th)).detached()
    u_ipm = final_iterate(ctx)[0]
    for i in range(len(x0)):
        y, y0, c, tau, b = (t.numpy() for t in (q.Y[i], q.y0[i], q.cost[i], q.target[i], q.bound))
        nl = q.n_lane
        u = cp.Variable(y.shape[1])
        s = cp.Variable(nl)
        v = y @ u + y0
        obj = (
            0.5 * cp.sum(cp.multiply(c, cp.square(v - tau)))
            + q.rho1 * cp.sum(s)
            + q.rho2 * cp.sum_squares(s)
        )
        cons = [
            v[:nl] <= b[:nl] + s,
            -v[:nl] <= b[:nl] + s,
            s >= 0,
            v[nl:] <= b[nl:],
            -v[nl:] <= b[nl:],
        ]
        cp.Problem(cp.Minimize(obj), cons).solve(
            solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12
        )
        np.testing.assert_allclose(u_ipm[i].numpy(), u.value, atol=2e-6)


@pytest.mark.skipif(len(ENGINES) < 2, reason="no C compiler: the kernel cannot be built")
@pytest.mark.parametrize("config", CONFIGS)
def test_kernel_matches_the_torch_reference_to_tolerance(all_backends: dict, config: tuple) -> None:
    """The compiled kernel against the batched-torch reference (same algorithm): the solutions
    and gradients agree to well within the solver's tolerance; iteration counts are free."""
    bc, bt = all_backends[config + ("c",)], all_backends[config + ("torch",)]
    p = bc.problem
    rng = np.random.default_rng(2)
    x0 = np.zeros((32, p.nx))
    x0[:, 2] = rng.uniform(0, p.track.length, 32)
    x0[:, 3] = rng.uniform(-2.5, 2.5, 32)
    x0[:, 4] = rng.normal(0, 0.03, 32)
    th = rng.normal(0, 0.7, (32, p.n_theta))
    g = rng.normal(size=(32, 1))
    uc, sc, cc = bc.solve(x0, th)
    ut, st, ct = bt.solve(x0, th)
    assert sc.converged.all() and st.converged.all()
    np.testing.assert_allclose(uc, ut, rtol=0, atol=1e-8)
    for a, b in zip(bc.vjp(cc, g), bt.vjp(ct, g)):
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max()


# ---------------------------------------------------------------------- gradients
@pytest.mark.parametrize("config", CONFIGS)
def test_gradients_match_central_differences(backends: dict, config: tuple) -> None:
    be = backends[config]
    cases = CASES[config]
    names = list(cases)
    x0 = np.array([cases[n][0] for n in names])
    th = np.array([cases[n][1] for n in names])
    u0, status, ctx = be.solve(x0, th)
    assert status.converged.all()
    regimes = {n: regime(be, ctx, i) for i, n in enumerate(names)}
    assert not any(r["lane"] or r["hard"] for r in [regimes["none"]])
    assert regimes["lane"]["lane"] and not regimes["lane"]["u0"]
    assert regimes["box"]["hard"] and not regimes["box"]["u0"]
    assert not any(r["borderline"] for r in regimes.values())
    assert (final_iterate(ctx)[1][names.index("lane")] > 1e-3).any()  # outside the lane, at a price
    gx, gth = be.vjp(ctx, np.ones((len(x0), 1)))
    fx, ft = central_fd(be, x0, th)
    assert (np.abs(fx[:, [3, 4]]).max(1) > 1e-2).all() and (np.abs(ft).max(1) > 1e-2).all()
    for i, n in enumerate(names):
        rtol = 1e-4 if n == "none" else 1e-3
        for g, f in ((gx[i], fx[i]), (gth[i], ft[i])):
            assert np.abs(g - f).max() <= rtol * np.abs(f).max(), (n, g, f)
    # the linearisation point moves with sigma_0 (on curves and clothoids): that gradient is
    # exact too, and not zero
    assert np.abs(fx[:, 2]).max() > 1e-5
    np.testing.assert_allclose(gx[:, 2], fx[:, 2], rtol=1e-3, atol=1e-9)


def test_saturated_first_control_has_zero_gradient(backends: dict) -> None:
    be = backends[("delta_rate", "setpoint")]
    x0 = np.array([[0.0, 0.0, 300.0, 1.7, 0.1, 0.0]])
    u0, status, ctx = be.solve(x0, np.array([[-1.0, 0.0, -2.0]]))
    assert status.converged.all() and u0[0, 0] == pytest.approx(-be.problem.u_max, abs=1e-8)
    gx, gth = be.vjp(ctx, np.ones((1, 1)))
    assert np.abs(gx).max() < 1e-6 and np.abs(gth).max() < 1e-6


# ---------------------------------------------------------------------- behaviour
@pytest.mark.parametrize("config", CONFIGS)
def test_start_outside_lane_steers_back(backends: dict, config: tuple) -> None:
    be = backends[config]
    p = be.problem
    x0 = np.zeros((2, p.nx))
    x0[:, 2] = 500.0
    x0[:, 3] = [3.0, -3.0]  # 1.25 m outside the lane on either side
    u0, status, ctx = be.solve(x0, np.tile(p.default_theta(), (2, 1)))
    assert status.converged.all() and np.isfinite(u0).all()
    assert u0[0, 0] < 0 < u0[1, 0]  # d > 0 is left: steer right, and vice versa
    assert (final_iterate(ctx)[1].amax(1) > 0.5).all()  # the soft lane is violated, at a price


def test_layer_end_to_end_gradcheck(track: Track) -> None:
    layer = MPCLayer(track, "delta_rate", 9.72, "setpoint", backend="qp")
    assert layer.horizon == 7
    x0 = torch.tensor(
        [[0.001, 0.01, 100.0, -0.4, 0.01, 0.01], [0.0, -0.02, 640.0, 0.6, -0.02, -0.02]],
        dtype=torch.float64,
        requires_grad=True,
    )
    th = torch.tensor(
        [[-0.5, 0.0, 0.0], [0.3, 0.01, -1.0]], dtype=torch.float64, requires_grad=True
    )
    assert torch.autograd.gradcheck(
        lambda a, b: layer(a, b), (x0, th), eps=1e-6, atol=1e-7, rtol=1e-4
    )
    assert layer.status.converged.all() and layer.failures == 0


def test_layer_survives_deepcopy_and_pickle(track: Track) -> None:
    import copy
    import pickle

    layer = MPCLayer(track, "delta", 9.72, "weights", backend="qp")
    x0 = torch.tensor([[0.0, 0.0, 50.0, 0.3, 0.0]], dtype=torch.float64)
    th = torch.zeros(1, 4, dtype=torch.float64)
    u = layer(x0, th)
    for clone in (copy.deepcopy(layer), pickle.loads(pickle.dumps(layer))):
        assert clone.backend.engine == layer.backend.engine
        assert torch.equal(clone(x0, th), u)


# ---------------------------------------------------------------------- failures
@pytest.mark.parametrize("engine", ENGINES)
def test_injected_failure_gives_fallback_zero_gradient_and_is_counted(
    track: Track, engine: str
) -> None:
    layer = MPCLayer(track, "delta", 30.0, "weights", backend="qp", engine=engine)
    x0 = torch.zeros(3, 5, dtype=torch.float64)
    x0[:, 2] = torch.tensor([10.0, 400.0, 800.0])
    x0[:, 3] = 0.5
    x0.requires_grad_(True)
    th = torch.zeros(3, 4, dtype=torch.float64, requires_grad=True)
    layer.backend.inject_failure([1])
    u0 = layer(x0, th)
    st = layer.status
    assert st.fallback.tolist() == [False, True, False]
    assert st.converged.tolist() == [True, False, True]
    assert layer.failures == 1 and layer.solves == 3
    assert u0[1, 0].item() == 0.0 and u0[0, 0].item() < 0
    u0.sum().backward()
    assert torch.all(x0.grad[1] == 0) and torch.all(th.grad[1] == 0)
    assert torch.all(x0.grad[0, [3, 4]] != 0)
    u1 = layer(x0.detach(), th.detach())  # the injection applies to one call only
    assert layer.status.converged.all() and layer.failures == 1
    assert torch.allclose(u1[[0, 2]], u0[[0, 2]].detach())


@pytest.mark.parametrize("engine", ENGINES)
def test_iteration_budget_exhausted_is_a_reported_failure(track: Track, engine: str) -> None:
    be = QPBackend(MPCProblem(track, "delta", 30.0, "weights"), engine=engine, max_iter=2)
    u0, st, ctx = be.solve(np.array([[0.0, 0.0, 100.0, 0.5, 0.0]]), np.zeros((1, 4)))
    assert st.fallback.all() and not st.converged.any() and u0[0, 0] == 0.0
    gx, gth = be.vjp(ctx, np.ones((1, 1)))
    assert not gx.any() and not gth.any()


def test_bad_options_raise(track: Track) -> None:
    p = MPCProblem(track, "delta", 30.0, "weights")
    with pytest.raises(ValueError, match="unknown qp backend options"):
        QPBackend(p, iterations=3)
    with pytest.raises(ValueError, match="max_iter"):
        BatchedIPM(max_iter=0)
    with pytest.raises(ValueError, match="table step"):
        QPBackend(p, table_step=0.0)
    with pytest.raises(ValueError, match="unknown qp engine"):
        QPBackend(p, engine="cuda")
    with pytest.raises(ValueError, match="threads"):
        QPBackend(p, threads=0)


@pytest.mark.parametrize("engine", ENGINES)
def test_no_grad_forward_skips_the_adjoint_and_matches(track: Track, engine: str) -> None:
    layer = MPCLayer(track, "delta_rate", 30.0, "setpoint", backend="qp", engine=engine, threads=2)
    rng = np.random.default_rng(5)
    x0 = torch.zeros(20, layer.nx, dtype=torch.float64)
    x0[:, 2] = torch.as_tensor(rng.uniform(0, track.length, 20))
    x0[:, 3] = torch.as_tensor(rng.normal(0, 0.5, 20))
    th = torch.as_tensor(rng.normal(0, 0.3, (20, layer.n_theta)))
    with torch.no_grad():
        u_ng = layer(x0, th)
    u = layer(x0.clone().requires_grad_(True), th)
    np.testing.assert_array_equal(u_ng.numpy(), u.detach().numpy())
    be = layer.backend
    _, _, ctx = be.solve(x0.numpy(), th.numpy(), need_grad=False)
    if ctx.arrays is not None:  # the C engine did no adjoint work and refuses a VJP
        assert not ctx.arrays["Jx"].any()
        with pytest.raises(RuntimeError, match="need_grad=False"):
            be.vjp(ctx, np.ones((20, 1)))


@pytest.mark.skipif("c" not in ENGINES, reason="no C compiler")
def test_one_lane_build_for_remainders_agrees_with_simd_blocks(track: Track) -> None:
    be = QPBackend(MPCProblem(track, "delta", 30.0, "weights"), engine="c", threads=2)
    assert [(p[0] is be._lib1, p[1], p[2]) for p in be._pieces(10)] == [
        (False, 0, 8),
        (True, 8, 10),
    ]
    assert [(p[0] is be._lib1, p[1], p[2]) for p in be._pieces(21)] == [
        (False, 0, 8),
        (False, 8, 21),
    ]  # a remainder of 5 rides in a padded SIMD block
    rng = np.random.default_rng(9)
    x0 = np.zeros((10, be.problem.nx))
    x0[:, 2] = rng.uniform(0, track.length, 10)
    x0[:, 3] = rng.normal(0, 0.8, 10)
    th = rng.normal(0, 0.5, (10, be.problem.n_theta))
    u, _, ctx = be.solve(x0, th)  # samples 8, 9 on the one-lane build
    u_blk, _, ctx_blk = be.solve(np.tile(x0[8:], (4, 1)), np.tile(th[8:], (4, 1)))  # in a block
    np.testing.assert_allclose(u[8:], u_blk[:2], atol=1e-12)
    for k in ("Jx", "Jth"):
        np.testing.assert_allclose(ctx.arrays[k][8:], ctx_blk.arrays[k][:2], rtol=1e-9, atol=1e-12)


def test_layer_rejects_bad_shapes_and_non_finite_inputs_by_sample(track: Track) -> None:
    layer = MPCLayer(track, "delta", 30.0, "weights", backend="qp")
    x0 = torch.zeros(3, layer.nx, dtype=torch.float64)
    th = torch.zeros(3, layer.n_theta, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"x0 must have shape \(B, 5\)"):
        layer(torch.zeros(3, 6), th)
    with pytest.raises(ValueError, match=r"theta must have shape \(B, 4\)"):
        layer(x0, torch.zeros(3, 3))
    x0[1, 3] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite values in samples \[1\]"):
        layer(x0, th)
    th[2, 0] = float("inf")
    with pytest.raises(ValueError, match=r"samples \[1, 2\]"):
        layer(x0.requires_grad_(True), th)


def test_without_a_c_compiler_the_backend_says_what_is_missing(monkeypatch, track: Track) -> None:
    monkeypatch.setattr(qp_kernel, "_LIBS", {})
    monkeypatch.setattr(qp_kernel, "find_compiler", lambda: None)
    problem = MPCProblem(track, "delta", 30.0, "weights")
    with (
        pytest.warns(RuntimeWarning, match="no C compiler"),
        pytest.raises(RuntimeError, match=r"needs a working C compiler .*engine='torch'"),
    ):
        QPBackend(problem)
    assert QPBackend(problem, engine="torch").engine == "torch"  # the reference needs none
