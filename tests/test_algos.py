"""Training algorithms: each lowers its loss on a small case; stages, budgets, logging, errors."""

import numpy as np
import pytest
import torch
from _fixtures import make_demos
from lightning.pytorch.loggers import Logger

from mpcil.algos import (
    ALGOS,
    BehaviouralCloning,
    Budget,
    StateCloning,
    SupervisedLearning,
    fit,
    make_datamodule,
    make_stages,
    ol_predictions,
)
from mpcil.algos.datamodule import DemoDataModule
from mpcil.config.factories import make_policy
from mpcil.plants import make_plant


class Recorder(Logger):
    """A Lightning logger that keeps what it is sent."""

    def __init__(self):
        super().__init__()
        self.metrics: list[tuple[dict, int]] = []

    @property
    def name(self):
        return "recorder"

    @property
    def version(self):
        return 0

    def log_hyperparams(self, params, *args, **kwargs):
        pass

    def log_metrics(self, metrics, step=None):
        self.metrics.append((dict(metrics), step))

    def names(self):
        return {k for m, _ in self.metrics for k in m}


@pytest.fixture(scope="module")
def demos():
    return make_demos(n_laps=3, seed=0)


@pytest.fixture(scope="module")
def plant(demos):
    return make_plant("bicycle", demos.track)


def small_dm(demos, action="delta", horizon=0, cl_seconds=10.0):
    return DemoDataModule(
        demos, action, horizon=horizon, ol_batch=8, cl_batch=2, seed=0, cl_seconds=cl_seconds
    )


def test_make_stages_and_budget():
    paper = Budget.paper()
    assert (paper.ol_epochs, paper.sc_epochs, paper.ol_batch, paper.cl_batch) == (25, 100, 64, 10)
    st = make_stages("sl_sc", paper)
    assert [(s.name, s.epochs, s.data, s.learn_mpc_weights) for s in st] == [
        ("sl", 25, "ol", False),
        ("sc", 100, "cl", True),
    ]
    assert [s.name for s in make_stages("bc_sc")] == ["bc", "sc"]
    assert [s.name for s in make_stages("sl+bc")] == ["sl", "bc"]
    assert make_stages("none") == [] and make_stages(None) == []
    smoke = Budget.smoke()
    assert [(s.epochs, s.max_batches) for s in make_stages("bc_sc", smoke)] == [(2, 2), (1, 1)]
    assert set(ALGOS) == {"none", "bc", "sl", "sc", "sl_bc", "bc_sc", "sl_sc", "dagger"}
    assert [s.name for s in make_stages("dagger")] == ["bc", "dagger"]
    with pytest.raises(ValueError, match="unknown algo 'gail'"):
        make_stages("gail")
    with pytest.raises(ValueError, match="ol_epochs must be a positive integer"):
        Budget(ol_epochs=0)


def test_bc_lowers_loss_and_logs(demos, plant):
    pol = make_policy("nn", demos.track, lr=1e-3, seed=0)
    dm = small_dm(demos)
    val = dm.validation_batch("ol")
    with torch.no_grad():
        before = BehaviouralCloning().loss(pol, val).item()
    rec = Recorder()
    out = fit(pol, make_stages("bc", Budget(ol_epochs=5)), dm, plant, logger=rec, progress=False)
    with torch.no_grad():
        after = BehaviouralCloning().loss(pol, val).item()
    hist = out["history"]
    assert len(hist["bc/train_loss"]) == 5 and len(hist["bc/val_loss"]) == 5
    assert hist["bc/val_loss"][-1] == pytest.approx(after, rel=1e-9)
    assert after < 0.8 * before
    assert all(b < a for a, b in zip(hist["bc/train_loss"], hist["bc/train_loss"][1:]))
    assert {"bc/train_loss", "bc/val_loss"} <= rec.names()
    assert out["stages"][0]["name"] == "bc" and out["stages"][0]["epochs"] == 5
    pred, target = ol_predictions(pol, dm)
    assert pred.shape == target.shape == (8 * 20,)
    np.testing.assert_allclose(np.mean((pred - target) ** 2), after, rtol=1e-9)


def test_sc_lowers_loss(demos, plant):
    pol = make_policy("nn", demos.track, lr=1e-3, seed=0)
    dm = small_dm(demos)
    train = dm.data["cl_train"]
    sc = StateCloning(plant)
    with torch.no_grad():
        before = sc.loss(pol, train).item()
    out = fit(pol, make_stages("sc", Budget(sc_epochs=6)), dm, plant, progress=False)
    with torch.no_grad():
        after = sc.loss(pol, train).item()
    assert len(out["history"]["sc/train_loss"]) == 6
    assert after < 0.8 * before


def test_sc_restores_the_best_validation_epoch_and_clips(demos, plant):
    pol = make_policy("nn", demos.track, lr=3e-3, seed=0)
    dm = small_dm(demos)
    stages = make_stages("sc", Budget(sc_epochs=5))
    assert stages[0].grad_clip == 1.0 and stages[0].restore_best
    out = fit(pol, stages, dm, plant, progress=False)
    val = out["history"]["sc/val_loss"]
    summary = out["stages"][0]
    assert summary["best_val_loss"] == pytest.approx(min(val))
    assert summary["best_epoch"] == int(np.argmin(val))
    with torch.no_grad():
        again = StateCloning(plant).loss(pol, dm.data["cl_val"]).item()
    assert again == pytest.approx(min(val), rel=1e-9)
    with pytest.raises(ValueError, match="sc_grad_clip"):
        Budget(sc_grad_clip=0.0)


def test_staged_run_continues_from_previous_weights(demos, plant):
    budget = Budget(ol_epochs=2, sc_epochs=1, max_cl_batches=1)
    a = make_policy("nn", demos.track, lr=1e-3, seed=0)
    out = fit(a, make_stages("bc_sc", budget), small_dm(demos), plant, progress=False)
    assert [s["name"] for s in out["stages"]] == ["bc", "sc"]
    b = make_policy("nn", demos.track, lr=1e-3, seed=0)
    stages = make_stages("bc_sc", budget)
    fit(b, stages[:1], small_dm(demos), plant, progress=False)
    bc_only = {k: v.clone() for k, v in b.state_dict().items()}
    fit(b, stages[1:], small_dm(demos), plant, progress=False)
    for k, v in a.state_dict().items():
        torch.testing.assert_close(v, b.state_dict()[k], rtol=0, atol=0)
    assert any(not torch.equal(v, bc_only[k]) for k, v in a.state_dict().items())


def test_max_time_skips_stages(demos, plant):
    pol = make_policy("nn", demos.track, seed=0)
    w0 = {k: v.clone() for k, v in pol.state_dict().items()}
    out = fit(pol, make_stages("bc_sc"), small_dm(demos), plant, progress=False, max_time=0.0)
    assert [s["skipped"] for s in out["stages"]] == [True, True]
    assert all(torch.equal(v, w0[k]) for k, v in pol.state_dict().items())


def test_bad_combinations(demos, plant):
    nn = make_policy("nn", demos.track)
    with pytest.raises(ValueError, match="policy 'nn' has none"):
        fit(nn, make_stages("sl"), small_dm(demos), plant, progress=False)
    with pytest.raises(ValueError, match="action 'delta_rate' differs"):
        fit(nn, make_stages("bc"), small_dm(demos, "delta_rate"), plant, progress=False)
    with pytest.raises(ValueError, match="needs a plant"):
        fit(nn, make_stages("sc"), small_dm(demos), None, progress=False)
    human = make_policy("human", demos.track, demos=demos)
    with pytest.raises(ValueError, match="no parameters to train; use algo=none"):
        fit(human, make_stages("bc"), small_dm(demos), plant, progress=False)
    assert fit(human, make_stages("none"), small_dm(demos), plant)["stages"] == []


def test_make_datamodule_follows_policy_and_budget(demos):
    pol = make_policy("nn", demos.track)
    dm = make_datamodule(demos, pol, Budget(ol_batch=8, cl_batch=2, ol_batching="windows"), seed=0)
    assert (dm.action, dm.horizon, dm.ol_batch, dm.cl_batch) == ("delta", 0, 8, 2)
    assert dm.describe()["ol_val"] == 8 and dm.describe()["cl_val"] == 2


# ---------------------------------------------------------------------- MPC policies (qp backend)
def test_mpc_bc_lowers_loss_and_logs_failures(demos, plant):
    pol = make_policy("mpc", demos.track, d_la=30.0, backend="qp", lr=5e-2)
    dm = small_dm(demos)
    val = dm.validation_batch("ol")
    with torch.no_grad():
        before = BehaviouralCloning().loss(pol, val).item()
    rec = Recorder()
    out = fit(
        pol,
        make_stages("bc", Budget(ol_epochs=3, max_ol_batches=3)),
        dm,
        plant,
        logger=rec,
        progress=False,
    )
    assert out["history"]["bc/val_loss"][-1] < 0.8 * before
    assert not torch.equal(pol.theta.detach(), torch.zeros(4, dtype=torch.float64))
    assert {"bc/train_mpc_failures", "bc/val_mpc_failures"} <= rec.names()
    assert out["stages"][0]["train_mpc_failures"] == 0.0


def test_sl_lowers_loss_and_keeps_w_u(demos, plant):
    pol = make_policy(
        "nnmpc", demos.track, action="delta_rate", d_la=9.72, backend="qp", lr=1e-3, seed=0
    )
    dm = small_dm(demos, "delta_rate", horizon=pol.horizon)
    val = dm.validation_batch("ol")
    with torch.no_grad():
        before = SupervisedLearning().loss(pol, val).item()
    out = fit(pol, make_stages("sl", Budget(ol_epochs=5)), dm, plant, progress=False)
    assert out["history"]["sl/val_loss"][-1] < 0.8 * before
    assert pol.log_w_u.item() == 0.0


def test_sl_sc_learns_w_u_and_lowers_sc_loss(demos, plant):
    pol = make_policy(
        "nnmpc", demos.track, action="delta_rate", d_la=9.72, backend="qp", lr=1e-3, seed=0
    )
    # 3 s closed-loop windows keep this test short (the solver runs once per step)
    dm = small_dm(demos, "delta_rate", horizon=pol.horizon, cl_seconds=3.0)
    fit(pol, make_stages("sl", Budget(ol_epochs=3)), dm, plant, progress=False)
    sc = StateCloning(plant)
    train = dm.data["cl_train"]
    with torch.no_grad():
        before = sc.loss(pol, train).item()
    # the training loss itself is under test here, so no best-validation restore
    fit(
        pol,
        make_stages("sc", Budget(sc_epochs=3, max_cl_batches=4, sc_restore_best=False)),
        dm,
        plant,
        progress=False,
    )
    with torch.no_grad():
        after = sc.loss(pol, train).item()
    assert pol.log_w_u.item() != 0.0
    assert after < 0.95 * before


def test_sl_horizon_must_match(demos, plant):
    pol = make_policy("nnmpc", demos.track, d_la=30.0, backend="qp")
    with pytest.raises(ValueError, match="horizon 0, the policy's MPC horizon is 22"):
        fit(pol, make_stages("sl"), small_dm(demos), plant, progress=False)
