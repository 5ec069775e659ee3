"""The synthetic human driver (docs/human.md) and its calibration command.

    from mpcil.human import HumanDriver, DriverParams, calibrated_params
    laps = HumanDriver(make_plant("pacejka", Track.paper())).drive(n_laps=10, seed=0)

``python -m mpcil.human.calibrate`` refits the parameters to the paper's human row.
"""

from mpcil.human.driver import HumanDriver, steady_state_gain
from mpcil.human.params import FREE_PARAMETERS, DriverParams, calibrated_params

__all__ = [
    "FREE_PARAMETERS",
    "DriverParams",
    "HumanDriver",
    "calibrated_params",
    "steady_state_gain",
]
