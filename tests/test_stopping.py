"""The validation-based stopping rule (budget.stop_*) and the learning-curve figure.

A constructed problem with a known answer: an NN policy on random states whose training loss
moves its weights, and whose validation loss is a scripted sequence, so the epoch the rule
stops at, and the epoch whose weights it keeps, are known in advance.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from mpcil.algos import Budget, Stage, fit, make_stages
from mpcil.algos.datamodule import DemoDataModule, _DictDataset
from mpcil.config.build import lap_seconds, value_rules
from mpcil.config.check import check_values
from mpcil.config.factories import make_policy
from mpcil.core.track import Track
from mpcil.tracking import config_hash


class Scripted:
    """BC-shaped objective: the training loss moves the weights, the validation loss is read
    from ``val`` (one value per epoch) and the weights are remembered at each validation."""

    name = "bc"
    data = "ol"

    def __init__(self, val: list[float]) -> None:
        self.val = list(val)
        self.seen: list[torch.Tensor] = []

    def loss(self, policy: Any, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        s = batch["states"]
        u = policy(s.reshape(-1, s.shape[-1]))
        if policy.training:
            return (u**2).mean() + 1.0
        self.seen.append(torch.cat([p.detach().reshape(-1) for p in policy.parameters()]))
        return 0.0 * u.sum() + self.val[len(self.seen) - 1]


class TinyData:
    """What :func:`mpcil.algos.fit` needs of a data module: 8 random OL windows, one batch."""

    action, horizon = "delta", 0

    def __init__(self) -> None:
        g = torch.Generator().manual_seed(0)
        self.tensors = {
            "states": 0.1 * torch.randn(8, 4, 5, generator=g, dtype=torch.float64),
            "actions": torch.zeros(8, 4, 1, dtype=torch.float64),
        }

    def loader(self, kind: str, split: str) -> DataLoader:
        return DataLoader(_DictDataset(self.tensors), batch_size=8, shuffle=False)


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def _fit(track: Track, val: list[float], **stage: Any) -> tuple[dict[str, Any], Scripted, Any]:
    policy = make_policy("nn", track, lr=1e-2, seed=0)
    objective = Scripted(val)
    stages = [Stage("bc", len(val), objective=objective, **stage)]
    out = fit(policy, stages, TinyData(), progress=False)
    return out, objective, policy


def _weights(policy: Any) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in policy.parameters()])


def test_the_rule_stops_after_patience_epochs_and_keeps_the_best(track: Track) -> None:
    # best at epoch 3 (1-based), then two epochs without a lower loss: stops after epoch 5
    out, objective, policy = _fit(
        track, [5.0, 4.0, 3.0, 3.5, 3.2, 1.0, 1.0, 1.0], patience=2, restore_best=True
    )
    (summary,) = out["stages"]
    assert summary["epochs"] == 5 and summary["stopped_early"] is True
    assert len(out["history"]["bc/val_loss"]) == 5
    assert summary["best_epoch"] == 2 and summary["best_val_loss"] == 3.0  # 0-based index
    assert out["metrics"] == {"train/bc/epochs": 5.0}
    assert torch.equal(_weights(policy), objective.seen[2])  # the weights after epoch 3
    assert not torch.equal(objective.seen[2], objective.seen[4])  # which training had moved


def test_the_minimum_change_is_relative_to_the_best(track: Track) -> None:
    val = [5.0, 4.0, 3.0, 2.9, 2.88, 1.0]  # 2.9 and 2.88 are less than 5 % below 3.0
    out, _, _ = _fit(track, val, patience=2, min_change=0.0)
    assert out["stages"][0]["epochs"] == 6 and not out["stages"][0]["stopped_early"]
    out, _, _ = _fit(track, val, patience=2, min_change=0.05)
    assert out["stages"][0]["epochs"] == 5 and out["stages"][0]["stopped_early"]


def test_the_rule_is_off_by_default(track: Track) -> None:
    budget = Budget.paper()
    assert (budget.stop_patience, budget.stop_min_change, budget.val_share) == (None, 0.0, None)
    stages = make_stages("sl_sc", budget)
    assert [(s.patience, s.restore_best) for s in stages] == [(None, False), (None, True)]
    out, _, _ = _fit(track, [1.0, 2.0, 3.0, 4.0])  # a rising validation loss
    (summary,) = out["stages"]
    assert summary["epochs"] == 4 and "stopped_early" not in summary and out["metrics"] == {}
    ruled = make_stages("bc_sc", budget.with_(stop_patience=3, stop_min_change=0.01))
    assert [(s.patience, s.min_change, s.restore_best) for s in ruled] == [
        (3, 0.01, True),
        (3, 0.01, True),
    ]


def test_dagger_rounds_take_the_rule() -> None:
    (bc, dagger) = make_stages("dagger", Budget.smoke().with_(stop_patience=2))
    assert bc.patience == 2
    assert dagger.objective.stopping == {"patience": 2, "min_change": 0.0, "restore_best": True}
    assert make_stages("dagger", Budget.smoke())[1].objective.stopping == {}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"stop_patience": 0}, "stop_patience must be a number of epochs >= 1"),
        ({"stop_patience": 1.5}, "stop_patience must be a number of epochs >= 1"),
        ({"stop_min_change": -0.1}, r"stop_min_change must be a fraction in \[0, 1\)"),
        ({"stop_min_change": 1.0}, r"stop_min_change must be a fraction in \[0, 1\)"),
        ({"val_share": 0.0}, r"val_share must be a share in \(0, 1\)"),
        ({"val_share": 1.0}, r"val_share must be a share in \(0, 1\)"),
        ({"val_share": 0.2, "val_windows": 16}, "val_share and val_windows"),
    ],
)
def test_bad_values_are_refused(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Budget(**changes)


def test_the_preflight_refuses_them_in_one_line() -> None:
    rules = value_rules(lap_seconds())
    bad = {"budget": {"stop_patience": 0, "stop_min_change": -0.5, "val_share": 1.5}}
    assert [str(p) for p in check_values(bad, rules)] == [
        "budget.stop_patience: 0 is out of range; accepted: a number of epochs >= 1, or null "
        "(no stopping rule)",
        "budget.stop_min_change: -0.5 is out of range; accepted: a fraction in [0, 1) of the "
        "best validation loss (0.01: 1 %)",
        "budget.val_share: 1.5 is out of range; accepted: a share in (0, 1) of the windows "
        "(0.2: 20 %), or null (val_windows, cl_val_windows)",
    ]
    good = {"budget": {"stop_patience": None, "stop_min_change": 0.0, "val_share": None}}
    assert check_values(good, rules) == []


def test_the_keys_at_their_defaults_keep_the_resume_hash() -> None:
    paper = dict(OmegaConf.to_container(OmegaConf.load("conf/budget/paper.yaml")))
    assert (paper["stop_patience"], paper["stop_min_change"], paper["val_share"]) == (
        None,
        0.0,
        None,
    )
    before = {k: v for k, v in paper.items() if k not in ("stop_patience", "stop_min_change")}
    before.pop("val_share")
    assert config_hash({"budget": paper, "seed": 0}) == config_hash({"budget": before, "seed": 0})
    assert config_hash({"budget": {**paper, "stop_patience": 3}, "seed": 0}) != config_hash(
        {"budget": before, "seed": 0}
    )


def test_val_share_holds_out_that_share_of_the_windows() -> None:
    from _fixtures import make_demos

    demos = make_demos(n_laps=2, seed=0)
    dm = DemoDataModule(demos, "delta", ol_batch=8, cl_batch=2, val_share=0.25)
    n = dm.describe()
    assert n["ol_val"] == round(0.25 * n["ol_windows"]) and n["cl_val"] == max(
        1, round(0.25 * n["cl_windows"])
    )


def test_the_learning_curve_figure_draws_losses_and_theta() -> None:
    from mpcil.report.curves import plot_learning_curves, stage_names

    history = {
        "sl/train_loss": [3.0, 2.0, 1.0],
        "sl/val_loss": [3.5, 2.5, 2.6],
        "sl/train_mpc_failures": [0.0, 0.0, 0.0],
        "sc/train_loss": [9.0, 8.0],
        "sc/val_loss": [9.5, 8.5],
    }
    theta = [
        {"stage": "sl", "learned": False, "names": ["log_W_u"], "values": [[0.0]] * 4},
        {"stage": "sc", "learned": True, "names": ["log_W_u"], "values": [[0.0], [0.1], [0.3]]},
    ]
    assert stage_names(history) == ["sl", "sc"]
    fig = plot_learning_curves({"history": history, "theta": theta}, title="t")
    sl, sc, sl_theta, sc_theta = fig.axes
    assert [len(ax.lines) for ax in (sl, sc)] == [3, 3]  # train, validation, best epoch
    assert list(sl.lines[1].get_ydata()) == [3.5, 2.5, 2.6] and sl.lines[2].get_xdata()[0] == 2
    assert not sl_theta.axison and [list(x.get_ydata()) for x in sc_theta.lines] == [[0, 0.1, 0.3]]
