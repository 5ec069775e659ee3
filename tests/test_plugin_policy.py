"""The example plugin plugins/mpcil-example-policy: a policy (``policy=linear``, with a numpy
fast path) and an algorithm stage (``algo=huber``) from a package that is not mpcil.

In process, from the source tree: the stage's loss and the policy's step against known answers,
and state cloning through the plugin's step with the torch loop's numbers. Then the package
installed as a user would (``pip install`` of a copy into a fresh venv) and one smoke-budget run
of ``python -m mpcil.run policy=linear algo=huber plant=kinematic`` in a fresh process, beside
plugins/mpcil-kinematic-plant: the four extension points (policy, stage, plant, metric) of two
packages in one row.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _venv import Venv

from mpcil.algos import StateCloning
from mpcil.core.track import Track
from mpcil.plants import BicyclePlant
from mpcil.sim import rollout

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
PLUGIN = PLUGINS / "mpcil-example-policy"
sys.path.insert(0, str(PLUGIN))  # the library code is testable without installing
from mpcil_example_policy import GainsStep, HuberBC, LinearFeedback  # noqa: E402

sys.path.remove(str(PLUGIN))


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def test_huber_stage_known_answer(track):
    """Errors 0.004 (quadratic: e^2 / 2) and -0.03 (linear: delta (|e| - delta / 2)) at
    delta = 0.01, with a policy of gains 0: u = 0, so the errors are the targets."""
    policy = LinearFeedback(track, k_d=0.0, k_phi=0.0)
    states = torch.zeros(1, 2, 5, dtype=torch.float64)
    batch = {"states": states, "actions": torch.tensor([[[0.004], [-0.03]]], dtype=torch.float64)}
    loss = HuberBC(delta=0.01).loss(policy, batch)
    assert loss.item() == pytest.approx((0.004**2 / 2 + 0.01 * (0.03 - 0.005)) / 2, rel=1e-12)
    loss.backward()  # on the graph to the gains
    assert policy.gains.grad is not None
    with pytest.raises(ValueError, match=r"algo.stages.huber.delta=0 must be a number > 0"):
        HuberBC(delta=0)


def test_policy_members_and_its_step(track):
    policy = LinearFeedback(track, k_d=0.1, k_phi=-0.4)
    assert policy.kind == "linear" and policy.actions == ("delta",)
    assert policy.learned_scalars() == {"k_d": 0.1, "k_phi": -0.4}
    assert [g["lr"] for g in policy.param_groups()] == [1e-2]
    s = np.random.default_rng(0).normal(size=(7, 5))
    want = -(0.1 * s[:, 3] + -0.4 * s[:, 4])
    u = policy(torch.from_numpy(s))
    assert u.shape == (7, 1)
    np.testing.assert_allclose(u[:, 0].detach().numpy(), want, rtol=1e-15)
    step = rollout.numpy_step(policy, 7, None)  # what the rollout asks for
    assert isinstance(step, GainsStep)
    np.testing.assert_array_equal(step(s), u.detach().numpy())
    with pytest.raises(ValueError, match=r"shape \(B, 5\)"):
        step(np.zeros((7, 6)))
    with pytest.raises(ValueError, match="supports only action=delta"):
        LinearFeedback(track, action="delta_rate")
    assert rollout.numpy_step(policy.float(), 7, None) is None  # not float64: no step


def _sc(policy, plant, obs0, steps, fast: bool, monkeypatch):
    """Loss and gradient of one state-cloning loss, through the plugin's step or not."""
    if not fast:
        monkeypatch.setattr(rollout, "numpy_step", lambda *a: None)
    target = torch.zeros(len(obs0), steps + 1, 5, dtype=torch.float64)
    target[:, :, 3] = -0.2
    policy.zero_grad(set_to_none=True)
    loss = StateCloning(plant).loss(policy, {"states": target, "obs0": torch.as_tensor(obs0)})
    loss.backward()
    if not fast:
        monkeypatch.undo()
    return loss.item(), policy.gains.grad.clone()


def test_state_cloning_runs_the_plugins_step(track, monkeypatch):
    """The rollout calls the plugin's step once per time step and its replay once, with the
    torch loop's loss and gradient."""
    policy = LinearFeedback(track, k_d=0.08, k_phi=0.6)
    plant = BicyclePlant(track)
    obs0 = np.zeros((4, 6))
    obs0[:, 2] = [10.0, 200.0, 400.0, 600.0]
    obs0[:, 3] = [0.3, -0.2, 0.1, 0.0]
    calls: list[str] = []
    call, replay = GainsStep.__call__, GainsStep.replay
    with monkeypatch.context() as m:
        m.setattr(GainsStep, "__call__", lambda self, s: calls.append("step") or call(self, s))
        m.setattr(GainsStep, "replay", lambda self, S: calls.append("replay") or replay(self, S))
        fast = _sc(policy, plant, obs0, 20, True, m)
    assert calls == ["step"] * 20 + ["replay"]
    ref = _sc(policy, plant, obs0, 20, False, monkeypatch)
    assert fast[0] == pytest.approx(ref[0], rel=1e-13)
    torch.testing.assert_close(fast[1], ref[1], rtol=1e-12, atol=0)
    assert bool(ref[1].abs().max() > 0)


# ---------------------------------------------------------------------- installed, fresh process
@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory) -> Venv:
    """A fresh venv (seeing mpcil and its dependencies) with copies of this package and of the
    kinematic plant's installed."""
    root = tmp_path_factory.mktemp("example_policy")
    copies = []
    for name in ("mpcil-example-policy", "mpcil-kinematic-plant"):
        copies.append(root / name)
        shutil.copytree(
            PLUGINS / name, copies[-1], ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
        )
    venv = Venv(root / "venv")
    venv.pip_install(*copies)
    return venv


@pytest.mark.slow
def test_installed_policy_and_stage_train_a_row(plugin_venv, tmp_path, mlflow_uri):
    """``policy=linear algo=huber plant=kinematic`` at budget=smoke: the run composes the two
    packages' options, trains the gains with the Huber stage on the kinematic plant's
    demonstrations, logs the stage's curves, the learned gains and the plant package's metric,
    and records both packages in provenance.json."""
    from mpcil.tracking import Tracker

    proc = plugin_venv.run(
        [
            str(plugin_venv.python),
            "-m",
            "mpcil.run",
            "policy=linear",
            "algo=huber",
            "action=delta",
            "plant=kinematic",
            "budget=smoke",
            "demos.n_laps=2",
            "progress=false",
            f"tracking.uri={mlflow_uri}",
            "tracking.experiment=example",
            f"hydra.run.dir={tmp_path / 'out'}",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    tracker = Tracker(mlflow_uri, "example")
    (run,) = tracker.search()
    params, m = run.data.params, run.data.metrics
    assert run.info.status == "FINISHED"
    assert (params["policy"], params["algo"], params["row"]) == (
        "linear",
        "huber",
        "linear_huber_delta_d30",
    )
    assert params["algo.stages.huber.delta"] == "0.01" and params["policy.k_d"] == "0.05"
    assert {"train/huber/train_loss", "train/huber/val_loss"} <= set(m)
    assert m["learned/k_d"] != 0.05 and m["learned/k_phi"] != 0.5  # the stage moved the gains
    assert m["off_road"] >= 0 and np.isfinite(m["cl_likelihood"])
    assert params["plant"] == "kinematic" and 0 < m["peak_lateral_acceleration"] < 10
    prov = tracker.client.download_artifacts(run.info.run_id, "provenance.json", str(tmp_path))
    plugins = json.loads(Path(prov).read_text())["plugins"]
    assert plugins["mpcil-example-policy"] == {
        "version": "0.1.0",
        "config": ["pkg://mpcil_example_policy.conf"],
        "groups": ["algo", "policy"],
    }
    assert plugins["mpcil-kinematic-plant"]["groups"] == ["plant"]
