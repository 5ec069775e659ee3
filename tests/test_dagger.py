"""algo=dagger: the human labeller's known answer, the aggregate's growth, errors, end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _fixtures import small_track
from test_algos import Recorder
from test_e2e import METRICS, SMOKE, run_app

from mpcil.algos import Budget, DAgger, fit, make_datamodule, make_stages
from mpcil.algos.dagger import Aggregate, labelled_rollout
from mpcil.config.factories import make_policy
from mpcil.demos.base import Demonstrations
from mpcil.human import HumanDriver, calibrated_params
from mpcil.human.shadow import ShadowDriver
from mpcil.plants import make_plant
from mpcil.tracking import Tracker

NOISE_FREE = dict(acc_noise=0.0, motor_noise=0.0, offset_std=0.0, wander_std=0.0)


@pytest.fixture(scope="module")
def road():
    track = small_track()
    return track, make_plant("bicycle", track)


@pytest.fixture(scope="module")
def noise_free(road):
    """A noise-free driver and two of its own laps (from its own start state, delta = 0)."""
    track, plant = road
    driver = HumanDriver(plant, calibrated_params("bicycle").with_values(**NOISE_FREE))
    return driver, driver.drive(n_laps=2, seed=3)


@pytest.fixture(scope="module")
def demos(road):
    """Three laps of the calibrated (stochastic) human on the small road."""
    track, plant = road
    laps = HumanDriver(plant).drive(n_laps=3, seed=0)
    return Demonstrations(laps, track, source="synthetic:bicycle:seed0")


def _starts(laps):
    obs0 = np.zeros((len(laps), 6))
    obs0[:, 3] = [lap.d[0] for lap in laps]
    return obs0


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_labeller_returns_the_humans_own_actions_on_its_own_states(road, noise_free, action):
    """Known answer: the human driving (beta = 1), the visited states are its laps' and the
    labels its laps' actions, bit for bit (delta, and the finite-difference rate)."""
    track, plant = road
    driver, laps = noise_free
    n = min(len(lap) for lap in laps) - 1
    policy = make_policy("nn" if action == "delta" else "nnmpc", track, action, d_la=9.72)
    out = labelled_rollout(policy, plant, driver, _starts(laps), n, beta=1.0)
    assert out.expert.all() and out.valid.all()
    for i, lap in enumerate(laps):
        np.testing.assert_array_equal(out.states[i], lap.states(action)[:n])
        np.testing.assert_array_equal(out.labels[i], lap.actions(action)[:n])


def test_the_shadow_driver_corrects_what_the_policy_does_not(road, noise_free):
    """Off the human's path (1 m left of it on the first straight, the car held straight by a
    policy that never steers), the labels steer right of the anticipatory steering: corrections, not feedforward."""
    track, plant = road
    driver, laps = noise_free
    policy = make_policy("nn", track, "delta")
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()  # u = 0 everywhere
    obs0 = _starts(laps[:1])
    obs0[:, 3] += 1.0
    n = 25  # 2.5 s: on the first straight
    out = labelled_rollout(policy, plant, driver, obs0, n, beta=0.0)
    ff = driver.anticipatory_steering(out.states[0, :, 2] + plant.v_x * driver.params.delay)
    assert not out.expert.any()
    correction = out.labels[0] - ff
    assert correction.min() < -1e-3 and correction.mean() < 0  # right (negative) steer
    assert np.all(out.states[0, :, 3] > laps[0].d[:n] + 0.5)  # and the car stays off its line


def test_the_shadow_driver_rejects_bad_input(road, noise_free):
    driver, _ = noise_free
    with pytest.raises(ValueError, match=r"obs0 must be finite plant observations of shape"):
        ShadowDriver(driver, np.zeros((2, 5)), 10)
    shadow = ShadowDriver(driver, np.zeros((1, 6)), 1)
    shadow.perceive(np.zeros((1, 6)))
    with pytest.raises(RuntimeError, match="sized for 1 internal steps"):
        shadow.perceive(np.zeros((1, 6)))
    track, plant = road
    policy = make_policy("nn", track, "delta")
    with pytest.raises(ValueError, match=r"beta=1.5 must be a probability in \[0, 1\]"):
        labelled_rollout(policy, plant, driver, np.zeros((1, 6)), 5, beta=1.5)
    with pytest.raises(ValueError, match="needs an rng"):
        labelled_rollout(policy, plant, driver, np.zeros((1, 6)), 5, beta=0.5)


def test_the_mixture_lets_the_human_drive_a_share_beta_of_the_steps(road, noise_free):
    track, plant = road
    driver, laps = noise_free
    policy = make_policy("nn", track, "delta")
    out = labelled_rollout(
        policy, plant, driver, np.repeat(_starts(laps), 10, 0), 30, 0.3, np.random.default_rng(0)
    )
    assert out.expert.mean() == pytest.approx(0.3, abs=0.05)


def test_aggregate_grows_by_the_labelled_count(road, demos):
    """Two iterations from 3 windows of 15 steps: 45 labels each, the dataset grows by them,
    the curves reach the logger, the losses are finite."""
    track, plant = road
    budget = Budget.smoke().with_(
        dagger_iterations=2, dagger_epochs=2, dagger_steps=15, dagger_windows=3, cl_val_windows=2
    )
    policy = make_policy("nn", track, "delta", lr=1e-3)
    dm = make_datamodule(demos, policy, budget, seed=0)
    stages = make_stages({"bc": make_stages("bc")[0].objective, "dagger": DAgger()}, budget)
    rec = Recorder()
    out = fit(policy, stages, dm, plant, logger=rec, progress=False)
    summary = out["stages"][1]
    demonstrated = dm.data["ol_train"]["actions"].numel()
    per = summary["per_iteration"]
    assert [r["dagger/labels_added"] for r in per] == [45.0, 45.0]
    assert [r["dagger/labels"] for r in per] == [45.0, 90.0]
    assert [r["dagger/dataset"] for r in per] == [demonstrated + 45.0, demonstrated + 90.0]
    assert summary["labels"] == 90 and summary["demonstrated"] == demonstrated
    assert out["metrics"]["dagger/labels"] == 90.0 and out["metrics"]["dagger/iterations"] == 2.0
    assert len(out["history"]["dagger/train_loss"]) == 4  # 2 iterations x 2 epochs
    assert all(math.isfinite(v) for v in out["history"]["dagger/val_loss"])
    steps = [step for m, step in rec.metrics if "dagger/labels" in m]
    assert steps == [1, 2]
    epochs = [m["epoch"] for m, _ in rec.metrics if "dagger/train_loss" in m and "epoch" in m]
    assert epochs == [0, 1, 2, 3]


def test_aggregate_rejects_mismatched_pairs():
    agg = Aggregate(np.zeros((4, 5)), np.zeros(4))
    assert agg.add(np.ones((3, 5)), np.ones(3)) == 3 and len(agg) == 7 and agg.n_labelled == 3
    with pytest.raises(ValueError, match="must pair up"):
        agg.add(np.ones((3, 5)), np.ones(2))
    with pytest.raises(ValueError, match="states have 6 columns, the dataset 5"):
        agg.add(np.ones((2, 6)), np.ones(2))


def test_dagger_refuses_laps_of_another_driver(road, demos):
    track, plant = road
    other = Demonstrations(
        [lap.slice(0, len(lap)) for lap in demos.laps], track, source="file:laps.csv"
    )
    for lap in other.laps:
        lap.meta = {"source": "file"}
    with pytest.raises(ValueError, match="accepted: demos=synthetic"):
        DAgger().labeller(plant, other.laps)
    with pytest.raises(ValueError, match=r"beta0=2.0 must be a probability"):
        DAgger(beta0=2.0)
    with pytest.raises(ValueError, match=r"dagger steps=0 must be a positive integer"):
        DAgger(steps=0)


def test_nnmpc_delta_rate_trains_with_dagger(road, demos):
    """policy=nnmpc with action=delta_rate: one iteration runs and lowers nothing to NaN."""
    track, plant = road
    budget = Budget.smoke().with_(dagger_steps=10, dagger_windows=2, cl_val_windows=2)
    policy = make_policy("nnmpc", track, "delta_rate", d_la=9.72, lr=1e-3)
    dm = make_datamodule(demos, policy, budget, seed=0)
    out = fit(policy, make_stages("dagger", budget), dm, plant, progress=False)
    assert out["metrics"]["dagger/labels"] == 20.0
    assert math.isfinite(out["stages"][1]["train_loss"])


@pytest.mark.slow
def test_smoke_dagger_row_reaches_mlflow(python, python_env, workdir, mlflow_uri):
    """End to end: `python -m mpcil.run experiment=row9_nn_dagger budget=smoke` logs the Table 1
    metrics, dagger/labels (smoke: 1 iteration of 4 windows x 20 steps) and the curves."""
    args = [
        "experiment=row9_nn_dagger",
        *SMOKE,
        f"tracking.uri={mlflow_uri}",
        "tracking.experiment=e2e_dagger",
        f"hydra.run.dir={workdir / 'out'}",
    ]
    proc = run_app(python, python_env, workdir, *args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    tracker = Tracker(mlflow_uri, "e2e_dagger")
    (run,) = tracker.search()
    m, p = run.data.metrics, run.data.params
    assert p["algo"] == "dagger" and p["row"] == "row9_nn_dagger"
    assert p["budget.dagger_iterations"] == "1" and p["algo.stages.dagger.beta0"] == "0.0"
    for key in METRICS:
        assert key in m and math.isfinite(m[key]), key
    assert m["dagger/labels"] == 80.0 and m["dagger/iterations"] == 1.0
    assert math.isfinite(m["dagger/label_gap"]) and m["dagger/label_gap"] >= 0
    curve = tracker.client.get_metric_history(run.info.run_id, "train/dagger/train_loss")
    assert [x.step for x in curve] == [0] and math.isfinite(curve[0].value)
    assert "train/bc/train_loss" in m
