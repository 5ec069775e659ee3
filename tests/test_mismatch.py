"""mpcil.bench.mismatch: f against the plants (zero for bicycle, the understeer formula for
pacejka's linear range)."""

from __future__ import annotations

import math

import pytest

from mpcil.bench import mismatch
from mpcil.core.vehicle import V_X, VehicleParams
from mpcil.plants.pacejka import PacejkaParams


def _linear_yaw_gain(m: float, lf: float, lr: float, cf: float, cr: float, v: float) -> float:
    """Steady-state r / delta of a linear single track: v / (L + K_us v^2),
    K_us = m / L (l_r / C_f - l_f / C_r) (axle stiffnesses C in N/rad)."""
    wheelbase = lf + lr
    understeer = m / wheelbase * (lr / cf - lf / cr)
    return v / (wheelbase + understeer * v * v)


def test_bicycle_has_no_mismatch():
    m = mismatch.measure_mismatch("bicycle", n_laps=1)
    assert m.small_angle_ratio == pytest.approx(1.0, abs=1e-12)
    assert [g.ratio for g in m.gains] == pytest.approx([1.0] * len(m.gains), abs=1e-12)
    assert [g.a_y_model for g in m.gains] == pytest.approx(list(mismatch.A_Y_TARGETS), rel=0.02)
    assert all(g.steady for g in m.gains)
    assert m.one_step_yaw_rms == 0.0 and m.one_step_d_rms == 0.0
    assert m.one_second_yaw_rms == 0.0 and m.one_second_d_rms == 0.0
    assert 0.3 < m.human_a_y_max < 3.0 and m.human_a_y_min < 0.0 < m.human_a_y_max_signed
    assert "| 0.0088 |" in mismatch.markdown(m)


def test_pacejka_small_angle_gain_ratio_is_the_understeer_formula():
    p, f = PacejkaParams(yaw_gain_mismatch=0.0), VehicleParams()

    def axle(fz: float, stiffness: float) -> float:  # 2 K(Fz) at the static wheel load
        return (
            2.0
            * stiffness
            * p.nominal_load
            * math.sin(2.0 * math.atan(fz / (p.stiffness_load * p.nominal_load)))
        )

    fz_front, fz_rear = p.static_wheel_loads()
    cf, cr = axle(fz_front, p.stiffness_front), axle(fz_rear, p.stiffness_rear)
    hand = _linear_yaw_gain(p.mass, p.lf, p.lr, cf, cr, V_X) / _linear_yaw_gain(
        f.mass, f.lf, f.lr, f.cf, f.cr, V_X
    )
    nominal = {"yaw_gain_mismatch": 0.0}  # the nominal car (the default softens its front axle)
    small, gains = mismatch.steady_gains("pacejka", f, a_y_targets=(0.5, 6.0), plant_kwargs=nominal)
    assert small == pytest.approx(hand, abs=2e-4)
    assert hand != pytest.approx(1.0, abs=1e-3)  # the check can tell the two cars apart
    assert gains[1].ratio < 0.95  # the magic-formula tyres saturate: less yaw gain at 6 m/s^2


def test_bad_inputs_name_what_is_accepted(capsys):
    with pytest.raises(ValueError, match="n_laps must be >= 1"):
        mismatch.measure_mismatch("bicycle", n_laps=0)
    with pytest.raises(ValueError, match="settle must be at least 2 s"):
        mismatch.steady_gains("bicycle", settle=1.0)
    assert mismatch.main(["--plant", "bicycle", "mu"]) == 2
    assert "must be key=value" in capsys.readouterr().err
    assert mismatch.main(["--plant", "tractor"]) == 2
    assert "accepted: bicycle, commonroad, pacejka" in capsys.readouterr().err
