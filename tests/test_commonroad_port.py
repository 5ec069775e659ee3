"""The array port of CommonRoad's multi-body model (mpcil.plants.mb_dynamics) against the
package's own scalar functions, sample by sample, and the batched commonroad plant step against
the same step built on the package's ``vehicle_dynamics_mb``."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpcil.core.track import Track
from mpcil.core.vehicle import V_X

pytest.importorskip(
    "vehiclemodels", reason="commonroad-vehicle-models not installed (pip install mpcil[plants])"
)
from vehiclemodels.init_mb import init_mb
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

from mpcil.plants import mb_dynamics
from mpcil.plants.commonroad import CommonRoadPlant

TOL = 1e-12


def _close(ours: np.ndarray, ref: np.ndarray, axis: int) -> None:
    """Agreement to TOL relative to each quantity's scale over the samples (a row or column:
    positions of hundreds of metres and compliances of micrometres side by side)."""
    scale = np.maximum(1.0, np.max(np.abs(ref), axis=axis, keepdims=True))
    err = np.abs(ours - ref) / scale
    assert err.max() < TOL, (
        f"max scaled error {err.max():.2e} at {np.unravel_index(err.argmax(), err.shape)}"
    )


def _random_states(p, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(29, n) states around a cornering car at 50 km/h, some at the steering limit, a few
    below 0.1 m/s (the package's kinematic branch) and some with a locked wheel; (2, n) inputs."""
    base = np.array(init_mb([10.0, -5.0, 0.02, V_X, 0.3, 0.1, 0.01], p))
    spread = np.r_[
        [50, 50, 0.05, 1, 0.5, 0.1, 0.02, 0.1, 0.02, 0.1, 0.3, 0.01, 0.05],
        [0.02, 0.1, 0.3, 0.005, 0.05, 0.02, 0.1, 0.3, 0.005, 0.05],
        [1, 1, 1, 1, 0.001, 0.001],
    ]
    x = base[:, None] + rng.normal(size=(29, n)) * spread[:, None]
    u = rng.normal(size=(2, n)) * np.array([[0.5], [2.0]])
    x[2, :10] = p.steering.max + 0.01 * rng.uniform(size=10)  # at the limit, steering on
    u[0, :5] = np.abs(u[0, :5])
    x[2, 10:15] = p.steering.min
    u[0, 10:15] = -np.abs(u[0, 10:15])
    x[3, 20:25] = rng.uniform(-0.09, 0.09, size=5)  # kinematic branch
    x[23, 30:33] = -0.5  # a wheel spinning backwards: its derivative is held at 0
    u[1, 40:45] = 20.0  # beyond the acceleration limits
    u[1, 45:50] = -20.0
    return x, u


@pytest.mark.parametrize("vehicle_id", [1, 2, 3])
def test_mb_rhs_matches_the_package_sample_by_sample(vehicle_id):
    p = setup_vehicle_parameters(vehicle_id=vehicle_id)
    x, u = _random_states(p, np.random.default_rng(vehicle_id), 200)
    ref = np.array([vehicle_dynamics_mb(list(x[:, i]), list(u[:, i]), p) for i in range(200)]).T
    with np.errstate(divide="ignore", invalid="ignore"):
        ours = np.array(mb_dynamics.mb_rhs(x, u, p, mb_dynamics.NUMPY))
    _close(ours, ref, axis=1)
    xs, us = ca.SX.sym("x", 29), ca.SX.sym("u", 2)
    fn = ca.Function(
        "mb", [xs, us], [ca.vertcat(*mb_dynamics.mb_rhs(xs, us, p, mb_dynamics.CASADI))]
    )
    _close(np.array(fn.map(200)(x, u)), ref, axis=1)
    assert np.all(ours[23, 30:33] == 0.0)  # the package's "no negative wheel spin"


def test_init_mb_rows_matches_the_package():
    p = setup_vehicle_parameters(vehicle_id=1)
    core = np.array(
        [[1.0, -2.0, 0.03, 13.0, 0.4, 0.1, 0.02], [5.0, 3.0, -0.01, 14.0, -1.0, -0.2, -0.01]]
    )
    ours = mb_dynamics.init_mb_rows(*core.T, p)
    ref = np.array([init_mb(list(c), p) for c in core]).T
    np.testing.assert_allclose(ours, ref, rtol=1e-15, atol=1e-15)


@pytest.fixture(scope="module")
def paper_plant():
    return CommonRoadPlant(Track.paper())


def _lane_keeper(plant, obs, t):
    """Feed-forward + proportional lane keeping with a weaving term (excites the dynamics)."""
    wheelbase = plant.p.a + plant.p.b
    ff = wheelbase * plant.track.kappa(obs[:, 2] + 10.0)
    weave = 0.01 * np.sin(2 * np.pi * 0.3 * t + np.arange(obs.shape[0]))
    return ff - 0.04 * obs[:, 3] - 0.5 * obs[:, 4] + weave


def test_batched_step_matches_the_package_along_a_lap(paper_plant):
    """300 steps (30 s, about 420 m) of a real lap, two cars: at every state the batched
    compiled step equals the package-based scalar step; the numpy step on every 10th."""
    plant = paper_plant
    x = plant.initial_state(np.array([[0.0, 0.0, 0.0, 0.3, 0.0, 0.0], [0, 0, 0, -0.5, 0.02, 0.0]]))
    x_alone = x.copy()  # integrated by the scalar reference only
    for k in range(300):
        u = _lane_keeper(plant, plant.observe(x), 0.1 * k)
        nxt = plant.step(x, u, "delta")
        _close(nxt, plant.step_scalar(x, u, "delta"), axis=0)
        if k % 10 == 0:
            _close(plant.step_numpy(x, u, "delta"), nxt, axis=0)
        x_alone = plant.step_scalar(
            x_alone, _lane_keeper(plant, plant.observe(x_alone), 0.1 * k), "delta"
        )
        x = nxt
    assert plant.observe(x)[:, 2].min() > 400.0
    assert np.abs(plant.lateral_acceleration(x)).max() > 0.05  # it was cornering
    # 300 closed-loop steps apart: the two integrations still agree to rounding
    np.testing.assert_allclose(x, x_alone, rtol=1e-9, atol=1e-9)
    # other step lengths and the steering-rate action
    for action, u, dt in (("delta_rate", [0.05, -0.02], 0.1), ("delta", [0.01, 0.0], 0.02)):
        _close(plant.step(x, u, action, dt), plant.step_scalar(x, u, action, dt), axis=0)
        _close(plant.step_numpy(x, u, action, dt), plant.step_scalar(x, u, action, dt), axis=0)


def test_lateral_acceleration_matches_the_package(paper_plant):
    plant = paper_plant
    x = plant.initial_state(np.array([[0.01, 0.05, 100.0, 0.2, 0.01, 0.02]] * 2))
    x = plant.step(x, [0.02, -0.01], "delta")
    ref = []
    for z in x:
        mb = z[3:].tolist()
        steer = (z[1] - mb[2]) / plant.steer_lag
        acc = plant.speed_gains[0] * (plant.v_x - mb[3]) + plant.speed_gains[1] * z[2]
        f = vehicle_dynamics_mb(mb, [steer, acc], plant.p)
        ref.append(f[10] + mb[5] * mb[3])
    np.testing.assert_allclose(plant.lateral_acceleration(x), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(plant.lateral_acceleration_numpy(x), ref, rtol=1e-12, atol=1e-12)


def test_without_a_compiler_the_same_step(paper_plant, monkeypatch):
    """CasADi's virtual machine (no C compiler) gives the compiled step to rounding (not bit
    for bit here: single substeps differ in the last bit of a few states)."""
    monkeypatch.setenv("MPCIL_CASADI_C", "0")
    vm = CommonRoadPlant(paper_plant.track)
    s0 = np.array([[0.0, 0.0, 50.0, 0.1, 0.0, 0.0]])
    x = paper_plant.initial_state(s0)
    _close(vm.initial_state(s0), x, axis=0)
    _close(vm.step(x, [0.01], "delta"), paper_plant.step(x, [0.01], "delta"), axis=0)
