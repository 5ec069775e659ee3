"""A new policy is one module and one YAML: nothing in mpcil changes.

The module is a Policy subclass; the YAML names it in ``_target_`` and lives in a config
directory added with Hydra's ``hydra.searchpath`` (a package would ship a search-path plugin
instead, see plugins/mpcil-kinematic-plant). The row then validates, builds, trains and runs
like mpcil's own.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

MODULE = '''
"""A linear state-feedback steering law u = -k_d d - k_phi phi with learnable gains."""
import torch
from torch import nn

from mpcil.policies import Policy


class LinearFeedback(Policy):
    kind = "linear"
    actions = ("delta",)

    def __init__(self, track, action: str = "delta", k_d: float = 0.05, k_phi: float = 0.5,
                 lr: float = 1e-2) -> None:
        super().__init__(track, action)
        if not lr > 0:
            raise ValueError(f"lr={lr!r} must be > 0")
        self.gains = nn.Parameter(torch.tensor([k_d, k_phi], dtype=torch.float64))
        self.lr = float(lr)

    def forward(self, s):
        self.check_states(s)
        return -(s[:, 3:5] * self.gains.to(s.dtype)).sum(1, keepdim=True)

    def param_groups(self):
        return [{"params": [self.gains], "lr": self.lr}]
'''

YAML = """
# A linear state-feedback steering law (a test's third-party policy).
_target_: my_linear_policy.LinearFeedback
action: ${action.name}
k_d: 0.05      # rad/m, gain on the lateral deviation
k_phi: 0.5     # rad/rad, gain on the heading error
lr: 1.0e-2     # Adam learning rate of the gains
"""


@pytest.fixture()
def extension(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "my_linear_policy.py").write_text(textwrap.dedent(MODULE))
    conf = tmp_path / "conf" / "policy"
    conf.mkdir(parents=True)
    (conf / "linear.yaml").write_text(textwrap.dedent(YAML))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_linear_policy", None)


def test_a_policy_in_one_module_and_one_yaml_validates_builds_and_trains(extension: Path) -> None:
    from mpcil.config.build import build_row
    from mpcil.config.check import ConfigError
    from mpcil.config.preflight import check_command_line, compose
    from mpcil.experiment.pipeline import run_row

    search = f"hydra.searchpath=[file://{extension / 'conf'}]"
    base = [
        search,
        "policy=linear",
        "algo=bc",
        "action=delta",
        "plant=bicycle",
        "budget=smoke",
        "demos.n_laps=2",
        "progress=false",
    ]
    assert check_command_line(base) == 1
    with pytest.raises(ConfigError, match="policy.k_i: unknown key .*accepted: action, k_d"):
        check_command_line([*base, "+policy.k_i=1"])
    with pytest.raises(ConfigError, match="policy=linear supports action delta"):
        check_command_line([*base[:3], "action=delta_rate", *base[4:]])
    row = build_row(compose([*base, "policy.k_d=0.1"]))
    assert row.params["policy"] == "linear" and row.params["policy.k_d"] == 0.1
    result = run_row(row)
    assert result.policy.kind == "linear" and result.training["stages"][0]["name"] == "bc"
    assert result.policy.gains.detach().tolist() != [0.1, 0.5]  # BC moved the gains
    assert 0 <= result.metrics["cl_likelihood"] < 10 and result.metrics["off_road"] >= 0
