"""mpcil-kinematic-plant: an example third-party package that extends mpcil without touching it.

- a plant group option, ``plant=kinematic`` (:class:`KinematicPlant`), whose YAML ships in
  ``mpcil_kinematic_plant/conf/plant/kinematic.yaml`` and reaches Hydra's config search path
  through the SearchPathPlugin in ``hydra_plugins/mpcil_kinematic_plant/searchpath.py``;
- a metric, ``peak_lateral_acceleration``, registered through the ``mpcil.metrics`` entry point.

See mpcil's docs/plugins.md.
"""

from mpcil_kinematic_plant.metric import peak_lateral_acceleration
from mpcil_kinematic_plant.plant import INTERNAL_STATES, KinematicPlant

__all__ = ["INTERNAL_STATES", "KinematicPlant", "peak_lateral_acceleration"]
