"""Differentiable MPC layers (paper sec. 3.2 and 4.3)."""

from mpcil.mpc.backend import Backend, SolveStatus
from mpcil.mpc.layer import BACKENDS, MPCLayer, make_backend
from mpcil.mpc.problem import COSTS, THETA_NAMES, MPCProblem, horizon_for

__all__ = [
    "BACKENDS",
    "COSTS",
    "THETA_NAMES",
    "Backend",
    "MPCLayer",
    "MPCProblem",
    "SolveStatus",
    "horizon_for",
    "make_backend",
]
