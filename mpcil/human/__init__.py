"""The synthetic human driver (docs/human.md) and its calibration command.

    from mpcil.human import HumanDriver, DriverParams, calibrated_params
    laps = HumanDriver(make_plant("pacejka", Track.paper())).drive(n_laps=10, seed=0)

``python -m mpcil.human.calibrate`` refits the parameters to the paper's human row: its targets,
loss and rest guard are in ``calibration_targets``, its search in ``calibration_search``, the
record it writes and the tables it prints in ``calibration_record``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mpcil.human.driver import HumanDriver, steady_state_gain
    from mpcil.human.params import FREE_PARAMETERS, DriverParams, calibrated_params

_HOMES = {
    "HumanDriver": "mpcil.human.driver",
    "steady_state_gain": "mpcil.human.driver",
    "FREE_PARAMETERS": "mpcil.human.params",
    "DriverParams": "mpcil.human.params",
    "calibrated_params": "mpcil.human.params",
}
"""Where each name lives: imported on first use, so that the parameters (what a demonstration
source checks) do not import the driver's plant and solver stack."""


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FREE_PARAMETERS",
    "DriverParams",
    "HumanDriver",
    "calibrated_params",
    "steady_state_gain",
]
