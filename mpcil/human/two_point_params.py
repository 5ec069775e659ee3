"""Parameters of the two-point visual control driver, their literature ranges (docs/human.md).

``TwoPointParams()`` holds the nominal values the calibration starts from;
``calibrated_params(plant, family="two_point")`` (:mod:`mpcil.human.params`) loads the set
fitted by ``python -m mpcil.human.calibrate --driver two_point``, what the driver uses by
default. The model: :mod:`mpcil.human.two_point`.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpcil.human.free import OFFSET_MEAN, OFFSET_STD, WANDER_STD, FreeParameter
from mpcil.human.param_set import ParamSet


@dataclass(frozen=True)
class TwoPointParams(ParamSet):
    """All parameters of :class:`mpcil.human.two_point.TwoPointDriver` (SI units, road-wheel rad).

    Gains are in road-wheel radians per radian of visual angle (``k_far``, ``k_near``) and per
    radian-second (``k_int``, 1/s).
    """

    LABEL = "two_point driver"

    # -- two-point steering (Salvucci & Gray 2004)
    k_far: float = 0.12  # rad/rad: steering per change of the far point's visual angle
    k_near: float = 0.72  # rad/rad: steering per change of the near point's visual angle
    k_int: float = 0.042  # 1/s: steering rate per rad of the near point's visual angle
    far_time: float = 2.2  # s, time headway of the far point (at the preferred position)
    near_distance: float = 23.0  # m, distance of the near point ahead
    # -- intermittent control updates (held between them)
    update_interval: float = 0.1  # s, mean time between control updates
    update_cv: float = 0.5  # coefficient of variation of the interval (gamma distributed)
    # -- motor noise
    motor_noise: float = 0.3  # relative std of an update's steering change (signal-dependent)
    steer_noise: float = 0.0015  # rad, std of the error of the held steering (per update)
    # -- timing
    delay: float = 0.1  # s, perception-action delay
    tau_nm: float = 0.1  # s, first-order neuromuscular lag
    # -- preferred lateral position (the near and far points lie on it)
    offset_mean: float = -0.64  # m, preferred offset (negative = right of the centreline)
    offset_std: float = 0.15  # m, spread of the per-lap preferred offset
    wander_std: float = 0.12  # m, stationary std of the slow drift of the preferred position
    wander_tau: float = 8.0  # s, time constant of that drift (Ornstein-Uhlenbeck)
    edge_margin: float = 0.4  # m, the preferred position stays this far inside the lane line

    def validate(self) -> "TwoPointParams":
        """Raise ``ValueError`` (one line) if a parameter is outside its meaningful range.

        Returns:
            These parameters, unchanged, so that a call can be chained.

        Raises:
            ValueError: a gain, time or distance that must be positive is not, or another
                parameter is out of its range (the line names it and the value).
        """
        self.check_ranges(
            positive=(
                "k_far",
                "k_near",
                "far_time",
                "near_distance",
                "update_interval",
                "tau_nm",
                "wander_tau",
            ),
            non_negative=(
                "k_int",
                "update_cv",
                "motor_noise",
                "steer_noise",
                "delay",
                "offset_std",
                "wander_std",
                "edge_margin",
            ),
        )
        if self.update_cv > 2.0:
            raise ValueError(
                f"two_point driver parameter update_cv must be in [0, 2], got {self.update_cv}"
            )
        return self


FREE_PARAMETERS: tuple[FreeParameter, ...] = (
    OFFSET_MEAN,
    OFFSET_STD,
    WANDER_STD,
    FreeParameter(
        "k_far",
        0.02,
        1.0,
        True,
        "far-point gain (Salvucci & Gray 2004 fit k_far > k_near, in their simulator's units)",
    ),
    FreeParameter(
        "k_near",
        0.05,
        2.0,
        True,
        "near-point gain (Salvucci & Gray 2004)",
    ),
    FreeParameter(
        "k_int",
        0.02,
        3.0,
        True,
        "near-point integral gain: steering rate per rad of near angle (Salvucci & Gray 2004)",
    ),
    FreeParameter(
        "far_time",
        1.0,
        4.0,
        False,
        "far point / tangent point 1-4 s ahead (Land & Lee 1994; Salvucci & Gray 2004)",
    ),
    FreeParameter(
        "near_distance",
        5.0,
        25.0,
        False,
        "near point 0.4-1.8 s ahead at 50 km/h (near region: Land & Horwood 1995; Salvucci & "
        "Gray 2004)",
    ),
    FreeParameter(
        "update_interval",
        0.05,
        1.0,
        False,
        "intermittent control: from the ACT-R driver's 50 ms cycle (Salvucci 2006) to ~1 s "
        "between corrections (Gawthrop et al. 2011; Loram et al. 2011)",
    ),
    FreeParameter(
        "delay",
        0.1,
        0.3,
        False,
        "perception-action delay of steering, 0.1-0.3 s (review: Nash, Cole & Bigler 2016)",
    ),
    FreeParameter(
        "motor_noise", 0.0, 0.8, False, "signal-dependent motor noise (Harris & Wolpert 1998)"
    ),
    FreeParameter(
        "steer_noise",
        0.0,
        0.01,
        False,
        "positional motor noise of the held wheel (rad road wheel; 0.01 rad = 9 deg at the "
        "steering wheel; van Beers et al. 2004)",
    ),
)
"""The calibrated parameters of the two-point driver; ``tau_nm``, ``update_cv``, ``wander_tau``
and ``edge_margin`` stay at their literature values."""

STEERING = (
    "k_far",
    "k_near",
    "k_int",
    "far_time",
    "near_distance",
    "update_interval",
    "delay",
    "motor_noise",
    "steer_noise",
)
"""The steering parameters (fitted to SRR and jerk in the calibration's steering stage)."""

POSITION = ("offset_mean", "offset_std", "wander_std")
"""The lateral-position parameters (fitted to d and the CL likelihood)."""
