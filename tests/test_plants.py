"""The black-box plants F (paper sec. 3.4): ``bicycle`` equals f, ``pacejka`` approximates f only
in the linear range, ``commonroad`` drives the package's multi-body model."""

import json
import math
import pickle
import sys

import numpy as np
import pytest

from mpcil.core.model import MPCModel
from mpcil.core.track import Track
from mpcil.core.vehicle import V_X
from mpcil.plants import PLANTS, BicyclePlant, make_plant
from mpcil.plants.pacejka import PacejkaParams, PacejkaPlant, magic_formula

STRAIGHT = Track(np.array([0.0, 5000.0]), np.array([0.0, 0.0]), name="straight")


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


@pytest.fixture(scope="module")
def pacejka_straight() -> PacejkaPlant:
    # the nominal car with the first Table 1's actuator: a rate limit, no yaw-gain mismatch
    return PacejkaPlant(STRAIGHT, steer_rate_limit=0.8, yaw_gain_mismatch=0.0)


def random_obs(b: int, rng: np.random.Generator, track: Track) -> np.ndarray:
    return np.column_stack(
        [
            rng.normal(0, 0.005, b),
            rng.normal(0, 0.02, b),
            rng.uniform(0, track.length, b),
            rng.normal(0, 0.5, b),
            rng.normal(0, 0.01, b),
            rng.normal(0, 0.01, b),
        ]
    )


def steady_state(plant, deltas: np.ndarray, seconds: float = 10.0) -> np.ndarray:
    x = plant.initial_state(np.column_stack([np.zeros((len(deltas), 5)), deltas]))
    for _ in range(round(seconds / 0.1)):
        x = plant.step(x, deltas, "delta")
    return x


# ---------------------------------------------------------------------- registry
def test_registry_and_unknown_plant(track):
    assert set(PLANTS) == {"bicycle", "pacejka", "commonroad"}
    assert isinstance(make_plant("pacejka", track), PacejkaPlant)
    with pytest.raises(ValueError, match="accepted: bicycle, commonroad, pacejka"):
        make_plant("carsim", track)


# ---------------------------------------------------------------------- bicycle
@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_bicycle_plant_equals_f_exactly(track, action):
    plant, model = BicyclePlant(track), MPCModel(track, action)
    s = random_obs(4, np.random.default_rng(0), track)
    u = np.array([0.01, -0.02, 0.0, 0.03])
    nxt = plant.step(plant.initial_state(s), u, action)
    if action == "delta":
        expected = np.column_stack([model.step(s[:, :5], u[:, None]), u])
    else:
        expected = model.step(s, u[:, None])
    np.testing.assert_array_equal(nxt, expected)
    np.testing.assert_array_equal(plant.observe(nxt), nxt)
    np.testing.assert_array_equal(plant.wheel_angle(nxt), nxt[:, 5])


# ---------------------------------------------------------------------- pacejka: tyre
def test_magic_formula_slope_peak_and_load_sensitivity():
    p = PacejkaParams()
    fz0 = p.nominal_load
    # slope at zero slip = cornering stiffness K(Fz) = p_Ky1 Fz0 sin(2 atan(Fz / (p_Ky2 Fz0)))
    for fz in (2000.0, 4000.0, 6000.0):
        k = p.stiffness_front * fz0 * math.sin(2 * math.atan(fz / (p.stiffness_load * fz0)))
        slope = (
            magic_formula(1e-6, fz, p.stiffness_front, p)
            - magic_formula(-1e-6, fz, p.stiffness_front, p)
        ) / 2e-6
        assert slope == pytest.approx(k, rel=1e-6)
        alpha = np.linspace(0.0, 0.5, 20001)
        peak = magic_formula(alpha, fz, p.stiffness_front, p).max()
        mu = p.mu * (1 + p.mu_load_sensitivity * (fz - fz0) / fz0)
        assert peak == pytest.approx(mu * fz, rel=1e-6)
    assert magic_formula(-0.05, 4000.0, 14.0, p) == -magic_formula(0.05, 4000.0, 14.0, p)
    # an axle with lateral load transfer saturates earlier than one without
    alpha = np.linspace(0.0, 0.3, 3001)
    even = 2 * magic_formula(alpha, 4000.0, p.stiffness_front, p)
    shifted = magic_formula(alpha, 2000.0, p.stiffness_front, p) + magic_formula(
        alpha, 6000.0, p.stiffness_front, p
    )
    assert shifted.max() < 0.95 * even.max()
    assert np.all(shifted[1:] < even[1:])


# ---------------------------------------------------------------------- pacejka vs f
def test_pacejka_close_to_f_at_small_lateral_acceleration(pacejka_straight):
    bicycle = BicyclePlant(STRAIGHT)
    deltas = np.array([0.003, 0.009])
    xp, xb = steady_state(pacejka_straight, deltas), steady_state(bicycle, deltas)
    ay = pacejka_straight.lateral_acceleration(xp)
    assert 0.4 < ay[1] < 0.6
    rel = np.abs(xp[:, 1] - xb[:, 1]) / np.abs(xb[:, 1])
    assert np.all(rel < 0.05)
    assert np.all(rel < 0.01)  # measured 0.1 %: f's linear range was matched to this car


def test_pacejka_apart_from_f_at_high_lateral_acceleration(pacejka_straight):
    bicycle = BicyclePlant(STRAIGHT)
    deltas = np.array([0.16, 0.3])
    xp, xb = steady_state(pacejka_straight, deltas), steady_state(bicycle, deltas)
    ay_p = pacejka_straight.lateral_acceleration(xp)
    ay_f = bicycle.lateral_acceleration(xb)
    assert 6.0 < ay_p[0] < 7.0
    rel = (xb[:, 1] - xp[:, 1]) / xb[:, 1]
    assert rel[0] > 0.20  # f overestimates the yaw rate (measured 23 %)
    assert ay_p[1] < 8.0 < 2 * 8.0 < ay_f[1]  # the tyres saturate; linear tyres never do


def test_lateral_acceleration_is_from_its_own_dynamics(track):
    plant = PacejkaPlant(track)
    s = random_obs(3, np.random.default_rng(2), track)
    x = plant.initial_state(s)
    for _ in range(5):
        x = plant.step(x, [0.02, -0.01, 0.04], "delta")
    h = 1e-4
    fwd = plant.step(x, [0.02, -0.01, 0.04], "delta", dt=h)
    back = plant.step_numpy(x, [0.02, -0.01, 0.04], "delta", dt=h)
    np.testing.assert_allclose(fwd, back, rtol=0, atol=1e-15)
    v_y = lambda z: V_X * np.tan(z[:, 0])  # noqa: E731
    ay_fd = (v_y(fwd) - v_y(x)) / h + x[:, 1] * V_X
    np.testing.assert_allclose(plant.lateral_acceleration(x), ay_fd, rtol=1e-3, atol=1e-4)


# ---------------------------------------------------------------------- pacejka actuator
def test_steer_lag_and_rate_limit(pacejka_straight):
    plant, p = pacejka_straight, pacejka_straight.params
    x = plant.initial_state(np.zeros((2, 6)))
    cmd = np.array([0.02, 0.3])  # small step: linear lag; large step: rate limited
    t = 0.0
    while t < p.steer_lag - 1e-12:
        x = plant.step(x, cmd, "delta", dt=0.02)
        t += 0.02
    wheel = plant.wheel_angle(x)
    np.testing.assert_array_equal(plant.observe(x)[:, 5], cmd)  # the command is observed
    assert wheel[0] == pytest.approx(0.02 * (1 - math.exp(-1)), rel=1e-5)  # 63 % after tau (RK4)
    assert wheel[1] == pytest.approx(p.steer_rate_limit * p.steer_lag, rel=1e-9)
    for _ in range(20):
        x = plant.step(x, cmd, "delta")
    np.testing.assert_allclose(plant.wheel_angle(x), cmd, atol=1e-6)


def test_delta_held_versus_delta_rate_ramped(track):
    plant = PacejkaPlant(track)
    s = random_obs(2, np.random.default_rng(3), track)
    x = plant.initial_state(s)
    held = plant.step(x, [0.05, -0.05], "delta")
    ramped = plant.step(x, [0.05, -0.05], "delta_rate")
    np.testing.assert_array_equal(plant.observe(held)[:, 5], [0.05, -0.05])
    np.testing.assert_allclose(
        plant.observe(ramped)[:, 5], s[:, 5] + 0.1 * np.array([0.05, -0.05]), rtol=0, atol=1e-15
    )
    # the ramp lags the command by about rate * tau
    lag = plant.observe(ramped)[:, 5] - plant.wheel_angle(ramped)
    assert np.all(np.abs(lag) > 0) and np.all(np.abs(lag) < 0.05 * plant.params.steer_lag)


def test_any_dt_and_batches(track):
    plant = PacejkaPlant(track)
    s = random_obs(4, np.random.default_rng(4), track)
    x = plant.initial_state(s)
    assert x.shape == (4, 8)
    for action, u in (("delta", [0.01, 0.0, -0.02, 0.03]), ("delta_rate", [0.1, 0.0, -0.1, 0.2])):
        one = plant.step(x, u, action, dt=0.1)
        five = x
        for _ in range(5):
            five = plant.step(five, u, action, dt=0.02)
        np.testing.assert_allclose(one, five, rtol=0, atol=1e-12)  # same 0.01 s substeps
        rows = np.concatenate([plant.step(x[i : i + 1], u[i], action) for i in range(4)])
        np.testing.assert_allclose(one, rows, rtol=0, atol=1e-14)
        np.testing.assert_allclose(one, plant.step_numpy(x, u, action), rtol=0, atol=1e-13)
    assert plant.observe(x).shape == (4, 6)
    assert plant.wheel_angle(x).shape == (4,) and plant.lateral_acceleration(x).shape == (4,)
    np.testing.assert_array_equal(plant.observe(x), s)
    single = plant.initial_state(s[0])  # a single (6,) observation is a batch of one
    assert single.shape == (1, 8)
    odd = plant.step(x, np.zeros(4), "delta", dt=0.037)  # 4 substeps of 9.25 ms
    assert odd.shape == (4, 8) and np.all(np.isfinite(odd))


def test_pacejka_describe_steering_ratio_and_pickle(track):
    plant = PacejkaPlant(track)
    info = json.loads(json.dumps(plant.describe()))
    assert info["name"] == "pacejka" and info["mass"] == 1365.0
    assert 15.0 <= plant.steering_ratio <= 16.0
    x = plant.initial_state(np.zeros((2, 6)))
    before = plant.step(x, [0.01, 0.02], "delta")
    clone = pickle.loads(pickle.dumps(plant))
    np.testing.assert_array_equal(clone.step(x, [0.01, 0.02], "delta"), before)


def test_pacejka_bad_inputs_raise_clear_errors(track):
    plant = PacejkaPlant(track)
    x = plant.initial_state(np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"shape \(B, 8\).*initial_state"):
        plant.step(np.zeros((2, 6)), [0.0, 0.0], "delta")
    with pytest.raises(ValueError, match="one value per sample"):
        plant.step(x, [0.0, 0.0, 0.0], "delta")
    with pytest.raises(ValueError, match="accepted: delta, delta_rate"):
        plant.step(x, [0.0, 0.0], "steering")
    with pytest.raises(ValueError, match="dt must be a positive"):
        plant.step(x, [0.0, 0.0], "delta", dt=0.0)
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(x, [0.0, np.nan], "delta")
    with pytest.raises(ValueError, match="6 columns"):
        plant.initial_state(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="mass"):
        PacejkaParams(mass=-1.0)
    with pytest.raises(ValueError, match="v_x"):
        PacejkaPlant(track, v_x=0.0)
    with pytest.raises(ValueError, match="unknown PacejkaParams field.*accepted: .*steer_lag"):
        PacejkaPlant(track, params={"friction": 1.0})
    assert make_plant("pacejka", track, params={"mu": 1.0}).params.mu == 1.0


def test_bicycle_bad_inputs_raise_clear_errors(track):
    plant = BicyclePlant(track)
    x = plant.initial_state(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="one value per sample"):
        plant.step(x, [0.0], "delta")
    with pytest.raises(ValueError, match="6 columns"):
        plant.step(np.zeros((2, 5)), [0.0, 0.0], "delta")


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_compiled_pacejka_step_equals_casadi_vm_bit_for_bit(track, action):
    """The step compiled from CasADi's C (mpcil.native.casadi_c) against the mapped SX functions of
    up to CHUNK chained substeps (the VM path), for several dt (1, 5, 10, 14 substeps)."""
    plant = PacejkaPlant(track)
    rng = np.random.default_rng(7)
    obs = random_obs(64, rng, track)
    obs[:, 0] *= 4.0  # up to the nonlinear range of the tyres
    state = plant.initial_state(obs)
    state[:, 6] += rng.normal(0, 0.02, 64)  # the actuator away from the command
    u = rng.normal(0, 0.1, 64)
    assert plant._substep_function(action, 10).compiled()
    for dt in (0.01, 0.05, 0.1, 0.137):
        n = plant._substeps(dt)
        x = state.T
        for m in [plant.CHUNK] * (n // plant.CHUNK) + (
            [n % plant.CHUNK] if n % plant.CHUNK else []
        ):
            x = plant._step_function(action, m, 64)(x, u[None, :], np.full((1, 64), dt / n))
        vm = np.asarray(x).reshape(8, 64).T
        np.testing.assert_array_equal(plant.step(state, u, action, dt), vm)


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_compiled_model_step_and_jacobians_equal_casadi_vm_bit_for_bit(track, action, monkeypatch):
    """MPCModel.step / jacobians (compiled) against the same model with compilation off."""
    rng = np.random.default_rng(3)
    model = MPCModel(track, action)
    x = random_obs(50, rng, track)[:, : model.nx]
    x[:, 2] = rng.uniform(-20.0, track.length + 20.0, 50)  # both road ends too
    u = rng.normal(0, 0.1, (50, 1))
    assert model._batch_function("jac").compiled()
    step, (a, b) = model.step(x, u), model.jacobians(x, u)
    monkeypatch.setenv("MPCIL_CASADI_C", "0")
    vm_model = MPCModel(track, action)
    assert not vm_model._batch_function("jac").compiled()
    np.testing.assert_array_equal(step, vm_model.step(x, u))
    a_vm, b_vm = vm_model.jacobians(x, u)
    assert a.shape == (50, model.nx, model.nx) and b.shape == (50, model.nx, 1)
    np.testing.assert_array_equal(a, a_vm)
    np.testing.assert_array_equal(b, b_vm)
    assert np.abs(a - np.eye(model.nx)).max() > 1e-3  # a real Jacobian, not the identity


def test_compiled_function_survives_pickling(track):
    """A BatchFunction copied after use rebuilds its buffers (their addresses are cached)."""
    import gc

    fn = PacejkaPlant(track)._substep_function("delta_rate", 10)
    state = PacejkaPlant(track).initial_state(random_obs(3, np.random.default_rng(2), track))
    fn(state, np.zeros(3), 0.01)  # buffers built, addresses cached
    clone = pickle.loads(pickle.dumps(fn))
    del fn
    gc.collect()
    u = np.array([0.01, -0.02, 0.03])
    expected = PacejkaPlant(track)._substep_function("delta_rate", 10)(state, u, 0.01)[0]
    np.testing.assert_array_equal(clone(state, u, 0.01)[0], expected)


def test_pacejka_without_compiler_steps_identically(track, monkeypatch):
    rng = np.random.default_rng(5)
    state = PacejkaPlant(track).initial_state(random_obs(5, rng, track))
    u = rng.normal(0, 0.05, 5)
    compiled = PacejkaPlant(track).step(state, u, "delta_rate")
    monkeypatch.setenv("MPCIL_CASADI_C", "0")
    plant = PacejkaPlant(track)
    assert not plant._substep_function("delta_rate", 10).compiled()
    np.testing.assert_array_equal(plant.step(state, u, "delta_rate"), compiled)


def test_pacejka_keeps_the_lane_for_a_lap_with_a_simple_controller(track):
    """A proportional preview controller drives a whole lap: the plant and the track fit."""
    plant = PacejkaPlant(track)
    x = plant.initial_state(np.zeros((2, 6)))
    max_d = np.zeros(2)
    gains = np.array([0.02, 0.04])
    wheelbase = plant.params.wheelbase
    for _ in range(round(track.length / (V_X * 0.1))):
        s = plant.observe(x)
        feedforward = wheelbase * track.kappa(s[:, 2] + 10.0)
        u = feedforward - gains * s[:, 3] - 0.5 * s[:, 4]
        x = plant.step(x, u, "delta")
        max_d = np.maximum(max_d, np.abs(plant.observe(x)[:, 3]))
    assert np.all(max_d < 0.3)
    assert np.all(plant.observe(x)[:, 2] > track.length - 2.0)


# ---------------------------------------------------------------------- commonroad
@pytest.fixture(scope="module")
def commonroad():
    pytest.importorskip(
        "vehiclemodels",
        reason="commonroad-vehicle-models not installed (pip install mpcil[plants])",
    )
    from mpcil.plants.commonroad import CommonRoadPlant

    return CommonRoadPlant


def test_commonroad_drives_straight_at_50_kmh(commonroad):
    plant = commonroad(STRAIGHT)
    x = plant.initial_state(np.zeros((1, 6)))
    assert abs(plant.lateral_acceleration(x)[0]) < 0.01  # placed at rest: no start transient
    for _ in range(50):
        x = plant.step(x, [0.0], "delta")
    s = plant.observe(x)[0]
    assert plant.speed(x)[0] == pytest.approx(V_X, abs=1e-3)
    assert s[2] == pytest.approx(5.0 * V_X, abs=0.01)
    assert abs(s[3]) < 0.05 and abs(s[4]) < 2e-3 and abs(s[1]) < 5e-4  # a tiny tyre pull
    assert abs(plant.lateral_acceleration(x)[0]) < 0.01


def test_commonroad_follows_a_gentle_steering_input(commonroad):
    plant = commonroad(STRAIGHT)
    x = plant.initial_state(np.zeros((2, 6)))
    x = plant.step(x, [0.005, 0.0], "delta", dt=0.02)
    assert 0.0 < plant.wheel_angle(x)[0] < 0.005  # behind the servo
    for _ in range(60):
        x = plant.step(x, [0.005, 0.0], "delta")
    obs = plant.observe(x)
    np.testing.assert_allclose(plant.wheel_angle(x), [0.005, 0.0], atol=1e-9)
    r = obs[0, 1] - obs[1, 1]  # minus the straight-running pull
    kinematic = V_X * 0.005 / (plant.p.a + plant.p.b)
    assert 0.8 < r / kinematic < 1.0  # near-neutral steer, below the kinematic yaw rate
    ay = plant.lateral_acceleration(x)
    assert ay[0] == pytest.approx(V_X * obs[0, 1], rel=0.02)  # steady state: a_y = v r
    assert plant.speed(x)[0] == pytest.approx(V_X, abs=5e-3)
    # Frenet and global poses agree
    gx, gy = STRAIGHT.to_cartesian(obs[:, 2], obs[:, 3])
    np.testing.assert_allclose(np.column_stack([gx, gy]), x[:, 3:5], atol=1e-9)


def test_commonroad_frenet_on_a_curve_and_delta_rate(commonroad, track):
    plant = commonroad(track)
    s0 = np.array([[0.0, 0.0, track.knots_sigma[2] + 1.0, 0.5, 0.0, 0.0]])
    x = plant.initial_state(s0)
    np.testing.assert_allclose(plant.observe(x), s0, atol=1e-9)
    x = plant.step(x, [0.01], "delta_rate")
    assert plant.observe(x)[0, 5] == pytest.approx(0.001, abs=1e-12)
    assert 0.0 < plant.wheel_angle(x)[0] < 0.001
    assert plant.observe(x)[0, 2] == pytest.approx(s0[0, 2] + 0.1 * V_X, abs=0.01)
    info = json.loads(json.dumps(plant.describe()))
    assert info["vehicle"] == "ford_escort" and info["tyre_offsets"] is False


def test_commonroad_bad_inputs(commonroad):
    with pytest.raises(ValueError, match="accepted: ford_escort, bmw_320i, vw_vanagon"):
        commonroad(STRAIGHT, vehicle="trabant")
    with pytest.raises(ValueError, match="substep must be <="):
        commonroad(STRAIGHT, substep=0.01)
    plant = commonroad(STRAIGHT)
    with pytest.raises(ValueError, match="initial_state"):
        plant.step(np.zeros((1, 6)), [0.0], "delta")
    with pytest.raises(ValueError, match="accepted: delta, delta_rate"):
        plant.step(plant.initial_state(np.zeros((1, 6))), [0.0], "angle")


def test_commonroad_missing_package_names_the_extra(monkeypatch):
    from mpcil.plants import commonroad as module

    for name in (
        "vehiclemodels",
        "vehiclemodels.init_mb",
        "vehiclemodels.vehicle_dynamics_mb",
        "vehiclemodels.vehicle_parameters",
    ):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(ImportError, match=r"pip install mpcil\[plants\]"):
        module.CommonRoadPlant(STRAIGHT)
