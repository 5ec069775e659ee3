"""The driver families: model structures of the synthetic human (``demos.driver``; docs/human.md).

``donges`` (the default) is the two-level Donges driver of :mod:`mpcil.human.driver`;
``two_point`` is the two-point visual control driver of :mod:`mpcil.human.two_point`
(Salvucci & Gray 2004). Each family has its own parameters, calibrated parameters (entries of
``mpcil/resources/human_params.json`` tagged with the family) and calibration stages; the
demonstrations of every family have the same channels.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from mpcil.human import params as _donges
from mpcil.human import two_point_params as _two_point
from mpcil.human.free import FreeParameter

DEFAULT_FAMILY = "donges"


@dataclass(frozen=True)
class Family:
    """A driver family: its name, parameter class, calibrated parameters and driver class.

    ``steering``/``position`` are the free parameters of the calibration's steering stage
    (fitted to SRR and jerk) and position stage (d and the CL likelihood); ``entry_suffix``
    makes the default key of its calibration entries (``pacejka`` + suffix).
    """

    name: str
    params: type[Any]
    free: tuple[FreeParameter, ...]
    steering: tuple[str, ...]
    position: tuple[str, ...]
    driver_path: str
    entry_suffix: str
    summary: str

    def driver_class(self) -> type:
        """The driver class (imported on first use: it pulls in the plant stack).

        Returns:
            The class named by ``driver_path``, e.g. :class:`mpcil.human.driver.HumanDriver`.
        """
        module, _, name = self.driver_path.rpartition(".")
        return getattr(importlib.import_module(module), name)

    def driver(self, plant: Any, params: Any = None, **kwargs: Any) -> Any:
        """A driver of this family on ``plant`` with ``params`` (None: calibrated on it).

        Args:
            plant: the vehicle model the driver steers (``mpcil.plants``).
            params: this family's parameters, or None for those calibrated on ``plant``.
            **kwargs: passed on to the driver class (e.g. its random seed).

        Returns:
            The driver, ready to drive laps.
        """
        return self.driver_class()(plant, params, **kwargs)

    def entry_key(self, plant: str) -> str:
        """The default calibration entry key of this family on ``plant``.

        Args:
            plant: a plant name, e.g. ``pacejka``.

        Returns:
            The plant name plus this family's ``entry_suffix`` (``pacejka@two_point``).
        """
        return f"{plant}{self.entry_suffix}"


FAMILIES: dict[str, Family] = {
    "donges": Family(
        "donges",
        _donges.DriverParams,
        _donges.FREE_PARAMETERS,
        (
            "far_time",
            "anticipation",
            "acc_gain",
            "acc_noise",
            "acc_leak",
            "refractory",
            "correction_gain",
            "motor_noise",
            "pulse_duration",
            "lateral_pulse",
        ),
        ("offset_mean", "offset_std", "cut_gain", "wander_std"),
        "mpcil.human.driver.HumanDriver",
        "",
        "two-level Donges driver: anticipatory steering plus accumulator-triggered pulse "
        "corrections",
    ),
    "two_point": Family(
        "two_point",
        _two_point.TwoPointParams,
        _two_point.FREE_PARAMETERS,
        _two_point.STEERING,
        _two_point.POSITION,
        "mpcil.human.two_point.TwoPointDriver",
        "@two_point",
        "two-point visual control (Salvucci & Gray 2004) with intermittent updates",
    ),
}
"""The driver families by name (``demos.driver=<name>``)."""


def family(name: Any) -> Family:
    """The family called ``name``; anything else is one line naming the accepted names.

    Args:
        name: a family name (``demos.driver=<name>``).

    Returns:
        The family.
    """
    if isinstance(name, str) and name in FAMILIES:
        return FAMILIES[name]
    raise ValueError(
        f"demos.driver={name!r}: unknown driver family; accepted: {', '.join(FAMILIES)} "
        "(or a mapping of the donges driver's parameters)"
    )


def family_of(params: Any) -> Family:
    """The family whose parameter class ``params`` is an instance of.

    Args:
        params: a driver's parameters (:class:`~mpcil.human.params.DriverParams` or
            ``TwoPointParams``).

    Returns:
        The family those parameters belong to.

    Raises:
        ValueError: ``params`` is no family's parameter class (the line lists the accepted).
    """
    for fam in FAMILIES.values():
        if isinstance(params, fam.params):
            return fam
    raise ValueError(
        f"{type(params).__name__} are not the parameters of a driver family; accepted: "
        + ", ".join(f.params.__name__ for f in FAMILIES.values())
    )
