"""The MPC model f (paper sec. 4.2, eqs. 5 and 7 [eq:vehiclemodel, mpc:discrmodel]): RK4 against
an independent fine integration of the same ODE, its convergence order, Jacobians against finite
differences, lateral acceleration."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mpcil.core.model import MPCModel, check_action, state_names
from mpcil.core.track import Track
from mpcil.core.vehicle import V_X, VehicleParams

P = VehicleParams()


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def paper_ode(x: np.ndarray, delta: float, track: Track) -> list[float]:
    """Paper eq. 5 [eq:vehiclemodel] plus a dynamic bicycle with linear tyres, written out
    independently."""
    beta, r, sigma, d, phi = x[:5]
    v = V_X
    v_y = v * np.tan(beta)
    f_front = P.cf * (delta - np.arctan((v_y + P.lf * r) / v))
    f_rear = P.cr * (-np.arctan((v_y - P.lr * r) / v))
    kappa = float(track.kappa(sigma))
    sigma_dot = (v * np.cos(phi) - v_y * np.sin(phi)) / (1.0 - kappa * d)
    return [
        (f_front + f_rear) / (P.mass * v) - r,
        (P.lf * f_front - P.lr * f_rear) / P.yaw_inertia,
        sigma_dot,
        v * np.sin(phi) + v_y * np.cos(phi),
        r - kappa * sigma_dot,
    ]


def reference(track: Track, x0: np.ndarray, action: str, u: float, horizon: float) -> np.ndarray:
    if action == "delta":
        rhs = lambda t, x: paper_ode(x, u, track)  # noqa: E731
    else:
        rhs = lambda t, x: paper_ode(x, x[5], track) + [u]  # noqa: E731
    sol = solve_ivp(rhs, (0.0, horizon), x0, rtol=1e-10, atol=1e-12, method="DOP853")
    return sol.y[:, -1]


def rollout(track: Track, action: str, dt: float, x0: np.ndarray, u: float, horizon: float):
    model = MPCModel(track, action, dt=dt)
    x = x0[None, :]
    for _ in range(round(horizon / dt)):
        x = model.step(x, [[u]])
    return x[0]


@pytest.mark.parametrize(
    "action,x0,u",
    [
        ("delta", [0.01, 0.05, 23.0, 0.3, -0.02], 0.03),
        ("delta_rate", [0.01, 0.05, 23.0, 0.3, -0.02, 0.01], 0.05),
    ],
)
def test_rk4_matches_fine_integration_with_fourth_order(track, action, x0, u):
    """The window starts on the first clothoid (kappa varies) and crosses no knot in 1 s."""
    x0 = np.array(x0)
    assert track.knots_sigma[1] < x0[2] and x0[2] + 1.1 * V_X < track.knots_sigma[2]
    ref = reference(track, x0, action, u, 1.0)
    errors = [
        np.abs(rollout(track, action, dt, x0, u, 1.0) - ref).max() for dt in (0.1, 0.05, 0.025)
    ]
    assert errors[0] < 2e-6  # dt = 0.1 s, the MPC's step (measured 7e-7 for "delta")
    order = np.log2(errors[1] / errors[2])
    assert 3.6 < order < 4.6, errors


def test_step_function_and_batched_step_agree(track):
    model = MPCModel(track, "delta_rate")
    rng = np.random.default_rng(0)
    x = np.column_stack(
        [
            rng.normal(0, 0.01, 5),
            rng.normal(0, 0.05, 5),
            rng.uniform(0, 1200, 5),
            rng.normal(0, 0.5, 5),
            rng.normal(0, 0.02, 5),
            rng.normal(0, 0.02, 5),
        ]
    )
    u = rng.normal(0, 0.1, (5, 1))
    batched = model.step(x, u)
    fn = model.step_function()
    single = np.stack([np.asarray(fn(x[i], u[i])).ravel() for i in range(5)])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-14)
    assert batched.shape == (5, 6)


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_jacobians_match_central_differences(track, action):
    model = MPCModel(track, action)
    rng = np.random.default_rng(1)
    b = 3
    columns = [
        rng.normal(0, 0.01, b),
        rng.normal(0, 0.05, b),
        track.knots_sigma[[2, 5, 9]] + 4.0,
        rng.normal(0, 0.5, b),
        rng.normal(0, 0.02, b),
    ]
    if model.nx == 6:
        columns.append(rng.normal(0, 0.02, b))
    x = np.column_stack(columns)
    u = rng.normal(0, 0.02, (b, 1))
    a, bu = model.jacobians(x, u)
    assert a.shape == (b, model.nx, model.nx) and bu.shape == (b, model.nx, 1)
    eps = 1e-6  # sigma ~ 1e3, so the differences of sigma cancel to ~1e-8: atol 1e-7
    for j in range(model.nx):
        e = np.zeros(model.nx)
        e[j] = eps
        fd = (model.step(x + e, u) - model.step(x - e, u)) / (2 * eps)
        np.testing.assert_allclose(a[:, :, j], fd, rtol=1e-6, atol=1e-7)
    fd_u = (model.step(x, u + eps) - model.step(x, u - eps)) / (2 * eps)
    np.testing.assert_allclose(bu[:, :, 0], fd_u, rtol=1e-6, atol=1e-7)


def test_lateral_acceleration_known_answers():
    straight = Track(np.array([0.0, 5000.0]), np.array([0.0, 0.0]))
    model = MPCModel(straight, "delta")
    x = np.array([[0.01, 0.04, 10.0, 0.2, 0.01]])
    delta = 0.02
    # a_y = (F_front + F_rear) / m with the linear tyres
    v_y = V_X * np.tan(0.01)
    forces = P.cf * (delta - np.arctan((v_y + P.lf * 0.04) / V_X)) + P.cr * (
        -np.arctan((v_y - P.lr * 0.04) / V_X)
    )
    assert model.lateral_acceleration(x, [[delta]])[0] == pytest.approx(forces / P.mass, rel=1e-12)
    # steady state: beta_dot = 0, so a_y = v_x r; the linear yaw gain v / (L + K_us v^2)
    xs = np.zeros((1, 5))
    for _ in range(200):
        xs = model.step(xs, [[delta]])
    ay = model.lateral_acceleration(xs, [[delta]])[0]
    assert ay == pytest.approx(V_X * xs[0, 1], rel=1e-6)
    wheelbase = P.lf + P.lr
    k_us = P.mass / wheelbase * (P.lr / P.cf - P.lf / P.cr)
    assert xs[0, 1] / delta == pytest.approx(V_X / (wheelbase + k_us * V_X**2), rel=1e-3)


def test_state_names_and_bad_inputs(track):
    assert state_names("delta") == ("beta", "yaw_rate", "sigma", "d", "phi")
    assert state_names("delta_rate")[-1] == "delta"
    with pytest.raises(ValueError, match="accepted: delta, delta_rate"):
        check_action("steer")
    model = MPCModel(track, "delta")
    with pytest.raises(ValueError, match="5 columns"):
        model.step(np.zeros((2, 6)), np.zeros((2, 1)))
