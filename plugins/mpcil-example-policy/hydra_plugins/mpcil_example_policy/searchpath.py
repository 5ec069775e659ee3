"""Hydra SearchPathPlugin of mpcil-example-policy: puts the package's configs on the search path.

Appending ``pkg://mpcil_example_policy.conf`` makes ``conf/policy/linear.yaml`` the option
``policy=linear`` and ``conf/algo/huber.yaml`` the option ``algo=huber`` of mpcil's app (one
plugin serves every group under ``conf/``). Light on purpose (no mpcil or torch import): Hydra
imports this module for every Hydra app in the environment.
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

PROVIDER = "mpcil-example-policy"
CONF = "pkg://mpcil_example_policy.conf"


class MpcilExamplePolicySearchPathPlugin(SearchPathPlugin):
    """Appends ``pkg://mpcil_example_policy.conf`` to the config search path."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider=PROVIDER, path=CONF)
