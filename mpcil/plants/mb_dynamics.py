"""CommonRoad's multi-body vehicle dynamics as array code: ``vehicle_dynamics_mb`` of
``commonroad-vehicle-models`` 3.0.2 (Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020,
BSD-3), with its tyre model (``vehiclemodels.utils.tire_model``), steering and acceleration
constraints and low-speed kinematic branch (``vehicle_dynamics_ks_cog``), ported line by line.

The package evaluates one sample in scalar Python (``math``, ``if``). Here every state is a row
(a numpy array over the batch, or a CasADi ``SX`` symbol), branches are element-wise selects, and
the arithmetic keeps the package's expressions in the package's order, so the numbers agree with
it to rounding (tested sample by sample in tests/test_plants.py). The parameters are the package's
own objects (``setup_vehicle_parameters``, read from its YAML files at run time); nothing is
copied into mpcil.

State rows (29, the package's order): x, y, steering angle, v_x, yaw, yaw rate, roll, roll rate,
pitch, pitch rate, v_y, z, v_z; front unsprung roll, roll rate, v_y, z, v_z; the same rear; four
wheel speeds; the front and rear lateral compliance ``delta_y``. Inputs: steering rate,
acceleration.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

GRAVITY = 9.81
N_MB = 29
WHEEL_SPEEDS = slice(23, 27)
"""Rows of the four wheel angular speeds, which the package keeps non-negative."""


NUMPY = SimpleNamespace(
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    atan=np.arctan,
    sqrt=np.sqrt,
    fabs=np.abs,
    sign=np.sign,
    where=np.where,
    logical_or=np.logical_or,
    logical_and=np.logical_and,
)
"""Element-wise operations over numpy arrays (the batch)."""

CASADI = SimpleNamespace(
    sin=ca.sin,
    cos=ca.cos,
    tan=ca.tan,
    atan=ca.atan,
    sqrt=ca.sqrt,
    fabs=ca.fabs,
    sign=ca.sign,
    where=ca.if_else,
    logical_or=ca.logic_or,
    logical_and=ca.logic_and,
)
"""The same operations on CasADi ``SX`` (selects by ``if_else``)."""


def steering_constraints(angle: Any, rate: Any, p: Any, lib: Any) -> Any:
    """``vehiclemodels.utils.steering_constraints``: no rate beyond the angle limits, the rate
    clipped to ``[v_min, v_max]``.

    Args:
        angle: road-wheel steering angle (rad).
        rate: the asked steering rate (rad/s).
        p: the package's steering parameters (``min``, ``max``, ``v_min``, ``v_max``).
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        The steering rate applied (rad/s).
    """
    at_limit = lib.logical_or(
        lib.logical_and(angle <= p.min, rate <= 0), lib.logical_and(angle >= p.max, rate >= 0)
    )
    clipped = lib.where(rate <= p.v_min, p.v_min, lib.where(rate >= p.v_max, p.v_max, rate))
    return lib.where(at_limit, 0.0, clipped)


def acceleration_constraints(velocity: Any, accel: Any, p: Any, lib: Any) -> Any:
    """``vehiclemodels.utils.acceleration_constraints``: engine power limit above ``v_switch``,
    ``|a| <= a_max``, no acceleration beyond the speed limits.

    Args:
        velocity: longitudinal speed (m/s).
        accel: the asked acceleration (m/s^2).
        p: the package's longitudinal parameters.
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        The acceleration applied (m/s^2).
    """
    pos_limit = lib.where(velocity > p.v_switch, p.a_max * p.v_switch / velocity, p.a_max)
    at_limit = lib.logical_or(
        lib.logical_and(velocity <= p.v_min, accel <= 0),
        lib.logical_and(velocity >= p.v_max, accel >= 0),
    )
    clipped = lib.where(
        accel <= -p.a_max, -p.a_max, lib.where(accel >= pos_limit, pos_limit, accel)
    )
    return lib.where(at_limit, 0.0, clipped)


def formula_longitudinal(kappa: Any, gamma: Any, fz: Any, p: Any, lib: Any) -> Any:
    """Pure longitudinal slip force (``tire_model.formula_longitudinal``, Pacejka's magic formula).

    Args:
        kappa: longitudinal slip.
        gamma: camber angle (rad).
        fz: vertical load (N).
        p: the package's tyre parameters.
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        ``F_x0`` (N).
    """
    kappa = -kappa
    s_hx = p.p_hx1
    s_vx = fz * p.p_vx1
    kappa_x = kappa + s_hx
    mu_x = p.p_dx1 * (1 - p.p_dx3 * gamma**2)
    c_x = p.p_cx1
    d_x = mu_x * fz
    e_x = p.p_ex1
    k_x = fz * p.p_kx1
    b_x = k_x / (c_x * d_x)
    return d_x * lib.sin(
        c_x * lib.atan(b_x * kappa_x - e_x * (b_x * kappa_x - lib.atan(b_x * kappa_x))) + s_vx
    )


def formula_lateral(alpha: Any, gamma: Any, fz: Any, p: Any, lib: Any) -> tuple[Any, Any]:
    """Pure lateral slip force and friction (``tire_model.formula_lateral``).

    Args:
        alpha: slip angle (rad).
        gamma: camber angle (rad).
        fz: vertical load (N).
        p: the package's tyre parameters.
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        ``(F_y0, mu_y)``: the force (N) and the lateral friction coefficient.
    """
    s_hy = lib.sign(gamma) * (p.p_hy1 + p.p_hy3 * lib.fabs(gamma))
    s_vy = lib.sign(gamma) * fz * (p.p_vy1 + p.p_vy3 * lib.fabs(gamma))
    alpha_y = alpha + s_hy
    mu_y = p.p_dy1 * (1 - p.p_dy3 * gamma**2)
    c_y = p.p_cy1
    d_y = mu_y * fz
    e_y = p.p_ey1
    k_y = fz * p.p_ky1
    b_y = k_y / (c_y * d_y)
    f_y = (
        d_y
        * lib.sin(c_y * lib.atan(b_y * alpha_y - e_y * (b_y * alpha_y - lib.atan(b_y * alpha_y))))
        + s_vy
    )
    return f_y, mu_y


def formula_longitudinal_comb(kappa: Any, alpha: Any, f0_x: Any, p: Any, lib: Any) -> Any:
    """Combined-slip longitudinal force (``tire_model.formula_longitudinal_comb``).

    Args:
        kappa: longitudinal slip.
        alpha: slip angle (rad).
        f0_x: the pure-slip force (N).
        p: the package's tyre parameters.
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        ``F_x`` (N).
    """
    s_hxalpha = p.r_hx1
    alpha_s = alpha + s_hxalpha
    b_xalpha = p.r_bx1 * lib.cos(lib.atan(p.r_bx2 * kappa))
    c_xalpha = p.r_cx1
    e_xalpha = p.r_ex1
    d_xalpha = f0_x / (
        lib.cos(
            c_xalpha
            * lib.atan(
                b_xalpha * s_hxalpha
                - e_xalpha * (b_xalpha * s_hxalpha - lib.atan(b_xalpha * s_hxalpha))
            )
        )
    )
    return d_xalpha * lib.cos(
        c_xalpha
        * lib.atan(
            b_xalpha * alpha_s - e_xalpha * (b_xalpha * alpha_s - lib.atan(b_xalpha * alpha_s))
        )
    )


def formula_lateral_comb(
    kappa: Any, alpha: Any, gamma: Any, mu_y: Any, fz: Any, f0_y: Any, p: Any, lib: Any
) -> Any:
    """Combined-slip lateral force (``tire_model.formula_lateral_comb``).

    Args:
        kappa: longitudinal slip.
        alpha: slip angle (rad).
        gamma: camber angle (rad).
        mu_y: lateral friction coefficient (from :func:`formula_lateral`).
        fz: vertical load (N).
        f0_y: the pure-slip force (N).
        p: the package's tyre parameters.
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        ``F_y`` (N).
    """
    s_hykappa = p.r_hy1
    kappa_s = kappa + s_hykappa
    b_ykappa = p.r_by1 * lib.cos(lib.atan(p.r_by2 * (alpha - p.r_by3)))
    c_ykappa = p.r_cy1
    e_ykappa = p.r_ey1
    d_ykappa = f0_y / (
        lib.cos(
            c_ykappa
            * lib.atan(
                b_ykappa * s_hykappa
                - e_ykappa * (b_ykappa * s_hykappa - lib.atan(b_ykappa * s_hykappa))
            )
        )
    )
    d_vykappa = mu_y * fz * (p.r_vy1 + p.r_vy3 * gamma) * lib.cos(lib.atan(p.r_vy4 * alpha))
    s_vykappa = d_vykappa * lib.sin(p.r_vy5 * lib.atan(p.r_vy6 * kappa))
    return (
        d_ykappa
        * lib.cos(
            c_ykappa
            * lib.atan(
                b_ykappa * kappa_s - e_ykappa * (b_ykappa * kappa_s - lib.atan(b_ykappa * kappa_s))
            )
        )
        + s_vykappa
    )


def mb_rhs(x: Any, u_init: Any, p: Any, lib: Any = NUMPY) -> list[Any]:
    """Right-hand side of the multi-body model (``vehicle_dynamics_mb(x, u, p)``), batched.

    Args:
        x: the 29 state rows (indexable; each row a (B,) array or an ``SX``).
        u_init: the two input rows (steering rate rad/s, acceleration m/s^2), before the
            package's steering and acceleration constraints.
        p: the package's ``VehicleParameters`` (``setup_vehicle_parameters(vehicle_id)``).
        lib: :data:`NUMPY` or :data:`CASADI`.

    Returns:
        The 29 time derivatives, in the package's order.
    """
    g = GRAVITY
    u0 = steering_constraints(x[2], u_init[0], p.steering, lib)
    u1 = acceleration_constraints(x[3], u_init[1], p.longitudinal, lib)
    slow = lib.fabs(x[3]) < 0.1  # the package's switch to the kinematic model

    beta = lib.where(slow, 0.0, lib.atan(x[10] / x[3]))
    vel = lib.sqrt(x[3] ** 2 + x[10] ** 2)

    # vertical tyre forces
    f_z_lf = (x[16] + p.R_w * (lib.cos(x[13]) - 1) - 0.5 * p.T_f * lib.sin(x[13])) * p.K_zt
    f_z_rf = (x[16] + p.R_w * (lib.cos(x[13]) - 1) + 0.5 * p.T_f * lib.sin(x[13])) * p.K_zt
    f_z_lr = (x[21] + p.R_w * (lib.cos(x[18]) - 1) - 0.5 * p.T_r * lib.sin(x[18])) * p.K_zt
    f_z_rr = (x[21] + p.R_w * (lib.cos(x[18]) - 1) + 0.5 * p.T_r * lib.sin(x[18])) * p.K_zt

    # wheel-centre speeds along the wheel (no negative wheel spin)
    u_w_lf = (x[3] + 0.5 * p.T_f * x[5]) * lib.cos(x[2]) + (x[10] + p.a * x[5]) * lib.sin(x[2])
    u_w_rf = (x[3] - 0.5 * p.T_f * x[5]) * lib.cos(x[2]) + (x[10] + p.a * x[5]) * lib.sin(x[2])
    u_w_lr = x[3] + 0.5 * p.T_r * x[5]
    u_w_rr = x[3] - 0.5 * p.T_r * x[5]
    u_w_lf = lib.where(u_w_lf < 0.0, u_w_lf * 0, u_w_lf)
    u_w_rf = lib.where(u_w_rf < 0.0, u_w_rf * 0, u_w_rf)
    u_w_lr = lib.where(u_w_lr < 0.0, u_w_lr * 0, u_w_lr)
    u_w_rr = lib.where(u_w_rr < 0.0, u_w_rr * 0, u_w_rr)

    # longitudinal slips and lateral slip angles (zero in the kinematic branch)
    s_lf = lib.where(slow, 0.0, 1 - p.R_w * x[23] / u_w_lf)
    s_rf = lib.where(slow, 0.0, 1 - p.R_w * x[24] / u_w_rf)
    s_lr = lib.where(slow, 0.0, 1 - p.R_w * x[25] / u_w_lr)
    s_rr = lib.where(slow, 0.0, 1 - p.R_w * x[26] / u_w_rr)
    lat_f = x[10] + p.a * x[5] - x[14] * (p.R_w - x[16])
    lat_r = x[10] - p.b * x[5] - x[19] * (p.R_w - x[21])
    alpha_lf = lib.where(slow, 0.0, lib.atan(lat_f / (x[3] + 0.5 * p.T_f * x[5])) - x[2])
    alpha_rf = lib.where(slow, 0.0, lib.atan(lat_f / (x[3] - 0.5 * p.T_f * x[5])) - x[2])
    alpha_lr = lib.where(slow, 0.0, lib.atan(lat_r / (x[3] + 0.5 * p.T_r * x[5])))
    alpha_rr = lib.where(slow, 0.0, lib.atan(lat_r / (x[3] - 0.5 * p.T_r * x[5])))

    # auxiliary suspension movement
    cos6 = lib.cos(x[6])
    z_slf = (
        (p.h_s - p.R_w + x[16] - x[11]) / cos6
        - p.h_s
        + p.R_w
        + p.a * x[8]
        + 0.5 * (x[6] - x[13]) * p.T_f
    )
    z_srf = (
        (p.h_s - p.R_w + x[16] - x[11]) / cos6
        - p.h_s
        + p.R_w
        + p.a * x[8]
        - 0.5 * (x[6] - x[13]) * p.T_f
    )
    z_slr = (
        (p.h_s - p.R_w + x[21] - x[11]) / cos6
        - p.h_s
        + p.R_w
        - p.b * x[8]
        + 0.5 * (x[6] - x[18]) * p.T_r
    )
    z_srr = (
        (p.h_s - p.R_w + x[21] - x[11]) / cos6
        - p.h_s
        + p.R_w
        - p.b * x[8]
        - 0.5 * (x[6] - x[18]) * p.T_r
    )
    dz_slf = x[17] - x[12] + p.a * x[9] + 0.5 * (x[7] - x[14]) * p.T_f
    dz_srf = x[17] - x[12] + p.a * x[9] - 0.5 * (x[7] - x[14]) * p.T_f
    dz_slr = x[22] - x[12] - p.b * x[9] + 0.5 * (x[7] - x[19]) * p.T_r
    dz_srr = x[22] - x[12] - p.b * x[9] - 0.5 * (x[7] - x[19]) * p.T_r

    # camber angles
    gamma_lf = x[6] + p.D_f * z_slf + p.E_f * (z_slf) ** 2
    gamma_rf = x[6] - p.D_f * z_srf - p.E_f * (z_srf) ** 2
    gamma_lr = x[6] + p.D_r * z_slr + p.E_r * (z_slr) ** 2
    gamma_rr = x[6] - p.D_r * z_srr - p.E_r * (z_srr) ** 2

    # tyre forces: pure slip, then combined slip
    t = p.tire
    f0_x_lf = formula_longitudinal(s_lf, gamma_lf, f_z_lf, t, lib)
    f0_x_rf = formula_longitudinal(s_rf, gamma_rf, f_z_rf, t, lib)
    f0_x_lr = formula_longitudinal(s_lr, gamma_lr, f_z_lr, t, lib)
    f0_x_rr = formula_longitudinal(s_rr, gamma_rr, f_z_rr, t, lib)
    f0_y_lf, mu_y_lf = formula_lateral(alpha_lf, gamma_lf, f_z_lf, t, lib)
    f0_y_rf, mu_y_rf = formula_lateral(alpha_rf, gamma_rf, f_z_rf, t, lib)
    f0_y_lr, mu_y_lr = formula_lateral(alpha_lr, gamma_lr, f_z_lr, t, lib)
    f0_y_rr, mu_y_rr = formula_lateral(alpha_rr, gamma_rr, f_z_rr, t, lib)
    f_x_lf = formula_longitudinal_comb(s_lf, alpha_lf, f0_x_lf, t, lib)
    f_x_rf = formula_longitudinal_comb(s_rf, alpha_rf, f0_x_rf, t, lib)
    f_x_lr = formula_longitudinal_comb(s_lr, alpha_lr, f0_x_lr, t, lib)
    f_x_rr = formula_longitudinal_comb(s_rr, alpha_rr, f0_x_rr, t, lib)
    f_y_lf = formula_lateral_comb(s_lf, alpha_lf, gamma_lf, mu_y_lf, f_z_lf, f0_y_lf, t, lib)
    f_y_rf = formula_lateral_comb(s_rf, alpha_rf, gamma_rf, mu_y_rf, f_z_rf, f0_y_rf, t, lib)
    f_y_lr = formula_lateral_comb(s_lr, alpha_lr, gamma_lr, mu_y_lr, f_z_lr, f0_y_lr, t, lib)
    f_y_rr = formula_lateral_comb(s_rr, alpha_rr, gamma_rr, mu_y_rr, f_z_rr, f0_y_rr, t, lib)

    # compliant joints
    delta_z_f = p.h_s - p.R_w + x[16] - x[11]
    delta_z_r = p.h_s - p.R_w + x[21] - x[11]
    delta_phi_f = x[6] - x[13]
    delta_phi_r = x[6] - x[18]
    dot_delta_phi_f = x[7] - x[14]
    dot_delta_phi_r = x[7] - x[19]
    dot_delta_z_f = x[17] - x[12]
    dot_delta_z_r = x[22] - x[12]
    dot_delta_y_f = x[10] + p.a * x[5] - x[15]
    dot_delta_y_r = x[10] - p.b * x[5] - x[20]
    sin6 = lib.sin(x[6])
    delta_f = delta_z_f * sin6 - x[27] * cos6 - (p.h_raf - p.R_w) * lib.sin(delta_phi_f)
    delta_r = delta_z_r * sin6 - x[28] * cos6 - (p.h_rar - p.R_w) * lib.sin(delta_phi_r)
    dot_delta_f = (
        (delta_z_f * cos6 + x[27] * sin6) * x[7]
        + dot_delta_z_f * sin6
        - dot_delta_y_f * cos6
        - (p.h_raf - p.R_w) * lib.cos(delta_phi_f) * dot_delta_phi_f
    )
    dot_delta_r = (
        (delta_z_r * cos6 + x[28] * sin6) * x[7]
        + dot_delta_z_r * sin6
        - dot_delta_y_r * cos6
        - (p.h_rar - p.R_w) * lib.cos(delta_phi_r) * dot_delta_phi_r
    )
    f_raf = delta_f * p.K_ras + dot_delta_f * p.K_rad
    f_rar = delta_r * p.K_ras + dot_delta_r * p.K_rad

    # suspension forces (bump stops, squat and lift neglected, as in the package)
    static_f = p.m_s * g * p.b / (2 * (p.a + p.b))
    static_r = p.m_s * g * p.a / (2 * (p.a + p.b))
    f_slf = static_f - z_slf * p.K_sf - dz_slf * p.K_sdf + (x[6] - x[13]) * p.K_tsf / p.T_f
    f_srf = static_f - z_srf * p.K_sf - dz_srf * p.K_sdf - (x[6] - x[13]) * p.K_tsf / p.T_f
    f_slr = static_r - z_slr * p.K_sr - dz_slr * p.K_sdr + (x[6] - x[18]) * p.K_tsr / p.T_r
    f_srr = static_r - z_srr * p.K_sr - dz_srr * p.K_sdr - (x[6] - x[18]) * p.K_tsr / p.T_r

    # sprung mass
    cos2, sin2 = lib.cos(x[2]), lib.sin(x[2])
    sum_x = f_x_lr + f_x_rr + (f_x_lf + f_x_rf) * cos2 - (f_y_lf + f_y_rf) * sin2
    sum_n = (
        (f_y_lf + f_y_rf) * p.a * cos2
        + (f_x_lf + f_x_rf) * p.a * sin2
        + (f_y_rf - f_y_lf) * 0.5 * p.T_f * sin2
        + (f_x_lf - f_x_rf) * 0.5 * p.T_f * cos2
        + (f_x_lr - f_x_rr) * 0.5 * p.T_r
        - (f_y_lr + f_y_rr) * p.b
    )
    sum_y_s = (f_raf + f_rar) * cos6 + (f_slf + f_slr + f_srf + f_srr) * sin6
    sum_l = (
        0.5 * f_slf * p.T_f
        + 0.5 * f_slr * p.T_r
        - 0.5 * f_srf * p.T_f
        - 0.5 * f_srr * p.T_r
        - f_raf / cos6 * (p.h_s - x[11] - p.R_w + x[16] - (p.h_raf - p.R_w) * lib.cos(x[13]))
        - f_rar / cos6 * (p.h_s - x[11] - p.R_w + x[21] - (p.h_rar - p.R_w) * lib.cos(x[18]))
    )
    sum_z_s = (f_slf + f_slr + f_srf + f_srr) * cos6 - (f_raf + f_rar) * sin6
    sum_m_s = (
        p.a * (f_slf + f_srf)
        - p.b * (f_slr + f_srr)
        + ((f_x_lf + f_x_rf) * cos2 - (f_y_lf + f_y_rf) * sin2 + f_x_lr + f_x_rr) * (p.h_s - x[11])
    )

    # unsprung masses
    sum_l_uf = (
        0.5 * f_srf * p.T_f
        - 0.5 * f_slf * p.T_f
        - f_raf * (p.h_raf - p.R_w)
        + f_z_lf * (p.R_w * lib.sin(x[13]) + 0.5 * p.T_f * lib.cos(x[13]) - p.K_lt * f_y_lf)
        - f_z_rf * (-p.R_w * lib.sin(x[13]) + 0.5 * p.T_f * lib.cos(x[13]) + p.K_lt * f_y_rf)
        - ((f_y_lf + f_y_rf) * cos2 + (f_x_lf + f_x_rf) * sin2) * (p.R_w - x[16])
    )
    sum_l_ur = (
        0.5 * f_srr * p.T_r
        - 0.5 * f_slr * p.T_r
        - f_rar * (p.h_rar - p.R_w)
        + f_z_lr * (p.R_w * lib.sin(x[18]) + 0.5 * p.T_r * lib.cos(x[18]) - p.K_lt * f_y_lr)
        - f_z_rr * (-p.R_w * lib.sin(x[18]) + 0.5 * p.T_r * lib.cos(x[18]) + p.K_lt * f_y_rr)
        - (f_y_lr + f_y_rr) * (p.R_w - x[21])
    )
    sum_z_uf = f_z_lf + f_z_rf + f_raf * sin6 - (f_slf + f_srf) * cos6
    sum_z_ur = f_z_lr + f_z_rr + f_rar * sin6 - (f_slr + f_srr) * cos6
    sum_y_uf = (
        (f_y_lf + f_y_rf) * cos2 + (f_x_lf + f_x_rf) * sin2 - f_raf * cos6 - (f_slf + f_srf) * sin6
    )
    sum_y_ur = (f_y_lr + f_y_rr) - f_rar * cos6 - (f_slr + f_srr) * sin6

    # the first six rows: dynamic (or, below 0.1 m/s, kinematic single-track at the CoG)
    lwb = p.a + p.b
    beta_ks = lib.atan(lib.tan(x[2]) * p.b / lwb)
    d_beta = (p.b * u0) / (lwb * lib.cos(x[2]) ** 2 * (1 + (lib.tan(x[2]) ** 2 * p.b / lwb) ** 2))
    dd_psi = (
        1
        / lwb
        * (
            u1 * lib.cos(x[6]) * lib.tan(x[2])
            - x[3] * lib.sin(x[6]) * d_beta * lib.tan(x[2])
            + x[3] * lib.cos(x[6]) * u0 / lib.cos(x[2]) ** 2
        )
    )
    kinematic = [
        x[3] * lib.cos(beta_ks + x[4]),
        x[3] * lib.sin(beta_ks + x[4]),
        u0,
        u1,
        x[3] * lib.cos(beta_ks) * lib.tan(x[2]) / lwb,
        dd_psi,
    ]
    dynamic = [
        lib.cos(beta + x[4]) * vel,
        lib.sin(beta + x[4]) * vel,
        u0,
        1 / p.m * sum_x + x[5] * x[10],
        x[5],
        1 / (p.I_z - (p.I_xz_s) ** 2 / p.I_Phi_s) * (sum_n + p.I_xz_s / p.I_Phi_s * sum_l),
    ]
    f = [lib.where(slow, k, d) for k, d in zip(kinematic, dynamic)]

    # sprung mass, then the unsprung masses
    f += [
        x[7],
        1 / (p.I_Phi_s - (p.I_xz_s) ** 2 / p.I_z) * (p.I_xz_s / p.I_z * sum_n + sum_l),
        x[9],
        1 / p.I_y_s * sum_m_s,
        1 / p.m_s * sum_y_s - x[5] * x[3],
        x[12],
        g - 1 / p.m_s * sum_z_s,
        x[14],
        1 / p.I_uf * sum_l_uf,
        1 / p.m_uf * sum_y_uf - x[5] * x[3],
        x[17],
        g - 1 / p.m_uf * sum_z_uf,
        x[19],
        1 / p.I_ur * sum_l_ur,
        1 / p.m_ur * sum_y_ur - x[5] * x[3],
        x[22],
        g - 1 / p.m_ur * sum_z_ur,
    ]

    # wheels: the acceleration input as brake or engine torque
    t_b = lib.where(u1 > 0, 0.0, p.m * p.R_w * u1)
    t_e = lib.where(u1 > 0, p.m * p.R_w * u1, 0.0)
    wheel = [
        1 / p.I_y_w * (-p.R_w * f_x_lf + 0.5 * p.T_sb * t_b + 0.5 * p.T_se * t_e),
        1 / p.I_y_w * (-p.R_w * f_x_rf + 0.5 * p.T_sb * t_b + 0.5 * p.T_se * t_e),
        1 / p.I_y_w * (-p.R_w * f_x_lr + 0.5 * (1 - p.T_sb) * t_b + 0.5 * (1 - p.T_se) * t_e),
        1 / p.I_y_w * (-p.R_w * f_x_rr + 0.5 * (1 - p.T_sb) * t_b + 0.5 * (1 - p.T_se) * t_e),
    ]
    f += [lib.where(x[23 + i] < 0.0, 0.0, w) for i, w in enumerate(wheel)]

    # compliant joints
    f += [dot_delta_y_f, dot_delta_y_r]
    return f


def init_mb_rows(
    sx: Any, sy: Any, delta: Any, vel: Any, yaw: Any, yaw_rate: Any, beta: Any, p: Any
) -> np.ndarray:
    """``vehiclemodels.init_mb`` over a batch: the multi-body initial state for the core states.

    Args:
        sx: global x position (m).
        sy: global y position (m).
        delta: road-wheel steering angle (rad).
        vel: speed (m/s).
        yaw: yaw angle (rad).
        yaw_rate: yaw rate (rad/s).
        beta: side-slip angle (rad).
        p: the package's ``VehicleParameters``.

    Returns:
        The (29, B) initial states, suspension at its static deflection and wheels rolling.
    """
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (sx, sy, delta, vel)))
    sx, sy, delta, vel = arrays
    yaw, yaw_rate, beta = (
        np.broadcast_to(np.asarray(v, float), sx.shape) for v in (yaw, yaw_rate, beta)
    )
    g = GRAVITY
    f0_z_f = p.m_s * g * p.b / (p.a + p.b) + p.m_uf * g
    f0_z_r = p.m_s * g * p.a / (p.a + p.b) + p.m_ur * g
    zero = np.zeros(sx.shape)
    v_x = np.cos(beta) * vel
    v_y = np.sin(beta) * vel
    rows = [sx, sy, delta, v_x, yaw, yaw_rate, zero, zero, zero, zero, v_y, zero, zero]
    rows += [zero, zero, v_y + p.a * yaw_rate, zero + f0_z_f / (2 * p.K_zt), zero]
    rows += [zero, zero, v_y - p.b * yaw_rate, zero + f0_z_r / (2 * p.K_zt), zero]
    rows += [v_x / p.R_w] * 4 + [zero, zero]
    return np.stack(rows)


__all__ = ["N_MB", "WHEEL_SPEEDS", "NUMPY", "CASADI", "mb_rhs", "init_mb_rows"]
