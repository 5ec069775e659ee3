"""Policies (group ``policy``): ``nn``, ``mpc``, ``nnmpc`` and the ``human`` replay.

The classes are plain constructors; the app builds them from their config nodes
(``conf/policy/<option>.yaml``), and so does the Python convenience
:func:`mpcil.config.factories.make_policy`, so that a policy has one table of defaults: its YAML.
"""

from __future__ import annotations

from mpcil.policies.base import PROBLEM_KEYS, Policy
from mpcil.policies.fast_step import NumpyStep
from mpcil.policies.human import HumanPolicy
from mpcil.policies.mpc import MPCPolicy
from mpcil.policies.nn import NNPolicy
from mpcil.policies.nnmpc import NNMPCPolicy

__all__ = [
    "PROBLEM_KEYS",
    "HumanPolicy",
    "MPCPolicy",
    "NNMPCPolicy",
    "NNPolicy",
    "NumpyStep",
    "Policy",
]
