"""Training algorithms (group ``algo``): ``bc``, ``sl``, ``sc`` and the staged combinations
``sl_bc``, ``bc_sc``, ``sl_sc`` (paper sec. 3.4 and 4.5), and ``dagger`` (beyond the paper)."""

from mpcil.algos.bc import BehaviouralCloning, ol_predictions
from mpcil.algos.dagger import DAgger
from mpcil.algos.sc import StateCloning
from mpcil.algos.sl import SupervisedLearning
from mpcil.algos.stages import ALGOS, Budget, Stage, fit, make_datamodule, make_stages

__all__ = [
    "ALGOS",
    "BehaviouralCloning",
    "Budget",
    "DAgger",
    "Stage",
    "StateCloning",
    "SupervisedLearning",
    "fit",
    "make_datamodule",
    "make_stages",
    "ol_predictions",
]
