"""The pacejka plant's open choices as parameters: the steering rate limit can be
switched off, and a yaw-rate gain mismatch against the MPC model f can be dialled in."""

import math

import numpy as np
import pytest

from mpcil.core.track import Track
from mpcil.core.vehicle import V_X
from mpcil.plants import BicyclePlant
from mpcil.plants.pacejka import PacejkaParams, PacejkaPlant

STRAIGHT = Track(np.array([0.0, 5000.0]), np.array([0.0, 0.0]), name="straight")


def steady_yaw_rate(plant, delta: float, seconds: float = 10.0) -> float:
    x = plant.initial_state(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, delta]]))
    for _ in range(round(seconds / 0.1)):
        x = plant.step(x, np.array([delta]), "delta")
    return float(x[0, 1])


def wheel_after_step(plant, command: float) -> float:
    x = plant.initial_state(np.zeros((1, 6)))
    return float(plant.wheel_angle(plant.step(x, np.array([command]), "delta"))[0])


def test_rate_limit_off_leaves_the_first_order_lag_alone() -> None:
    limited = PacejkaPlant(STRAIGHT, steer_rate_limit=0.8, steer_lag=0.08)
    free = PacejkaPlant(STRAIGHT, steer_rate_limit=None, steer_lag=0.08)
    assert wheel_after_step(limited, 0.3) == pytest.approx(0.08, rel=1e-9)  # 0.8 rad/s x 0.1 s
    lag_only = 0.3 * (1.0 - math.exp(-0.1 / 0.08))
    assert wheel_after_step(free, 0.3) == pytest.approx(lag_only, rel=2e-3)  # RK4, 10 substeps


def test_yaw_gain_mismatch_sets_the_linear_yaw_rate_gain() -> None:
    nominal = steady_yaw_rate(PacejkaPlant(STRAIGHT, yaw_gain_mismatch=0.0), 0.005)
    for mismatch in (0.05, 0.1, 0.2):
        plant = PacejkaPlant(STRAIGHT, yaw_gain_mismatch=mismatch)
        ratio = steady_yaw_rate(plant, 0.005) / nominal
        assert ratio == pytest.approx(1.0 - mismatch, abs=2e-3), mismatch


def test_yaw_gain_of_the_nominal_car_is_the_understeer_formula_and_close_to_f() -> None:
    p = PacejkaParams(yaw_gain_mismatch=0.0)
    cf, cr = p.axle_stiffness()
    k_us = p.mass * (p.lr / cf - p.lf / cr) / (p.lf + p.lr)
    assert p.yaw_rate_gain(V_X) == pytest.approx(V_X / (p.lf + p.lr + k_us * V_X**2), rel=1e-15)
    simulated = steady_yaw_rate(PacejkaPlant(STRAIGHT, yaw_gain_mismatch=0.0), 0.002) / 0.002
    assert simulated == pytest.approx(p.yaw_rate_gain(V_X), rel=2e-3)
    f_gain = steady_yaw_rate(BicyclePlant(STRAIGHT), 0.002) / 0.002
    assert abs(simulated / f_gain - 1.0) < 0.01  # why a mismatch knob is needed at all


def test_no_mismatch_keeps_the_nominal_arithmetic() -> None:
    plant = PacejkaPlant(STRAIGHT, yaw_gain_mismatch=0.0)
    assert plant.dynamics_params is plant.params
    mismatched = PacejkaPlant(STRAIGHT, yaw_gain_mismatch=0.1)
    assert mismatched.dynamics_params.stiffness_front < mismatched.params.stiffness_front
    assert mismatched.dynamics_params.stiffness_rear == mismatched.params.stiffness_rear


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"steer_rate_limit": 0.0}, "steer_rate_limit (or None: no limit)"),
        ({"yaw_gain_mismatch": 0.7}, "yaw_gain_mismatch must be in (-0.5, 0.5)"),
    ],
)
def test_impossible_values_name_the_field(overrides: dict, needle: str) -> None:
    with pytest.raises(ValueError) as err:
        PacejkaPlant(STRAIGHT, **overrides)
    assert needle in str(err.value)
