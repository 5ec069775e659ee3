"""State-cloning gradient (paper eq. 4 [eq:bptt]) against central finite differences through a short
rollout on plant=bicycle, where the MPC model's Jacobians are the plant's exact ones."""

from pathlib import Path

import numpy as np
import pytest
import torch
from _fixtures import small_track

from mpcil.config.factories import make_policy
from mpcil.plants import make_plant
from mpcil.sim.rollout import differentiable_rollout

N_STEPS = 8


def sc_loss(policy, plant, obs0, target_d):
    states, valid = differentiable_rollout(policy, plant, obs0, N_STEPS)
    assert bool(valid.all())
    return ((states[:, 1:, 3] - target_d) ** 2).sum()


def check_gradient(policy, plant, obs0, target_d, n_dirs=3, h=1e-6, seed=0):
    params = [p for p in policy.parameters() if p.requires_grad]
    policy.zero_grad()
    sc_loss(policy, plant, obs0, target_d).backward()
    grads = [p.grad.clone() for p in params]
    gen = torch.Generator().manual_seed(seed)
    errors = []
    for _ in range(n_dirs):
        dirs = [torch.randn(p.shape, generator=gen, dtype=p.dtype) for p in params]
        analytic = sum((g * v).sum() for g, v in zip(grads, dirs)).item()
        vals = []
        with torch.no_grad():
            for sign in (1.0, -1.0):
                for p, v in zip(params, dirs):
                    p.add_(sign * h * v)
                vals.append(sc_loss(policy, plant, obs0, target_d).item())
                for p, v in zip(params, dirs):
                    p.sub_(sign * h * v)
        numeric = (vals[0] - vals[1]) / (2 * h)
        errors.append(abs(analytic - numeric) / max(abs(numeric), 1e-12))
        assert abs(numeric) > 1e-6  # the check is not vacuous
    return errors


@pytest.fixture(scope="module")
def track():
    return small_track()


def start_states():
    # on the entry clothoid of the left curve and on its arc, off-centre, yawing
    return np.array(
        [[0.002, 0.01, 45.0, 0.3, 0.01, 0.004], [-0.001, 0.015, 75.0, -0.5, -0.02, 0.01]]
    )


def test_nn_policy_gradient(track):
    plant = make_plant("bicycle", track)
    policy = make_policy("nn", track, seed=3)
    target = torch.linspace(-0.2, 0.4, N_STEPS, dtype=torch.float64).expand(2, -1)
    errors = check_gradient(policy, plant, start_states(), target)
    assert max(errors) <= 1e-4, errors


@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_nnmpc_policy_gradient(track, action):
    plant = make_plant("bicycle", track)
    policy = make_policy("nnmpc", track, action=action, d_la=9.72, backend="qp", seed=1)
    policy.learn_mpc_weights(True)
    with torch.no_grad():
        policy.log_w_u.fill_(-0.5)
    obs0 = start_states()
    if action == "delta":
        obs0[:, 5] = 0.0
    target = torch.linspace(-0.2, 0.4, N_STEPS, dtype=torch.float64).expand(2, -1)
    errors = check_gradient(policy, plant, obs0, target)
    assert policy.mpc.reset_failures() == 0
    assert max(errors) <= 1e-4, errors


def model_jacobian_gradient(policy, model, states, target_d):
    """The SC gradient of ``sum_t (d_t - target_t)^2`` (paper eq. 4 [eq:bptt]) computed
    independently of :mod:`mpcil.sim.rollout`: forward-mode tangents ``ds_{t+1}/dp = (A_t + B_t K_t)
    ds_t/dp + B_t da_t/dp`` along the recorded states, with the model's ``(A_t, B_t)`` at the visited
    ``(s_t, a_t)`` and the policy's ``K_t = da_t/ds_t``, one sample at a time."""
    params = [p for p in policy.parameters() if p.requires_grad]
    n_p = sum(p.numel() for p in params)
    n_b, n_t, nx = states.shape[0], states.shape[1] - 1, states.shape[2]
    grad = np.zeros(n_p)
    for b in range(n_b):
        tangent = np.zeros((nx, n_p))  # ds_t / dp, s_0 fixed
        for t in range(n_t):
            s = states[b, t].clone().requires_grad_(True)
            a = policy(s[None])[0, 0]
            k = torch.autograd.grad(a, s, retain_graph=True)[0].numpy()
            da = torch.cat([g.flatten() for g in torch.autograd.grad(a, params)]).numpy()
            a_t, b_t = model.jacobians(states[b, t].numpy()[None], np.array([[a.item()]]))
            a_t, b_t = a_t[0], b_t[0]
            tangent = (a_t + b_t @ k[None]) @ tangent + b_t @ da[None]
            grad += 2.0 * (states[b, t + 1, 3].item() - target_d[b, t].item()) * tangent[3]
    return grad


def test_pacejka_backward_uses_model_jacobians(track):
    """On a mismatched plant the forward follows the plant and the backward the model (eq. 4
    [eq:bptt]): the rollout's states are the plant's closed loop, the model does not predict them, and the
    gradient equals the product of the model's Jacobians at the visited states."""
    from mpcil.core.model import MPCModel
    from mpcil.sim.rollout import simulate

    plant = make_plant("pacejka", track)
    policy = make_policy("nn", track, seed=3)
    obs0 = start_states()
    obs0[:, 5] = 0.0
    target = torch.linspace(-0.2, 0.4, N_STEPS, dtype=torch.float64).expand(2, -1)
    policy.zero_grad()
    states, valid = differentiable_rollout(policy, plant, obs0, N_STEPS)
    assert bool(valid.all())
    ((states[:, 1:, 3] - target) ** 2).sum().backward()
    got = torch.cat([p.grad.flatten() for p in policy.parameters()]).numpy()
    states = states.detach()

    # forward = plant: the same closed loop as a plain simulation on the plant (which runs the
    # network in torch: the same to rounding, bit for bit where the BLAS rounds as the C does)
    sim = simulate(policy, plant, obs0, n_steps=N_STEPS)
    got_states, want_states = states[:, :N_STEPS].numpy(), sim["obs"][:, :, :5]
    np.testing.assert_allclose(got_states, want_states, rtol=0, atol=1e-14 * want_states.max())
    # the model is a real approximation here: its one-step prediction of the slip angle and
    # the yaw rate misses the plant's by more than 1 % of their size (bicycle: by rounding)
    model = MPCModel(track, "delta", v_x=plant.v_x)
    x = states[:, :N_STEPS].reshape(-1, 5).numpy()
    u = sim["action"].reshape(-1, 1)
    predicted = model.step(x, u).reshape(2, N_STEPS, 5)[:, :, :2]
    actual = states[:, 1:, :2].numpy()
    assert np.abs(predicted - actual).max() > 0.01 * np.abs(actual).max()

    # backward = model: the gradient from the model's A, B and the policy's K
    expected = model_jacobian_gradient(policy, model, states, target)
    assert np.abs(expected).max() > 1e-3  # not vacuous
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10 * np.abs(expected).max())


def test_gradient_through_a_backend_that_differentiates_inside_its_solve(track):
    """The qp backend's torch engine builds its condensing graph inside ``solve``: the rollout's
    forward must leave autograd usable there (bug: under inference mode its gradient was 0)."""
    plant = make_plant("bicycle", track)
    grads = {}
    for engine in ("c", "torch"):
        try:
            policy = make_policy(
                "nnmpc", track, action="delta_rate", d_la=9.72, backend="qp", seed=1, engine=engine
            )
        except (ValueError, RuntimeError) as exc:  # an engine this build does not have
            pytest.skip(f"qp engine {engine!r} unavailable: {exc}")
        states, _ = differentiable_rollout(policy, plant, start_states()[:1], 5)
        states[:, 1:, 3].sum().backward()
        grads[engine] = torch.cat([p.grad.flatten() for p in policy.net.parameters()])
    assert grads["torch"].abs().max() > 1e-3
    torch.testing.assert_close(grads["torch"], grads["c"], rtol=1e-8, atol=1e-12)


# ---------------------------------------------------------------- before/after equality
# The rollouts and SC gradients below were computed with the code before the closed-loop speed-up
# (commit c28f50a, on an Intel Xeon; `python tests/test_sc_gradient.py --write-reference`
# rewrites them, docs/development.md "Stored references") and stored in
# tests/data/sc_reference.npz; the faster loop must reproduce them on any x86-64 CPU.
REFERENCE = Path(__file__).parent / "data" / "sc_reference.npz"
REF_RTOL = 1e-8
"""Equal to the reference across CPUs: the MPC kernels are built for the CPU they run on
(``-march=native``, reassociated vector loops) and torch's BLAS rounds per vendor, so another
CPU differs in the last bits, which a 40-step closed loop amplifies. Measured against the Intel
reference on an AMD EPYC: at most 2.2e-10 of an array's largest entry (NN-MPC with the steering
angle as action; the other cases 1.2e-15), under MKL's default and MKL_CBWR=COMPATIBLE paths."""
REF_STEPS = 40
REF_CASES = {  # name: (policy, action, d_la, plant)
    "nn_delta_pacejka": ("nn", "delta", 30.0, "pacejka"),
    "mpc_delta_rate_pacejka": ("mpc", "delta_rate", 30.0, "pacejka"),
    "nnmpc_delta_pacejka": ("nnmpc", "delta", 9.72, "pacejka"),
    "nnmpc_delta_rate_pacejka": ("nnmpc", "delta_rate", 9.72, "pacejka"),
    "nnmpc_delta_rate_bicycle": ("nnmpc", "delta_rate", 9.72, "bicycle"),
}


def reference_case(name: str) -> dict[str, np.ndarray]:
    """One case on the paper road: an SC loss over a 40-step rollout of 3 windows (the loss of
    :class:`mpcil.algos.sc.StateCloning`), its gradients and a no-grad :func:`simulate`."""
    from mpcil.algos.sc import StateCloning
    from mpcil.core.track import Track
    from mpcil.sim.rollout import simulate

    kind, action, d_la, plant_name = REF_CASES[name]
    track = Track.paper()
    # the plant the reference was made on (the defaults until 2026-12-15: rate limit, no mismatch)
    old = {"steer_rate_limit": 0.8, "yaw_gain_mismatch": 0.0} if plant_name == "pacejka" else {}
    plant = make_plant(plant_name, track, **old)
    kw = {} if kind == "nn" else {"d_la": d_la, "backend": "qp"}
    policy = make_policy(kind, track, action=action, seed=2, **kw)
    with torch.no_grad():
        if kind == "mpc":
            policy.theta.copy_(torch.tensor([0.3, -0.2, -0.5, -0.1], dtype=torch.float64))
        if kind == "nnmpc":
            policy.learn_mpc_weights(True)
            policy.log_w_u.fill_(-0.3)
    obs0 = np.array(
        [
            [0.001, 0.004, 150.0, -0.4, 0.01, 0.003],
            [-0.002, -0.006, 410.0, 0.5, -0.015, -0.004],
            [0.0, 0.0, 700.0, -0.1, 0.0, 0.0],
        ]
    )
    if action == "delta":
        obs0[:, 5] = 0.0
    nx = policy.nx
    target = torch.zeros(3, REF_STEPS + 1, nx, dtype=torch.float64)
    target[:, :, 3] = torch.linspace(-0.5, 0.3, REF_STEPS + 1, dtype=torch.float64)
    sc = StateCloning(plant)
    policy.zero_grad()
    states, valid = differentiable_rollout(policy, plant, obs0, REF_STEPS)
    loss = sc.loss(policy, {"states": target, "obs0": torch.as_tensor(obs0)})
    loss.backward()
    out = {"states": states.detach().numpy(), "valid": valid.numpy(), "loss": np.array(loss.item())}
    for pname, p in policy.named_parameters():
        if p.grad is not None:
            out[f"grad/{pname}"] = p.grad.numpy().copy()
    sim = simulate(policy, plant, obs0, n_steps=REF_STEPS)
    out.update({f"sim/{k}": v for k, v in sim.items()})
    return out


@pytest.mark.parametrize("name", sorted(REF_CASES))
def test_rollout_and_sc_gradient_equal_the_reference(name):
    ref = np.load(REFERENCE)
    keys = sorted(k[len(name) + 1 :] for k in ref.files if k.startswith(name + "/"))
    new = reference_case(name)
    assert sorted(new) == keys
    for k in keys:
        want = ref[f"{name}/{k}"]
        scale = float(np.abs(want).max()) if want.dtype != bool else 0.0
        np.testing.assert_allclose(
            new[k], want, rtol=REF_RTOL, atol=REF_RTOL * scale + 1e-13, err_msg=k
        )


if __name__ == "__main__":
    import sys

    if "--write-reference" in sys.argv:
        arrays = {f"{n}/{k}": v for n in sorted(REF_CASES) for k, v in reference_case(n).items()}
        REFERENCE.parent.mkdir(exist_ok=True)
        np.savez_compressed(REFERENCE, **arrays)
        print(f"wrote {REFERENCE} ({len(arrays)} arrays)")
