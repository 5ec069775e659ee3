"""Parameters of the synthetic human driver, their literature ranges, and the calibrated set.

``DriverParams()`` holds literature nominal values; :func:`calibrated_params` loads the set
fitted by ``python -m mpcil.human.calibrate`` (``mpcil/resources/human_params.json``), which is
what the driver uses by default. See docs/human.md for the model and the sources.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpcil.human.free import OFFSET_MEAN, OFFSET_STD, WANDER_STD, FreeParameter
from mpcil.human.param_set import ParamSet

PARAMS_FILE = "human_params.json"
DEFAULT_PLANT = "pacejka"


@dataclass(frozen=True)
class DriverParams(ParamSet):
    """All parameters of :class:`mpcil.human.driver.HumanDriver` (SI units, road-wheel rad)."""

    LABEL = "driver"

    # -- anticipatory steering (Donges 1978; far point, Salvucci & Gray 2004)
    far_time: float = 1.2  # s, preview window of the path curvature steered open loop
    # -- timing (perception-action delay; neuromuscular lag)
    delay: float = 0.2  # s, 0.15-0.25
    tau_nm: float = 0.1  # s, first-order neuromuscular lag
    # -- intermittent control (Markkula et al. 2018)
    acc_gain: float = 8.0  # 1/(m s): evidence accumulation rate per m of predicted lateral error
    acc_noise: float = 0.3  # 1/sqrt(s): accumulator noise; the decision threshold is 1
    acc_leak: float = 1.0  # 1/s: accumulator leak (errors below leak/gain are tolerated)
    refractory: float = 0.5  # s, accumulator held at 0 after a decision
    anticipation: float = 1.2  # s, prediction horizon beyond the delay (internal model of the car)
    correction_gain: float = 0.7  # share of the predicted error a correction removes
    pulse_duration: float = 1.2  # s, heading pulse (raised cosine of the wheel angle)
    lateral_pulse: float = 2.0  # s, lateral pulse (zero-area wheel-angle doublet)
    motor_noise: float = 0.2  # relative std of a pulse's amplitude (signal-dependent noise)
    # -- preferred lateral position
    offset_mean: float = -0.66  # m, preferred offset (negative = right of the centreline)
    offset_std: float = 0.18  # m, spread of the per-lap preferred offset
    cut_gain: float = 1.0  # m per m/s^2 of curve lateral acceleration v^2 kappa: curve cutting
    cut_preview: float = 2.0  # s, curvature window ahead over which cutting is planned
    wander_std: float = 0.15  # m, stationary std of the slow drift of the preferred position
    wander_tau: float = 8.0  # s, time constant of that drift (Ornstein-Uhlenbeck)
    edge_margin: float = 0.4  # m, the preferred position stays this far inside the lane line

    def validate(self) -> "DriverParams":
        """Raise ``ValueError`` if a parameter is outside its physically meaningful range.

        Returns:
            These parameters, unchanged, so that a call can be chained.

        Raises:
            ValueError: a parameter that must be positive is not, or another is out of range
                (the line names it and the range accepted).
        """
        self.check_ranges(
            positive=(
                "far_time",
                "tau_nm",
                "acc_gain",
                "pulse_duration",
                "lateral_pulse",
                "wander_tau",
                "cut_preview",
                "correction_gain",
            ),
            non_negative=(
                "acc_noise",
                "acc_leak",
                "refractory",
                "anticipation",
                "motor_noise",
                "offset_std",
                "wander_std",
                "delay",
                "cut_gain",
                "edge_margin",
            ),
        )
        if self.correction_gain > 1.0:
            raise ValueError(
                f"correction_gain must be in (0, 1] (a correction removes at most "
                f"the predicted error), got {self.correction_gain}"
            )
        return self


FREE_PARAMETERS: tuple[FreeParameter, ...] = (
    OFFSET_MEAN,
    OFFSET_STD,
    FreeParameter(
        "cut_gain",
        0.0,
        2.5,
        False,
        "curve cutting towards the inside (Spacek 2005), up to ~1 m on tight curves",
    ),
    WANDER_STD,
    FreeParameter(
        "far_time",
        0.5,
        2.5,
        False,
        "anticipatory preview of the path curvature: far point / tangent point "
        "1-4 s ahead (Land & Lee 1994; Salvucci & Gray 2004; Donges 1978)",
    ),
    FreeParameter(
        "anticipation",
        0.3,
        2.0,
        False,
        "prediction horizon beyond the delay: drivers anticipate ~0.5-2 s with an "
        "internal model of the car (Markkula et al. 2018, prediction primitives)",
    ),
    FreeParameter(
        "acc_gain",
        1.0,
        50.0,
        True,
        "evidence accumulation rate (Markkula et al. 2018, fitted per driver)",
    ),
    FreeParameter(
        "acc_noise", 0.0, 1.0, False, "accumulator noise (Markkula et al. 2018, fitted per driver)"
    ),
    FreeParameter(
        "acc_leak",
        0.0,
        3.0,
        False,
        "leaky evidence accumulation (Usher & McClelland 2001): small errors are "
        "tolerated (satisficing, Boer 1999)",
    ),
    FreeParameter(
        "refractory",
        0.2,
        1.0,
        False,
        "psychological refractory period between corrections, 0.2-1 s "
        "(Welford 1952; intermittent control, Gawthrop et al. 2011)",
    ),
    FreeParameter(
        "correction_gain",
        0.5,
        1.0,
        False,
        "share of the predicted error a correction removes (Markkula et al. 2018: "
        "adjustment amplitudes proportional to the predicted error)",
    ),
    FreeParameter(
        "motor_noise", 0.0, 0.5, False, "signal-dependent motor noise (Harris & Wolpert 1998)"
    ),
    FreeParameter(
        "pulse_duration",
        0.5,
        2.0,
        False,
        "heading pulse: two bell-shaped steering-rate lobes of 0.25-1.0 s each "
        "(Benderius & Markkula 2014; Markkula et al. 2018 ~0.4 s)",
    ),
    FreeParameter(
        "lateral_pulse",
        1.0,
        3.0,
        False,
        "lateral pulse (wheel-angle doublet, the pulse control model's sine "
        "component; Zhang et al. 2018), lobes 0.5-1.5 s",
    ),
)


def free_parameter(name: str) -> FreeParameter:
    """The calibration's free parameter ``name``, with its bounds.

    Args:
        name: a :class:`DriverParams` field among :data:`FREE_PARAMETERS`.

    Returns:
        That free parameter.

    Raises:
        ValueError: ``name`` is not a free parameter (the line lists them).
    """
    for p in FREE_PARAMETERS:
        if p.name == name:
            return p
    raise ValueError(
        f"{name!r} is not a free parameter; accepted: {[p.name for p in FREE_PARAMETERS]}"
    )


def params_path() -> Path:
    """Location of the shipped calibration file (package data).

    Returns:
        The path of :data:`PARAMS_FILE` under ``mpcil/resources`` (it may not exist).
    """
    return Path(__file__).resolve().parent.parent / "resources" / PARAMS_FILE


def load_calibration(path: str | Path | None = None) -> dict[str, Any]:
    """The calibration record ``{"calibrations": {plant: {...}}}``; empty if the file is absent.

    Args:
        path: a calibration JSON file (default: the shipped one, :func:`params_path`).

    Returns:
        The parsed record; ``{"calibrations": {}}`` when the file does not exist.

    Raises:
        ValueError: the file has no ``calibrations`` mapping.
    """
    path = Path(path) if path is not None else params_path()
    if not path.exists():
        return {"calibrations": {}}
    with open(path, encoding="utf-8") as fh:
        data = json.load(fh)
    if "calibrations" not in data or not isinstance(data["calibrations"], dict):
        raise ValueError(f"{path}: not a human calibration file (no 'calibrations' mapping)")
    return data


def differing_plant_fields(
    calibrated_on: Mapping[str, Any], plant_config: Mapping[str, Any]
) -> list[str]:
    """``"field: A (calibration) vs B (plant)"`` for each field of the two plant descriptions
    (``Plant.describe()``) that differs; a field one of them lacks counts as differing.

    Args:
        calibrated_on: the plant description stored with a calibration entry.
        plant_config: the description of the plant the driver is about to drive.

    Returns:
        One line per differing field, sorted by name (numbers equal to 1e-12 relative are the
        same); empty when the two descriptions agree.
    """
    out = []
    for name in sorted(set(calibrated_on) | set(plant_config), key=str):
        a, b = calibrated_on.get(name, "absent"), plant_config.get(name, "absent")
        same = a == b or (
            isinstance(a, (int, float))
            and isinstance(b, (int, float))
            and math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
        )
        if not same:
            out.append(f"{name}: {a} (calibration) vs {b} (plant)")
    return out


def entry_family(record: Mapping[str, Any]) -> str:
    """The driver family a calibration entry was made for (entries without one: ``donges``).

    Args:
        record: one entry of the ``calibrations`` mapping.

    Returns:
        The family name (:mod:`mpcil.human.families`).
    """
    return str(record.get("family", "donges"))


def calibration_key(
    plant: str = DEFAULT_PLANT,
    plant_config: Mapping[str, Any] | None = None,
    entry: str | None = None,
    path: str | Path | None = None,
    family: str = "donges",
) -> str | None:
    """The key of the calibration entry a driver on ``plant`` uses (None: there is none).

    ``entry`` names one explicitly (an unknown key, or one of another driver family, is an
    error listing the shipped ones of ``family``). Otherwise, among the entries of ``family``
    and with ``plant_config`` (the plant's ``describe()``), the first entry made on this plant
    with exactly these parameters (the plant's own key first, then the others, e.g.
    ``pacejka@rate-limited``); else the plant's own key; else the default plant's.

    Args:
        plant: the plant name (``mpcil.plants``).
        plant_config: the plant's ``describe()``, to prefer an entry made on exactly it.
        entry: an entry key chosen by the user (config ``demos.calibration``), or None.
        path: the calibration file (default: the shipped one).
        family: the driver family whose entries are considered.

    Returns:
        The entry key, or None when neither this plant nor the default plant has one.

    Raises:
        ValueError: ``entry`` is not an entry of ``family`` (the line lists those shipped).
    """
    cal = {
        k: v for k, v in load_calibration(path)["calibrations"].items() if entry_family(v) == family
    }
    if entry is not None:
        if entry not in cal:
            raise ValueError(
                f"demos.calibration={entry!r}: no such human calibration of the {family} "
                f"driver; accepted: null (the one made on this plant) or one of {sorted(cal)}"
            )
        return entry
    own = plant if family == "donges" else f"{plant}@{family}"
    same_plant = sorted(
        (k for k, v in cal.items() if v.get("plant", k) == plant), key=lambda k: (k != own, k)
    )
    if plant_config is not None:
        for k in same_plant:
            stored = cal[k].get("plant_config")
            if stored is not None and not differing_plant_fields(stored, plant_config):
                return k
    if same_plant:
        return same_plant[0]
    if plant == DEFAULT_PLANT or not any(
        v.get("plant", k) == DEFAULT_PLANT for k, v in cal.items()
    ):
        return None
    # another plant borrows the calibration of the default plant as it is configured by default
    return calibration_key(DEFAULT_PLANT, default_plant_config(), path=path, family=family)


def default_plant_config() -> dict[str, Any]:
    """``describe()`` of the default plant with its default parameters.

    Returns:
        The plant description a calibration borrowed from the default plant is matched against.
    """
    from mpcil.core.track import Track
    from mpcil.plants import make_plant

    return make_plant(DEFAULT_PLANT, Track.from_curves([], [10.0], name="probe")).describe()


def calibrated_params(
    plant: str = DEFAULT_PLANT,
    path: str | Path | None = None,
    plant_config: Mapping[str, Any] | None = None,
    entry: str | None = None,
    family: str = "donges",
) -> Any:
    """The driver parameters calibrated on ``plant`` (entry chosen by :func:`calibration_key`).

    Warns (one line, without failing) when the entry was made on another plant, or, given
    ``plant_config`` (the plant's ``describe()``), on plant parameters that differ (naming
    the differing fields); the literature nominal values (with a warning) if nothing was
    calibrated. ``family`` is the driver family (:mod:`mpcil.human.families`): ``donges``
    returns :class:`DriverParams`, ``two_point`` ``TwoPointParams``.

    Args:
        plant: the plant name.
        path: the calibration file (default: the shipped one).
        plant_config: the plant's ``describe()``, to pick and check the entry.
        entry: an entry key chosen by the user, or None (see :func:`calibration_key`).
        family: ``donges`` or ``two_point``.

    Returns:
        The family's validated parameters from the chosen entry, or its nominal values.

    Raises:
        ValueError: an unknown family, an unknown ``entry``, or a bad calibration file.
    """
    from mpcil.human.two_point_params import TwoPointParams

    classes: dict[str, type] = {"donges": DriverParams, "two_point": TwoPointParams}
    if family not in classes:
        raise ValueError(f"unknown driver family {family!r}; accepted: {', '.join(classes)}")
    cls: Any = classes[family]
    key = calibration_key(plant, plant_config, entry, path, family)
    if key is None:
        which = "" if family == "donges" else f" of the {family} driver"
        warnings.warn(
            f"no human calibration{which} found; using literature nominal driver parameters",
            stacklevel=2,
        )
        return cls()
    record = load_calibration(path)["calibrations"][key]
    made_on = record.get("plant", key)
    if made_on != plant:
        warnings.warn(
            f"no human calibration for plant {plant!r}; using the {key!r} "
            f"calibration (run python -m mpcil.human.calibrate --plant {plant}"
            + ("" if family == "donges" else f" --driver {family}")
            + ")",
            stacklevel=2,
        )
    elif plant_config is not None and "plant_config" in record:
        diff = differing_plant_fields(record["plant_config"], plant_config)
        if diff:
            warnings.warn(
                f"human calibration {key!r} was made on other {plant} parameters "
                f"({'; '.join(diff)}); using it anyway (calibrate this plant: python -m "
                f"mpcil.human.calibrate --plant {plant} --plant-param KEY=VALUE, docs/human.md)",
                PlantMismatchWarning,
                stacklevel=2,
            )
    return cls.from_dict(record["params"]).validate()


class PlantMismatchWarning(UserWarning):
    """A human calibration is used on a plant whose parameters differ from the calibration's."""
