"""Built-in metrics, lateral jerk and the human lateral model (paper sec. 4.4): known answers."""

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from mpcil import metrics
from mpcil.core.trajectory import Trajectory
from mpcil.metrics import HumanLateralModel, MetricContext
from mpcil.metrics.signals import lateral_jerk_signal, steering_reversals

DT = 0.1
V = 50 / 3.6


def make_traj(d, delta=None, a_y=None, sigma=None, dt=DT, lane_width=3.5, steering_ratio=15.0):
    d = np.asarray(d, dtype=float)
    n = d.size
    t = np.arange(n) * dt
    z = np.zeros(n)
    return Trajectory(
        t=t,
        beta=z,
        yaw_rate=z,
        sigma=V * t if sigma is None else sigma,
        d=d,
        phi=z,
        delta=z if delta is None else delta,
        a_y=z if a_y is None else a_y,
        dt=dt,
        lane_width=lane_width,
        steering_ratio=steering_ratio,
    )


def profile(sigma):
    """A curve-cutting-like mean profile d*(sigma) (m)."""
    return -0.54 + 0.3 * np.sin(2 * np.pi * sigma / 300) + 0.2 * np.tanh((sigma - 600) / 30)


def human_laps(spread, n_laps=10, seed=0, length=1200.0):
    """Laps d = profile(sigma) + N(0, spread(sigma)^2) white noise, sampled every 0.1 s."""
    rng = np.random.default_rng(seed)
    sigma = V * np.arange(0, length / V, DT)
    laps = []
    for _ in range(n_laps):
        s = spread(sigma) if callable(spread) else spread
        laps.append(make_traj(profile(sigma) + rng.normal(size=sigma.size) * s, sigma=sigma))
    return laps


# ---------------------------------------------------------------- lateral jerk signal


def test_lateral_jerk_unfiltered_is_exact_derivative():
    t = np.arange(50) * DT
    a = 0.3 * t**2 - t  # second-order differences are exact on a quadratic
    np.testing.assert_allclose(lateral_jerk_signal(a, DT, cutoff_hz=None), 0.6 * t - 1, atol=1e-12)


def test_lateral_jerk_filtered_sine_known_gain():
    # a_y = A sin(2 pi f t): jerk = A 2 pi f cos(2 pi f t) x |H(f)|^2, |H|^2 = 1/(1+(f/fc)^8)
    t = np.arange(0, 120, DT)
    amp, f = 1.5, 0.3
    j = lateral_jerk_signal(amp * np.sin(2 * np.pi * f * t), DT)
    gain = 1 / (1 + (f / 0.5) ** 8)
    expect = gain * amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    mid = slice(200, -200)
    np.testing.assert_allclose(j[mid], expect[mid], atol=0.01 * amp * 2 * np.pi * f)
    # far above the cutoff a 2 Hz wiggle is removed (|H|^2 = 1.5e-5)
    j_fast = lateral_jerk_signal(0.2 * np.sin(2 * np.pi * 2.0 * t), DT)
    assert np.max(np.abs(j_fast[mid])) < 1e-3


def test_lateral_jerk_rejects_bad_input():
    with pytest.raises(ValueError, match="finite"):
        lateral_jerk_signal(np.array([0.0, np.inf] + [0.0] * 20), DT)
    with pytest.raises(ValueError, match="Nyquist"):
        lateral_jerk_signal(np.zeros(100), DT, cutoff_hz=6.0)


# ---------------------------------------------------------------- human lateral model


def test_human_model_self_likelihood_of_known_spread():
    laps = human_laps(0.23)
    model = HumanLateralModel(laps)
    expected = 1 / (0.23 * np.sqrt(2 * np.pi)) / np.sqrt(2)  # 1.2265
    assert expected == pytest.approx(1.2265, abs=1e-4)
    assert model.cl_likelihood(laps) == pytest.approx(expected, rel=0.03)
    sig = np.linspace(20, 1180, 50)
    np.testing.assert_allclose(model.mean(sig), profile(sig), atol=0.06)
    np.testing.assert_allclose(np.sqrt(model.var(sig)), 0.23, rtol=0.1)


def test_human_model_far_trajectory_scores_zero_and_profile_scores_peak():
    laps = human_laps(0.23, seed=1)
    model = HumanLateralModel(laps)
    far = copy.deepcopy(laps[0])
    far.d = far.d + 3.0
    assert model.cl_likelihood(far) < 1e-10
    # driving exactly on the mean profile scores the peak density 1/(s sqrt(2 pi))
    on_profile = make_traj(profile(laps[0].sigma), sigma=laps[0].sigma)
    assert model.cl_likelihood(on_profile) == pytest.approx(
        1 / (0.23 * np.sqrt(2 * np.pi)), rel=0.05
    )
    # a diverged rollout (NaN d) has zero density there
    nan = copy.deepcopy(on_profile)
    nan.d[: nan.d.size // 2] = np.nan
    assert model.cl_likelihood(nan) == pytest.approx(model.cl_likelihood(on_profile) / 2, rel=0.02)


def test_human_model_is_heteroscedastic():
    # spread 0.1 m before sigma = 600 m and 0.35 m after, joined smoothly
    def spread(s):
        return 0.1 + 0.25 / (1 + np.exp(-(s - 600) / 40))

    model = HumanLateralModel(human_laps(spread, seed=2))
    for s in (150.0, 300.0, 900.0, 1050.0):
        assert np.sqrt(model.var(s)) == pytest.approx(spread(s), rel=0.15), s


def test_human_model_density_formula_and_clamping():
    laps = human_laps(0.23, seed=3)
    model = HumanLateralModel(laps)
    s = np.array([100.0, 400.0])
    d = np.array([-0.2, -0.9])
    mu, var = model.mean(s), model.var(s)
    expect = np.exp(-((d - mu) ** 2) / (2 * var)) / np.sqrt(2 * np.pi * var)
    np.testing.assert_allclose(model.density(s, d), expect, rtol=1e-12)
    lo, hi = model.sigma_range
    assert model.mean(np.array([lo - 50.0])) == pytest.approx(model.mean(np.array([lo]))[0])
    assert model.var(np.array([hi + 50.0])) == pytest.approx(model.var(np.array([hi]))[0])


def test_human_model_rejects_bad_laps():
    with pytest.raises(ValueError, match="non-empty list of Trajectory"):
        HumanLateralModel([])
    bad = human_laps(0.2, n_laps=2)
    bad[0].d[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        HumanLateralModel(bad)
    model = HumanLateralModel(human_laps(0.2, n_laps=2))
    with pytest.raises(ValueError, match="same shape"):
        model.density(np.zeros(3), np.zeros(4))


def test_human_model_shared_fits_once_per_laps_and_scores_as_a_fresh_fit():
    laps = human_laps(0.2, n_laps=3, seed=4)
    shared = HumanLateralModel.shared(laps)
    assert HumanLateralModel.shared(copy.deepcopy(laps)) is shared  # keyed by the data
    fresh = HumanLateralModel(laps)
    sigma = np.linspace(-50.0, 1300.0, 97)
    assert np.array_equal(shared.mean(sigma), fresh.mean(sigma))
    assert np.array_equal(shared.var(sigma), fresh.var(sigma))
    moved = copy.deepcopy(laps)
    moved[1].d[5] += 1e-9  # one sample differs: another fit
    assert HumanLateralModel.shared(moved) is not shared
    assert HumanLateralModel.shared(laps, bin_width=10.0) is not shared  # other options


# ---------------------------------------------------------------- built-in metrics


@pytest.fixture(scope="module")
def demos():
    return SimpleNamespace(laps=human_laps(0.23, seed=4), track=None)


def test_builtin_metric_names_are_registered():
    assert metrics.names()[:6] == [
        "ol_error",
        "cl_likelihood",
        "off_road",
        "lateral_jerk",
        "lateral_deviation",
        "srr",
    ]


def test_compute_builtins_known_answers(demos):
    d1 = np.array([0.0, 1.0, 1.8, 2.0, -1.74, -1.76, 0.5, 0.5, 0.5, 0.5])  # 3 steps beyond 1.75
    d2 = np.array([0.2, -0.2, 0.2, -0.2, 3.0, 0.2, -0.2, 0.2, -0.2, 0.2])  # 1 step beyond
    r1, r2 = make_traj(d1), make_traj(d2)
    pred = np.array([[0.1], [0.4], [-0.2]])
    target = np.array([[0.0], [0.0], [0.0]])
    ctx = MetricContext([r1, r2], demos, ol=(pred, target), human_model=None)
    out = metrics.compute(ctx, names=["ol_error", "off_road", "lateral_deviation"])
    assert set(out) == {
        "ol_error_mean",
        "ol_error_std",
        "off_road",
        "lateral_deviation_mean",
        "lateral_deviation_std",
    }
    err = np.array([0.1, 0.4, 0.2])
    assert out["ol_error_mean"] == pytest.approx(err.mean())
    assert out["ol_error_std"] == pytest.approx(err.std())
    assert out["off_road"] == 4.0
    both = np.concatenate([d1, d2])
    assert out["lateral_deviation_mean"] == pytest.approx(both.mean())
    assert out["lateral_deviation_std"] == pytest.approx(both.std())


def test_off_road_uses_lane_width_and_counts_nan(demos):
    d = np.array([0.0, 1.2, 1.3, np.nan, -1.26, 0.0])
    ctx = MetricContext(make_traj(d, lane_width=2.5), demos)
    assert metrics.get("off_road")(ctx) == 3.0  # 1.3, NaN, -1.26 beyond 1.25


def test_ol_error_is_nan_without_open_loop_batch(demos):
    ctx = MetricContext(demos.laps[:1], demos)
    out = metrics.compute(ctx, names=["ol_error"])
    assert np.isnan(out["ol_error_mean"]) and np.isnan(out["ol_error_std"])


def test_ol_error_accepts_torch_and_checks_shapes(demos):
    import torch

    pred = torch.tensor([[0.5], [-0.5]], requires_grad=True)
    ctx = MetricContext(demos.laps[:1], demos, ol=(pred, torch.zeros(2, 1)))
    assert metrics.compute(ctx, ["ol_error"])["ol_error_mean"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="shape"):
        MetricContext(demos.laps[:1], demos, ol=(np.zeros(3), np.zeros(4)))


def test_srr_metric_pools_reversals_over_total_duration(demos):
    dt = DT
    t1 = np.arange(601) * dt
    t2 = np.arange(301) * dt
    r1 = make_traj(np.zeros(t1.size), delta=np.radians(10 * np.cos(2 * np.pi * 0.25 * t1)) / 15)
    r2 = make_traj(np.zeros(t2.size), delta=np.radians(10 * np.cos(2 * np.pi * 0.25 * t2)) / 15)
    n1 = steering_reversals(r1.wheel_angle, dt, 5.0, 0.6)
    n2 = steering_reversals(r2.wheel_angle, dt, 5.0, 0.6)
    assert (n1, n2) == (29, 14)
    out = metrics.compute(MetricContext([r1, r2], demos), ["srr"])
    assert out["srr"] == pytest.approx(60 * (29 + 14) / (60.0 + 30.0))
    # the wheel angle is steering_ratio x delta: a 16x smaller ratio swings below the gap
    r3 = make_traj(np.zeros(t1.size), delta=r1.delta, steering_ratio=15 / 16)
    assert metrics.compute(MetricContext([r3], demos), ["srr"])["srr"] == 0.0


def test_lateral_jerk_metric_is_mean_and_std_of_absolute_jerk(demos):
    t = np.arange(0, 90, DT)
    a_y = 0.8 * np.sin(2 * np.pi * 0.05 * t)
    ctx = MetricContext(make_traj(np.zeros(t.size), a_y=a_y), demos)
    out = metrics.compute(ctx, ["lateral_jerk"])
    j = np.abs(lateral_jerk_signal(a_y, DT, 0.5, 4))
    assert out["lateral_jerk_mean"] == pytest.approx(j.mean())
    assert out["lateral_jerk_std"] == pytest.approx(j.std())
    # |A w cos| has mean 2 A w / pi and std A w sqrt(1/2 - 4/pi^2) (gain at 0.05 Hz ~ 1)
    aw = 0.8 * 2 * np.pi * 0.05
    assert out["lateral_jerk_mean"] == pytest.approx(2 * aw / np.pi, rel=0.01)
    assert out["lateral_jerk_std"] == pytest.approx(aw * np.sqrt(0.5 - 4 / np.pi**2), rel=0.03)


def test_cl_likelihood_metric_uses_cached_human_model(demos):
    ctx = MetricContext(demos.laps, demos)
    model = ctx.human_model
    assert ctx.human_model is model  # fitted once
    out = metrics.compute(ctx, ["cl_likelihood"])
    assert out["cl_likelihood"] == pytest.approx(1.2265, rel=0.03)
    assert out["cl_likelihood"] == pytest.approx(model.cl_likelihood(demos.laps))
    # a shared model is used as given
    ctx2 = MetricContext(demos.laps[:1], demos, human_model=model)
    assert ctx2.human_model is model


def test_compute_all_gives_the_logged_names(demos):
    ctx = MetricContext(demos.laps[:2], demos, ol=(np.zeros(4), np.ones(4)))
    out = metrics.compute(ctx, names=metrics.names()[:6])
    assert list(out) == [
        "ol_error_mean",
        "ol_error_std",
        "cl_likelihood",
        "off_road",
        "lateral_jerk_mean",
        "lateral_jerk_std",
        "lateral_deviation_mean",
        "lateral_deviation_std",
        "srr",
    ]
    assert all(np.isfinite(v) for v in out.values())


def test_metric_context_rejects_bad_input(demos):
    with pytest.raises(ValueError, match="at least one"):
        MetricContext([], demos)
    with pytest.raises(ValueError, match=r"rollouts\[0\]"):
        MetricContext([np.zeros(3)], demos)
    with pytest.raises(ValueError, match="laps"):
        MetricContext(demos.laps[:1], object())
