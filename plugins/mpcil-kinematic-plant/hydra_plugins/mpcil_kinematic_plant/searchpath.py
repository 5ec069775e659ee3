"""Hydra SearchPathPlugin of mpcil-kinematic-plant: puts the package's configs on the search path.

Hydra discovers it because it lives in the ``hydra_plugins`` namespace package (Hydra docs,
"Config Search Path Plugin"). Appending ``pkg://mpcil_kinematic_plant.conf`` makes every YAML
under ``mpcil_kinematic_plant/conf/<group>/`` an option of that group, so
``conf/plant/kinematic.yaml`` becomes ``plant=kinematic`` of mpcil's app. Appended (not
prepended): mpcil's own options keep their names and precedence. Deliberately light (no mpcil
or torch import): Hydra imports this module for every Hydra app in the environment.
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

PROVIDER = "mpcil-kinematic-plant"
CONF = "pkg://mpcil_kinematic_plant.conf"


class MpcilKinematicPlantSearchPathPlugin(SearchPathPlugin):
    """Appends ``pkg://mpcil_kinematic_plant.conf`` to the config search path."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider=PROVIDER, path=CONF)
