"""The diag/ metrics: known answers, autograd vs finite differences, and what
a trained row logs."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from _fixtures import make_demos

from mpcil import metrics
from mpcil.algos import Budget, fit, make_datamodule, make_stages
from mpcil.config.factories import make_policy
from mpcil.core.model import state_names
from mpcil.core.trajectory import Trajectory
from mpcil.metrics import HumanLateralModel, MetricContext, registry
from mpcil.metrics.diag_cl import d_distance, spread_ratio
from mpcil.metrics.diag_mpc import saturated_steps, theta_change
from mpcil.metrics.diag_sl import r2_score, setpoint_gain
from mpcil.mpc.problem import MPCProblem
from mpcil.plants import make_plant

DT = 0.1
V = 50 / 3.6
SL = ["diag/sl_r2_d", "diag/sl_r2_d_copy", "diag/sl_r2_phi", "diag/sl_r2_phi_copy"]
DIAG = [
    *SL,
    "diag/sl_gain_d",
    "diag/sl_gain_d_cl",
    "diag/theta_change",
    "diag/theta_change_stage",
    "diag/saturated_fraction",
    "diag/cl_gap",
    "diag/d_spread_ratio",
    "diag/d_wasserstein",
]


def make_traj(d, sigma, action=None, delta=None):
    n = len(d)
    z = np.zeros(n)
    return Trajectory(
        t=np.arange(n) * DT,
        beta=z,
        yaw_rate=z,
        sigma=sigma,
        d=d,
        phi=z,
        delta=z if delta is None else delta,
        a_y=z,
        action=action,
    )


def profile(sigma):
    return -0.54 + 0.3 * np.sin(2 * np.pi * sigma / 300) + 0.2 * np.tanh((sigma - 600) / 30)


def human_laps(spread=0.23, n_laps=10, seed=0):
    rng = np.random.default_rng(seed)
    sigma = V * np.arange(0, 1200 / V, DT)
    return [
        make_traj(profile(sigma) + spread * rng.normal(size=sigma.size), sigma)
        for _ in range(n_laps)
    ]


@pytest.fixture(scope="module")
def human():
    laps = human_laps()
    demos = SimpleNamespace(laps=laps, track=None)
    return demos, HumanLateralModel(laps)


# ---------------------------------------------------------------- registry and context
def test_diag_metrics_are_registered_after_the_builtins_in_order():
    names = metrics.names()
    assert names[:6] == ["ol_error", "cl_likelihood", "off_road", "lateral_jerk"] + [
        "lateral_deviation",
        "srr",
    ]
    assert names[6] == "cl_w1"  # the distributional CL score (tests/test_ceiling.py)
    assert names[7 : 7 + len(DIAG)] == DIAG
    listing = metrics.format_listing()
    assert all(name in listing for name in DIAG)


def test_namespaced_names_accepted_once_and_others_rejected():
    registry.register("diag/test_only")(lambda ctx: 0.0)
    try:
        assert "diag/test_only" in registry.names()
    finally:
        registry._REGISTRY.pop("diag/test_only")
    for bad in ("a/b/c", "Diag/x", "/x", "diag/", "diag/1x"):
        with pytest.raises(ValueError, match="invalid.*one 'namespace/'"):
            registry.register(bad)


def test_context_rejects_bad_diagnostic_inputs(human):
    demos, _ = human
    with pytest.raises(ValueError, match="ol_batch must be a mapping with 'states'"):
        MetricContext(demos.laps[:1], demos, ol_batch={"pose": 0})
    with pytest.raises(ValueError, match="training must be the mapping mpcil.algos.fit returns"):
        MetricContext(demos.laps[:1], demos, training=[1, 2])


# ---------------------------------------------------------------- SL setpoint diagnostics
def test_r2_known_answers():
    y = np.array([0.0, 1.0, 3.0, 4.0])
    assert r2_score(y, y) == 1.0
    assert r2_score(np.full(4, y.mean()), y) == 0.0
    pred = np.array([0.5, 1.0, 2.0, 4.0])  # residuals 0.5, 0, 1, 0; SS_tot = 10
    assert r2_score(pred, y) == pytest.approx(1 - 1.25 / 10, abs=1e-15)
    assert np.isnan(r2_score(y, np.ones(4)))  # a constant target has no R^2
    with pytest.raises(ValueError, match="pred has 3 samples but target 4"):
        r2_score(y[:3], y)


class FakeSetpoints(torch.nn.Module):
    """Setpoints ``(a d + b, c phi)``: a known map of the state."""

    has_setpoints = True
    kind = "fake"
    param_dtype = torch.float64

    def __init__(self, a=1.0, b=0.0, c=1.0):
        super().__init__()
        self.a, self.b, self.c = a, b, c
        self.state_names = state_names("delta_rate")

    def setpoints(self, s):
        return torch.stack([self.a * s[:, 3] + self.b, self.c * s[:, 4]], dim=1)


def fake_batch(a=1.0, b=0.0, c=1.0, seed=0, windows=6, steps=20):
    """OL windows whose target is ``(a d + b, c phi)`` on valid steps and garbage elsewhere."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(windows, steps, 6)) * [0.01, 0.05, 100.0, 0.4, 0.02, 0.01]
    pose = np.stack([a * s[..., 3] + b, c * s[..., 4]], axis=-1)
    valid = np.ones((windows, steps), dtype=bool)
    valid[:, -3:] = False  # t + N past the lap's end
    pose[~valid] = 1e3
    return {
        "states": torch.as_tensor(s),
        "pose": torch.as_tensor(pose),
        "pose_valid": torch.as_tensor(valid),
    }


def sl_values(policy, batch, human):
    demos, model = human
    ctx = MetricContext(demos.laps[:1], demos, policy=policy, ol_batch=batch, human_model=model)
    return metrics.compute(ctx, [*SL, "diag/sl_gain_d"])


def test_sl_perfect_predictor_copy_baseline_and_gain(human):
    batch = fake_batch(a=0.7, b=-0.2, c=0.5)
    out = sl_values(FakeSetpoints(0.7, -0.2, 0.5), batch, human)
    assert out["diag/sl_r2_d"] == 1.0 and out["diag/sl_r2_phi"] == 1.0
    assert out["diag/sl_gain_d"] == pytest.approx(0.7, abs=1e-15)
    # the copy baseline by hand: current pose against the target, valid steps only
    valid = batch["pose_valid"].numpy()
    cur = batch["states"].numpy()[valid][:, 3]
    tgt = batch["pose"].numpy()[valid][:, 0]
    hand = 1 - np.sum((tgt - cur) ** 2) / np.sum((tgt - tgt.mean()) ** 2)
    assert out["diag/sl_r2_d_copy"] == pytest.approx(hand, abs=1e-14)
    assert out["diag/sl_r2_d_copy"] < 0.99  # the copy is not the perfect predictor here


def test_sl_gain_of_a_network_returning_its_d_input_is_exactly_one(human):
    batch = fake_batch(a=1.0, b=0.0, c=1.0)
    out = sl_values(FakeSetpoints(), batch, human)
    assert out["diag/sl_gain_d"] == 1.0
    assert out["diag/sl_r2_d"] == out["diag/sl_r2_d_copy"] == 1.0


def test_sl_gain_on_the_closed_loop_lap_is_the_known_slope(human):
    demos, model = human
    sigma = np.arange(50) * DT * V
    d = 0.3 * np.sin(sigma / 20)
    d[7] = np.nan  # a non-finite state is left out, not propagated
    lap = make_traj(d, sigma)
    ctx = MetricContext([lap], demos, policy=FakeSetpoints(0.7), human_model=model)
    assert metrics.compute(ctx, ["diag/sl_gain_d_cl"])["diag/sl_gain_d_cl"] == pytest.approx(
        0.7, abs=1e-15
    )
    for policy in (None, SimpleNamespace(has_setpoints=False)):
        ctx = MetricContext([lap], demos, policy=policy, human_model=model)
        assert np.isnan(metrics.compute(ctx, ["diag/sl_gain_d_cl"])["diag/sl_gain_d_cl"])
    diverged = make_traj(np.full(5, np.nan), sigma[:5])
    ctx = MetricContext([diverged], demos, policy=FakeSetpoints(0.7), human_model=model)
    assert np.isnan(metrics.compute(ctx, ["diag/sl_gain_d_cl"])["diag/sl_gain_d_cl"])


def test_sl_gain_matches_central_finite_differences():
    demos = make_demos(n_laps=2, seed=1)
    pol = make_policy("nnmpc", demos.track, action="delta_rate", d_la=9.72, seed=3)
    s = torch.as_tensor(demos.laps[0].states("delta_rate")[::7])
    gain = setpoint_gain(pol, s, 3)
    h = 1e-6
    up, down = s.clone(), s.clone()
    up[:, 3] += h
    down[:, 3] -= h
    with torch.no_grad():
        fd = ((pol.setpoints(up)[:, 0] - pol.setpoints(down)[:, 0]) / (2 * h)).mean().item()
    assert gain == pytest.approx(fd, rel=1e-6, abs=1e-9)
    assert abs(gain) > 1e-4  # a real, non-zero derivative was compared


def test_sl_diagnostics_are_nan_where_they_do_not_apply(human):
    demos, model = human
    nn_like = SimpleNamespace(has_setpoints=False)
    for policy, batch in ((None, fake_batch()), (nn_like, fake_batch()), (FakeSetpoints(), None)):
        ctx = MetricContext(demos.laps[:1], demos, policy=policy, ol_batch=batch, human_model=model)
        out = metrics.compute(ctx, [*SL, "diag/sl_gain_d"])
        assert all(np.isnan(v) for v in out.values()), out


# ---------------------------------------------------------------- MPC diagnostics
def test_theta_change_known_answers():
    values = [[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [6.0, 0.0], [10.0, 0.0], [15.0, 0.0]]
    values += [[21.0, 3.0], [28.0, 4.0]]  # 7 epochs
    assert theta_change(values) == pytest.approx(np.hypot(28 - 3, 4))  # epochs 2 -> 7
    assert theta_change(values, k=1) == pytest.approx(np.hypot(7, 1))
    assert theta_change(values[:3]) == pytest.approx(3.0)  # 2 epochs: k = 2
    assert np.isnan(theta_change(values[:1]))
    with pytest.raises(ValueError, match="k=0 must be a positive number of epochs"):
        theta_change(values, k=0)


def test_theta_change_metrics_per_stage(human):
    demos, model = human
    training = {
        "theta": [
            {"stage": "sl", "learned": False, "names": ["log_W_u"], "values": [[0.0]] * 4},
            {"stage": "sc", "learned": True, "names": ["log_W_u"], "values": [[0], [1], [1.5]]},
        ]
    }
    ctx = MetricContext(demos.laps[:1], demos, training=training, human_model=model)
    out = metrics.compute(ctx, ["diag/theta_change", "diag/theta_change_stage"])
    assert out["diag/theta_change"] == 1.5
    assert out["diag/theta_change_stage_sc"] == 1.5
    assert np.isnan(out["diag/theta_change_stage_sl"])  # theta fixed in SL: not "converged"
    none = metrics.compute(
        MetricContext(demos.laps[:1], demos, human_model=model),
        ["diag/theta_change", "diag/theta_change_stage"],
    )
    assert all(np.isnan(v) for v in none.values()) and set(none) == {
        "diag/theta_change",
        "diag/theta_change_stage",
    }


def test_fit_records_theta_before_and_after_every_epoch():
    demos = make_demos(n_laps=3, seed=0)
    plant = make_plant("bicycle", demos.track)
    pol = make_policy("mpc", demos.track, d_la=9.72, lr=5e-2)
    dm = make_datamodule(demos, pol, Budget(ol_epochs=3, ol_batch=8, ol_batching="windows"), seed=0)
    out = fit(
        pol,
        make_stages("bc", Budget(ol_epochs=3, ol_batch=8, ol_batching="windows")),
        dm,
        plant,
        progress=False,
    )
    (rec,) = out["theta"]
    assert rec["stage"] == "bc" and rec["learned"] is True
    assert rec["names"] == ["log_W_d", "log_W_phi", "log_W_u", "d_bar"]
    assert len(rec["values"]) == 4 and rec["values"][0] == [0.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(rec["values"][-1], pol.theta.detach().numpy())
    assert rec["values"][-1] != rec["values"][-2]  # theta moved in the last epoch
    # an NN-MPC SL stage: log W_u is fixed, recorded as not learned
    nnmpc = make_policy("nnmpc", demos.track, action="delta_rate", d_la=9.72)
    dm2 = make_datamodule(
        demos, nnmpc, Budget(ol_epochs=2, ol_batch=8, ol_batching="windows"), seed=0
    )
    out2 = fit(
        nnmpc,
        make_stages("sl", Budget(ol_epochs=2, ol_batch=8, ol_batching="windows")),
        dm2,
        plant,
        progress=False,
    )
    assert [(r["stage"], r["learned"], r["values"]) for r in out2["theta"]] == [
        ("sl", False, [[0.0]] * 3)
    ]
    # a policy without an MPC records nothing
    nn = make_policy("nn", demos.track)
    dm3 = make_datamodule(demos, nn, Budget(ol_epochs=1, ol_batch=8, ol_batching="windows"), seed=0)
    assert (
        fit(nn, make_stages("bc", Budget(ol_epochs=1)), dm3, plant, progress=False)["theta"] == []
    )


def test_saturated_steps_known_answer():
    u = np.array([0.6, -0.6, 0.3, 0.5995, -0.5993, np.nan])
    delta = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # 1e-3 relative tolerance: 0.5995 counts, 0.5993 does not; NaN steps are left out
    assert saturated_steps(u, delta, 0.6) == (3, 5)
    delta[2] = -0.5
    assert saturated_steps(u, delta, 0.6, delta_max=0.5) == (4, 5)
    with pytest.raises(ValueError, match="5 actions but 4 steering angles"):
        saturated_steps(u[:5], delta[:4], 0.6)


def test_saturated_fraction_uses_the_mpc_bounds(human):
    demos, model = human
    track = make_demos(n_laps=1).track
    n = 10
    sigma = V * np.arange(n) * DT
    u = np.array([0.6, 0.1, -0.6, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # rate at the 0.6 box
    delta = np.zeros(n)
    delta[5] = 0.5  # the angle at the MPC's 0.5 rad bound
    lap = make_traj(np.zeros(n), sigma, action=u, delta=delta)
    rate = SimpleNamespace(mpc=SimpleNamespace(problem=MPCProblem(track, "delta_rate", 9.72)))
    angle = SimpleNamespace(mpc=SimpleNamespace(problem=MPCProblem(track, "delta", 9.72)))
    # delta_rate: u at the 0.6 rad/s box twice, the angle at 0.5 rad once; delta: u is the
    # angle, +-0.6 rad is at (beyond) its 0.5 rad box; no MPC: not applicable
    for policy, expect in ((rate, 0.3), (angle, 0.2), (None, np.nan)):
        ctx = MetricContext([lap], demos, policy=policy, human_model=model)
        got = metrics.compute(ctx, ["diag/saturated_fraction"])["diag/saturated_fraction"]
        np.testing.assert_equal(got, expect)


# ---------------------------------------------------------------- closed loop vs the human
def test_a_car_on_the_human_mean_is_too_average(human):
    demos, model = human
    sigma = demos.laps[0].sigma
    mean_driver = make_traj(model.mean(sigma), sigma)
    ctx = MetricContext([mean_driver], demos, human_model=model)
    out = metrics.compute(ctx)
    assert out["diag/d_spread_ratio"] == 0.0
    peak = float(np.mean(1 / np.sqrt(2 * np.pi * model.var(sigma))))
    assert out["cl_likelihood"] == pytest.approx(peak, rel=1e-12)
    assert out["cl_likelihood"] == pytest.approx(1 / (0.23 * np.sqrt(2 * np.pi)), rel=0.05)
    own = model.cl_likelihood(demos.laps)
    assert out["diag/cl_gap"] == pytest.approx(peak - own, rel=1e-12)
    s = 0.23  # 1/(s sqrt(2 pi)) - 1/(2 s sqrt(pi)) = 0.51 1/m
    assert out["diag/cl_gap"] == pytest.approx(
        1 / (s * np.sqrt(2 * np.pi)) - 1 / (2 * s * np.sqrt(np.pi)), rel=0.15
    )
    # the missing spread is a distance, diluted by the profile's own range of d (0.066 m here)
    fresh = metrics.compute(MetricContext(human_laps(seed=7, n_laps=1), demos, human_model=model))
    assert out["diag/d_wasserstein"] > 2 * fresh["diag/d_wasserstein"]


def test_wasserstein_of_a_point_against_gaussian_laps():
    # laps c + N(0, s^2) against a car at c: W1 = E|X - c| = s sqrt(2 / pi) = 0.1835 m
    rng = np.random.default_rng(4)
    sigma = V * np.arange(0, 1200 / V, DT)
    laps = [make_traj(-0.5 + 0.23 * rng.normal(size=sigma.size), sigma) for _ in range(10)]
    car = make_traj(np.full(sigma.size, -0.5), sigma)
    assert d_distance([car], laps) == pytest.approx(0.23 * np.sqrt(2 / np.pi), rel=0.02)


def test_the_humans_own_laps_score_as_human(human):
    demos, model = human
    same = metrics.compute(MetricContext(demos.laps, demos, human_model=model))
    assert same["diag/cl_gap"] == 0.0
    assert same["diag/d_spread_ratio"] == 1.0
    assert same["diag/d_wasserstein"] == 0.0
    # a lap of the same driver that the model has not seen
    fresh = human_laps(seed=7, n_laps=1)
    out = metrics.compute(MetricContext(fresh, demos, human_model=model))
    assert out["diag/d_spread_ratio"] == pytest.approx(1.0, abs=0.06)
    assert out["diag/d_wasserstein"] < 0.03
    assert abs(out["diag/cl_gap"]) < 0.05


def test_wasserstein_of_a_shift_and_non_finite_samples(human):
    demos, model = human
    shifted = [copy.deepcopy(lap) for lap in demos.laps]
    for lap in shifted:
        lap.d = lap.d + 0.3
    assert d_distance(shifted, demos.laps) == pytest.approx(0.3, abs=1e-12)
    # offset laps have a larger spread about the human mean: sqrt(s^2 + 0.3^2) / s
    ratio = spread_ratio(model, shifted, demos.laps)
    rms = np.sqrt(
        np.mean(np.concatenate([lap.d - model.mean(lap.sigma) for lap in demos.laps]) ** 2)
    )
    assert ratio == pytest.approx(np.sqrt(rms**2 + 0.09) / rms, rel=0.02)
    # a diverged rollout: its non-finite samples are left out
    broken = copy.deepcopy(demos.laps[0])
    broken.d[100:] = np.nan
    assert d_distance([broken], demos.laps) == pytest.approx(
        d_distance([demos.laps[0].slice(0, 100)], demos.laps), abs=1e-15
    )
    broken.d[:] = np.nan
    assert np.isnan(spread_ratio(model, [broken], demos.laps))
    assert np.isnan(d_distance([broken], demos.laps))
