"""Vehicle constants shared by the MPC model, the plants and the human driver (paper sec. 4.2).

The MPC's nominal car is a C-segment hatchback (the paper's Ford Focus) with linear tyres.
Plants carry their own parameters (see :mod:`mpcil.plants`), so that the model is only an
approximation of the black box, as in the paper.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_P = TypeVar("_P", bound="DataclassInstance")

DT: float = 0.1
"""Sample time of the controllers, of the recorded demonstrations and of RK4 (s)."""

V_X: float = 50.0 / 3.6
"""Constant longitudinal speed, 50 km/h (m/s)."""


def coerce_params(cls: type[_P], value: Any = None, **overrides: float) -> _P:
    """``value`` (an instance, a mapping of some fields, or None) with ``overrides`` applied.

    Values become floats, except ``None`` (an optional field switched off, e.g. a plant's rate
    limit).

    Args:
        cls: the parameter dataclass, e.g. :class:`VehicleParams`.
        value: an instance, a mapping of some of its fields, or None (the defaults).
        **overrides: field values that replace ``value``'s.

    Returns:
        An instance of ``cls`` (``value`` itself when it is one and nothing is overridden).

    Raises:
        ValueError: an unknown field name (the message lists the accepted ones).
    """
    if isinstance(value, cls) and not overrides:
        return value
    base = asdict(value) if isinstance(value, cls) else dict(value or {})
    merged = {**base, **overrides}
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(merged) - set(known))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; accepted: {', '.join(known)}")
    return cls(**{k: None if v is None else float(v) for k, v in merged.items()})


@dataclass(frozen=True)
class VehicleParams:
    """Nominal single-track (bicycle) parameters of the MPC model f."""

    mass: float = 1420.0  # kg
    yaw_inertia: float = 2400.0  # kg m^2
    lf: float = 1.05  # CoG to front axle (m)
    lr: float = 1.58  # CoG to rear axle (m)
    cf: float = 95_000.0  # front axle cornering stiffness (N/rad)
    cr: float = 115_000.0  # rear axle cornering stiffness (N/rad)
    steering_ratio: float = 15.0  # steering-wheel angle / road-wheel angle

    def as_dict(self) -> dict[str, float]:
        """The fields by name.

        Returns:
            ``{name: value}`` (kg, kg m^2, m, N/rad).
        """
        return asdict(self)

    @classmethod
    def coerce(cls, value: Any = None, **overrides: float) -> VehicleParams:
        """An instance from an instance, a mapping of some fields or None, plus ``overrides``.

        Args:
            value: an instance, a mapping of some fields, or None (the defaults).
            **overrides: field values (kg, kg m^2, m, N/rad) that replace ``value``'s.

        Returns:
            The :class:`VehicleParams`.

        Raises:
            ValueError: an unknown field name.
        """
        return coerce_params(cls, value, **overrides)


@dataclass(frozen=True)
class Limits:
    """Physical box limits used by the MPC (paper sec. 4.3: "box-constrained according to
    physical limits"). Road-wheel angles in rad."""

    delta: float = 0.5  # |delta| (rad), about 30 deg at the wheel
    delta_rate: float = (
        0.6  # |delta_dot| (rad/s) at the road wheel, ~520 deg/s at the steering wheel
    )
    beta: float = 0.25  # |beta| (rad)
    yaw_rate: float = 1.0  # |r| (rad/s)
    phi: float = 0.8  # |phi| (rad)

    def as_dict(self) -> dict[str, float]:
        """The limits by name.

        Returns:
            ``{name: value}`` (rad, rad/s).
        """
        return asdict(self)

    @classmethod
    def coerce(cls, value: Any = None, **overrides: float) -> Limits:
        """An instance from an instance, a mapping of some fields or None, plus ``overrides``.

        Args:
            value: an instance, a mapping of some limits, or None (the defaults).
            **overrides: limits (rad, rad/s) that replace ``value``'s.

        Returns:
            The :class:`Limits`.

        Raises:
            ValueError: an unknown limit name.
        """
        return coerce_params(cls, value, **overrides)
