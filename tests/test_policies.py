"""Policies: shapes, architecture, parameters, learning rates, the human replay."""

import numpy as np
import pytest
import torch
from _fixtures import make_demos, small_track

from mpcil.config.factories import make_policy
from mpcil.core.features import D_SCALE, PHI_SCALE, features
from mpcil.policies import HumanPolicy
from mpcil.policies.nn import ACTION_SCALE


@pytest.fixture(scope="module")
def track():
    return small_track()


def states(n=5, nx=5, seed=0):
    rng = np.random.default_rng(seed)
    s = np.zeros((n, nx))
    s[:, 2] = rng.uniform(0, 300, n)
    s[:, 3] = rng.uniform(-1, 1, n)
    s[:, 4] = rng.uniform(-0.03, 0.03, n)
    if nx == 6:
        s[:, 5] = rng.uniform(-0.01, 0.01, n)
    return torch.as_tensor(s)


def test_nn_architecture_and_output(track):
    pol = make_policy("nn", track, seed=0)
    sizes = [(layer.in_features, layer.out_features) for layer in pol.net.layers]
    assert sizes == [(9, 64), (64, 32), (32, 16), (16, 1)]
    s = states()
    u = pol(s)
    assert u.shape == (5, 1) and u.dtype == torch.float64
    x = features(s, track)
    for i, layer in enumerate(pol.net.layers):
        x = layer(x)
        x = torch.relu(x) if i < 3 else x
    torch.testing.assert_close(u, ACTION_SCALE * x, rtol=1e-14, atol=0)
    assert pol.param_groups()[0]["lr"] == 1e-4
    assert pol.horizon == 0 and pol.action == "delta"
    np.testing.assert_array_equal(pol.act(s.numpy()), u[:, 0].detach().numpy())


def test_hidden_sizes_option(track):
    pol = make_policy("nn", track, hidden=(8,))
    assert [(layer.in_features, layer.out_features) for layer in pol.net.layers] == [(9, 8), (8, 1)]


def test_nn_seeding(track):
    a, b, c = (make_policy("nn", track, seed=s) for s in (0, 0, 1))
    s = states()
    assert torch.equal(a(s), b(s)) and not torch.equal(a(s), c(s))


def test_bad_input(track):
    with pytest.raises(ValueError, match="only action=delta"):
        make_policy("nn", track, action="delta_rate")
    with pytest.raises(ValueError, match="policy=rnn: no such option .*accepted: human, mpc, nn"):
        make_policy("rnn", track)
    with pytest.raises(ValueError, match=r"shape \(B, 5\)"):
        make_policy("nn", track)(torch.zeros(2, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="at least one lap"):
        make_policy("human", track)
    with pytest.raises(ValueError, match="no NN setpoints"):
        make_policy("nn", track).setpoints(states())


def test_human_replay():
    demos = make_demos(n_laps=2, seed=0)
    pol = make_policy("human", demos.track, demos=demos)
    assert isinstance(pol, HumanPolicy) and list(pol.parameters()) == []
    lap = demos.laps[0]
    u = pol(torch.as_tensor(lap.states("delta")))[:, 0].numpy()
    np.testing.assert_allclose(u, lap.delta, atol=1e-15)
    rate = make_policy("human", demos.track, action="delta_rate", demos=demos)
    mid = 0.5 * (lap.sigma[10] + lap.sigma[11])
    s = torch.tensor([[0, 0, mid, 0, 0, 0]], dtype=torch.float64)
    want = 0.5 * (lap.delta_rate[10] + lap.delta_rate[11])
    assert rate(s).item() == pytest.approx(want, rel=1e-12)
    assert pol.own_laps() == demos.laps


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_mpc_policy(track, action):
    pol = make_policy("mpc", track, action=action, d_la=30.0, backend="qp")
    assert torch.equal(pol.theta.detach(), torch.zeros(4, dtype=torch.float64))
    assert pol.mpc.theta_names == ("log_W_d", "log_W_phi", "log_W_u", "d_bar")
    assert pol.param_groups()[0]["lr"] == 1e-2 and pol.horizon == 22
    s = states(nx=pol.nx)
    u = pol(s)
    assert u.shape == (5, 1)
    torch.testing.assert_close(u, pol.mpc(s, torch.zeros(5, 4, dtype=torch.float64)))
    u.sum().backward()
    assert torch.isfinite(pol.theta.grad).all() and pol.theta.grad.abs().max() > 0
    assert pol.mpc_failures() == 0


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_nnmpc_policy(track, action):
    pol = make_policy("nnmpc", track, action=action, d_la=9.72, backend="qp", seed=0)
    assert pol.horizon == 7 and pol.mpc.theta_names == ("d_bar", "phi_bar", "log_W_u")
    s = states(nx=pol.nx)
    sp = pol.setpoints(s)
    raw = pol.net(features(s, track))
    torch.testing.assert_close(sp, raw * torch.tensor([D_SCALE, PHI_SCALE], dtype=torch.float64))
    theta = torch.cat([sp, torch.zeros(5, 1, dtype=torch.float64)], 1)
    torch.testing.assert_close(pol(s), pol.mpc(s, theta))
    # W_u = 1 fixed unless state cloning asks for it
    assert not pol.log_w_u.requires_grad and pol.log_w_u.item() == 0.0
    pol.learn_mpc_weights(True)
    assert pol.log_w_u.requires_grad
    assert [g["lr"] for g in pol.param_groups()] == [1e-4, 1e-2]
    pol(s).sum().backward()
    assert pol.log_w_u.grad.abs().item() > 0
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pol.net.parameters())


def test_learned_scalars_are_what_runs_log_as_learned_metrics(track):
    assert make_policy("nn", track).learned_scalars() == {}
    mpc = make_policy("mpc", track, action="delta", d_la=30.0)
    assert mpc.learned_scalars() == {"log_W_d": 0.0, "log_W_phi": 0.0, "log_W_u": 0.0, "d_bar": 0.0}
    nnmpc = make_policy("nnmpc", track, action="delta_rate", d_la=9.72)
    assert nnmpc.learned_scalars() == {"log_W_u": 0.0}
    info = mpc.describe()
    assert info["kind"] == "mpc" and info["d_bar"] == 0.0 and info["n_params"] == 4


@pytest.mark.parametrize(
    "kind, action, d_la", [("nn", "delta", 30.0), ("nnmpc", "delta_rate", 9.72)]
)
def test_make_policy_builds_the_apps_config_node(kind, action, d_la):
    """One construction path: make_policy's factory is the row's (same class, same keyword
    values, the YAML's defaults), and its arguments are the node's keys."""
    from mpcil.config.build import build_row
    from mpcil.config.factories import policy_factory
    from mpcil.config.preflight import compose_job

    over = [f"policy={kind}", f"action={action}", f"lookahead.d_la={d_la}", "seed=2", "algo=bc"]
    row = build_row(compose_job(over))
    factory = policy_factory(kind, action, {"lookahead.d_la": d_la, "seed": 2})
    assert factory.func is row.policy.func and factory.keywords == row.policy.keywords
    assert factory.keywords["lr"] == 1e-4 and factory.keywords["hidden"] == [64, 32, 16]
    changed = policy_factory(kind, action, {"seed": 2}, {"lr": 1e-3, "hidden": (8,)})
    assert {k for k in changed.keywords if changed.keywords[k] != factory.keywords[k]} == {
        "lr",
        "hidden",
    } | ({"d_la"} if kind == "nnmpc" else set())
    assert changed.keywords["hidden"] == [8]


def test_make_policy_arguments_are_config_keys(track):
    pol = make_policy(
        "nnmpc", track, action="delta_rate", d_la=9.72, lr=1e-3, mpc_lr=5e-2, engine="torch"
    )
    assert [g["lr"] for g in pol.param_groups()] == [1e-3, 5e-2]
    assert pol.mpc.backend.engine == "torch" and pol.horizon == 7
    with pytest.raises(ValueError, match="policy.backend: no such key; accepted keys of policy"):
        make_policy("nn", track, backend="qp")
    with pytest.raises(ValueError, match=r"policy=nn takes no MPC options, got \['engine'\]"):
        make_policy("nn", track, engine="c")
    with pytest.raises(ValueError, match="policy.lr: -1.0 is out of range; accepted: a finite"):
        make_policy("mpc", track, lr=-1.0)
    with pytest.raises(ValueError, match="policy.mpc.qp.engine: 'x' is unknown"):
        make_policy("mpc", track, engine="x")
