"""mpcil-example-policy: a policy and an algorithm stage from a package that is not mpcil.

- a policy option, ``policy=linear`` (:class:`LinearFeedback`, with a numpy fast path);
- an algorithm option, ``algo=huber`` (one stage, :class:`HuberBC`).

Their YAML ships in ``mpcil_example_policy/conf/{policy,algo}/`` and reaches Hydra's config
search path through the SearchPathPlugin in ``hydra_plugins/mpcil_example_policy/``. See
mpcil's docs/plugins.md.
"""

from mpcil_example_policy.policy import GainsStep, LinearFeedback
from mpcil_example_policy.stage import HuberBC

__all__ = ["GainsStep", "HuberBC", "LinearFeedback"]
