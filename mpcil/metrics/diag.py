"""The ``diag/`` metrics: diagnostics that explain Table 1's numbers (docs/metrics.md).

Importing this module registers them, after the built-ins, in this order: the setpoint network
(:mod:`mpcil.metrics.diag_sl`), the MPC (:mod:`mpcil.metrics.diag_mpc`) and the closed loop
against the human (:mod:`mpcil.metrics.diag_cl`). Every run logs all of them; NaN means "does
not apply to this row" (each module says when).
"""

from __future__ import annotations

# the import order is the registration order, hence the order of the listing
# isort: off
from mpcil.metrics import diag_sl
from mpcil.metrics import diag_mpc
from mpcil.metrics import diag_cl

# isort: on

__all__ = ["diag_sl", "diag_mpc", "diag_cl"]
