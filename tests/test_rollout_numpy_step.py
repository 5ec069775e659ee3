"""The recorded forward loop's numpy step (the policies' ``numpy_step`` hook) and the compiled
network (mpcil.policies.mlp_c) give the numbers of the torch path bit for bit."""

import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import torch

import mpcil.sim.rollout as rollout
from mpcil.algos.sc import StateCloning
from mpcil.bench import rollout as bench_rollout
from mpcil.config.factories import make_policy
from mpcil.core.track import Track
from mpcil.native.cbuild import find_compiler
from mpcil.plants import make_plant
from mpcil.policies import MPCPolicy, NNMPCPolicy, NNPolicy, Policy, mlp_c
from mpcil.policies.fast_step import NumpyStep, compiled_features
from mpcil.policies.nn import FeatureNetStep, mlp
from mpcil.policies.nnmpc import SetpointStep

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


@needs_cc
def test_mlp_forward_builds_warning_free_under_werror(tmp_path: Path) -> None:
    assert {"-Wall", "-Wextra"} <= set(mlp_c.CFLAGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a compile failure is a RuntimeWarning
        lib = mlp_c.C_LIBRARY.build(mlp_c.CFLAGS + ("-Werror",), directory=tmp_path)
    assert lib is not None
    mlp_c.C_LIBRARY.open(lib)  # checks the struct layout against ctypes'


def _fma(a: float, b: float, c: float) -> float:
    """The correctly rounded ``a * b + c`` (IEEE fma), from exact rational arithmetic."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def _network_by_definition(net, scale, x: np.ndarray) -> np.ndarray:
    """mlp_forward.c's definition in exact arithmetic: each output is the fma chain over the
    inputs in order from zero, plus the bias, ReLU between layers, times the scale last."""
    layers = list(net.layers)
    out = np.empty((x.shape[0], layers[-1].out_features))
    for b, row in enumerate(x.tolist()):
        h = row
        for i, layer in enumerate(layers):
            w = layer.weight.detach().numpy().tolist()
            bias = layer.bias.detach().numpy().tolist()
            nxt = []
            for j in range(layer.out_features):
                acc = 0.0
                for k in range(layer.in_features):
                    acc = _fma(h[k], w[j][k], acc)
                v = acc + bias[j]
                nxt.append(v * scale[j] if i == len(layers) - 1 else max(v, 0.0))
            h = nxt
        out[b] = h
    return out


@needs_cc
@pytest.mark.parametrize("batch", [1, 5, 10])
def test_compiled_mlp_equals_its_definition_bit_for_bit_on_any_cpu(batch: int) -> None:
    """The path of record does not depend on the CPU or the BLAS: its bits are those of IEEE
    operations in a fixed order, computed here without the library or torch."""
    net = mlp(9, 2, (12, 6), seed=1)
    scale = [1.75, 0.05]
    compiled = mlp_c.CompiledMLP(net, scale)
    x = np.random.default_rng(batch).normal(size=(batch, 9)) * 3.0
    np.testing.assert_array_equal(compiled(x), _network_by_definition(net, scale, x))


@needs_cc
@pytest.mark.parametrize("batch", [1, 5, 10, 64])
def test_compiled_mlp_agrees_with_torch_to_rounding(batch: int) -> None:
    net = mlp(9, 2, (64, 32, 16), seed=1)
    compiled = mlp_c.CompiledMLP(net, [1.75, 0.05])
    assert compiled.agrees_with_torch(batch)  # used whatever the BLAS, on every CPU
    x = np.random.default_rng(0).normal(size=(batch, 9)) * 3.0
    want = compiled.torch_forward(x)
    np.testing.assert_allclose(compiled(x), want, rtol=0, atol=1e-13 * np.abs(want).max())
    with torch.no_grad():  # an optimiser step in place is seen at the next call
        net.layers[0].weight.add_(0.01)
    moved = compiled.torch_forward(x)
    assert np.abs(moved - want).max() > 1e-6
    np.testing.assert_allclose(compiled(x), moved, rtol=0, atol=1e-13 * np.abs(moved).max())


def test_compiled_mlp_refuses_a_wrong_build_and_follows_new_tensors() -> None:
    compiled = mlp_c.CompiledMLP(mlp(9, 1, (64, 32, 16), seed=1), 0.01)
    if mlp_c.available():
        assert compiled.agrees_with_torch(3)
        compiled.spec.sizes[1] = 63  # a layout the library misreads: far from torch
        compiled._agrees.clear()
        assert not compiled.agrees_with_torch(3)
        compiled.spec.sizes[1] = 64
    with torch.no_grad():
        compiled.net.layers[-1].weight.mul_(1.0 + 1e-9)
    assert compiled.bound_to(compiled.net)
    compiled.net.layers[0].weight = torch.nn.Parameter(compiled.net.layers[0].weight.detach() * 1)
    assert not compiled.bound_to(compiled.net)  # a new tensor: rebuilt by numpy_step


def _sc(policy, plant, obs0, steps, monkeypatch, numpy_path: bool):
    if not numpy_path:
        monkeypatch.setattr(rollout, "numpy_step", lambda *a: None)
    target = torch.zeros(len(obs0), steps + 1, policy.nx, dtype=torch.float64)
    target[:, :, 3] = -0.2
    policy.zero_grad(set_to_none=True)
    states, valid = rollout.differentiable_rollout(policy, plant, obs0, steps)
    loss = StateCloning(plant).loss(policy, {"states": target, "obs0": torch.as_tensor(obs0)})
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    monkeypatch.undo()
    return states.detach().numpy(), loss.item(), grads


@pytest.mark.parametrize(
    "kind, action, batch",
    [
        ("nnmpc", "delta_rate", 10),
        ("nnmpc", "delta", 6),
        ("mpc", "delta", 5),
        ("nnmpc", "delta_rate", 1),
        ("nn", "delta", 10),
        ("nn", "delta", 4),
    ],
)
@needs_cc
def test_numpy_step_gives_the_torch_loop_numbers(track, monkeypatch, kind, action, batch):
    plant = make_plant("pacejka", track)
    kw = {} if kind == "nn" else {"d_la": 9.72, "backend": "qp"}
    policy = make_policy(kind, track, action=action, seed=3, **kw)
    if kind == "nnmpc":
        policy.learn_mpc_weights(True)
        with torch.no_grad():
            policy.log_w_u.fill_(-0.2)
    rng = np.random.default_rng(4)
    obs0 = np.zeros((batch, 6))
    obs0[:, 2] = rng.uniform(0.0, 700.0, batch)
    obs0[:, 3] = rng.normal(-0.3, 0.3, batch)
    recorder = None if kind == "nn" else rollout.RecordedMPC(policy.mpc)
    assert rollout.numpy_step(policy, batch, recorder) is not None
    replays: list[int] = []
    if kind != "mpc":  # the backward's replay from the recorded features (C VJP)
        step_class = FeatureNetStep if kind == "nn" else SetpointStep
        replay = step_class.replay
        monkeypatch.setattr(
            step_class,
            "replay",
            lambda self, states: replays.append(1) or replay(self, states),
        )
    fast = _sc(policy, plant, obs0, 30, monkeypatch, numpy_path=True)
    if kind != "mpc":  # the backward replayed the recorded features once (C VJP)
        assert replays == [1]
    ref = _sc(policy, plant, obs0, 30, monkeypatch, numpy_path=False)
    assert sorted(fast[2]) == sorted(ref[2])
    if _blas_rounds_as_the_c(policy, batch):  # e.g. MKL's dgemm on an Intel AVX-512 host
        np.testing.assert_array_equal(fast[0], ref[0])  # states
        assert fast[1] == ref[1]  # loss
        for name in ref[2]:
            torch.testing.assert_close(fast[2][name], ref[2][name], rtol=0, atol=0)
        return
    # elsewhere the torch loop rounds its network otherwise: equal to rounding (on an AMD EPYC,
    # under MKL's default and its MKL_CBWR=COMPATIBLE path: states within 4e-18 of their
    # size after 30 closed-loop steps, loss and gradients within 1.3e-15)
    np.testing.assert_allclose(fast[0], ref[0], rtol=0, atol=STATE_TOL * np.abs(ref[0]).max())
    assert fast[1] == pytest.approx(ref[1], rel=GRAD_RTOL)
    for name in ref[2]:
        scale = ref[2][name].abs().max().item()
        torch.testing.assert_close(fast[2][name], ref[2][name], rtol=0, atol=GRAD_RTOL * scale)


STATE_TOL = 1e-14
"""The numpy step against the torch loop where the BLAS rounds otherwise (states)."""
GRAD_RTOL = 1e-12
"""The same for the loss and the gradients, relative to the largest entry."""


def _blas_rounds_as_the_c(policy, batch: int) -> bool:
    """Do torch's ops round as the compiled step does for ``policy`` at ``batch`` here?"""
    from mpcil.policies.nn import ACTION_SCALE

    if policy.kind == "mpc":
        return True  # no network: the same solver call either way
    feats = compiled_features(policy.track, policy.nx)
    scale = ACTION_SCALE if policy.kind == "nn" else policy.setpoint_scale.numpy()
    net = mlp_c.CompiledMLP(policy.net, scale)
    return feats.matches_torch(batch) and feats.vjp_matches_torch() and net.matches_torch(batch)


def test_features_numpy_equals_features_bit_for_bit(track) -> None:
    from mpcil.core.features import features, features_numpy

    rng = np.random.default_rng(5)
    for batch in (1, 7, 10, 1000):
        s = np.zeros((batch, 6))
        s[:, 2] = rng.uniform(-50.0, track.length + 50.0, batch)  # past both ends too
        s[:, 2][:2] = track.knots_sigma[3]  # exactly on a knot
        s[:, 3] = rng.normal(0.0, 1.0, batch)
        s[:, 4] = rng.normal(0.0, 0.05, batch)
        ref = features(torch.from_numpy(s), track).numpy()
        np.testing.assert_array_equal(features_numpy(s, track), ref)
    with pytest.raises(ValueError, match="shape"):
        features_numpy(np.zeros((3, 4)), track)


def test_numpy_step_leaves_other_policies_to_the_torch_loop(track) -> None:
    class Custom(torch.nn.Module):  # not a mpcil Policy: no param_dtype, no device
        action, nx = "delta", 5

    assert rollout.numpy_step(Custom(), 3, None) is None
    nn_policy = make_policy("nn", track, action="delta")
    compiled = rollout.numpy_step(nn_policy, 3, None) is not None
    assert compiled == mlp_c.available()  # whatever the BLAS rounds: the C is the path
    nn_policy.float()  # float32: the C network takes float64 only
    assert rollout.numpy_step(nn_policy, 10, None) is None
    mpc_policy = make_policy("mpc", track, action="delta", d_la=9.72, backend="qp").float()
    assert rollout.numpy_step(mpc_policy, 3, rollout.RecordedMPC(mpc_policy.mpc)) is None


class _GainsStep(NumpyStep):
    """A plugin's numpy step: ``u = -(k_d d + k_phi phi)`` as its policy's ``forward`` computes
    it, and the backward's replay with the Jacobian written down."""

    path = "numpy gains"

    def __init__(self, policy: "_Gains", batch: int) -> None:
        super().__init__(policy, batch)
        self.gains = policy.gains
        self.calls = 0
        self.replayed = 0

    def __call__(self, s: np.ndarray) -> np.ndarray:
        self.check(s)
        self.calls += 1
        k_d, k_phi = self.gains.detach().numpy()
        return -(s[:, 3:4] * k_d + s[:, 4:5] * k_phi)

    def replays(self) -> bool:
        return True

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        self.replayed += 1
        s = states.detach()
        u = -(s[:, 3:4] * self.gains[0] + s[:, 4:5] * self.gains[1])
        k = np.zeros(tuple(states.shape))
        k[:, 3:5] = -self.gains.detach().numpy()
        return u, k


class _Gains(Policy):
    """A third-party policy: a linear steering law with learnable gains and its own step."""

    kind = "gains"
    actions = ("delta",)

    def __init__(self, track: Track, fast: bool) -> None:
        super().__init__(track, "delta")
        self.gains = torch.nn.Parameter(torch.tensor([0.05, 0.5], dtype=torch.float64))
        self.fast = fast
        self.steps: list[_GainsStep] = []

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        self.check_states(s)
        g = self.gains.to(s.dtype)
        return -(s[:, 3:4] * g[0] + s[:, 4:5] * g[1])

    def numpy_step(self, batch: int, mpc: rollout.RecordedMPC | None) -> NumpyStep | None:
        if not self.fast:
            return None
        self.steps.append(_GainsStep(self, batch))
        return self.steps[-1]


def test_a_plugin_policy_brings_its_own_numpy_step(track, monkeypatch) -> None:
    """The rollout takes a Policy subclass's step through the hook alone: called once per time
    step and replayed once in the backward, with the torch loop's states, loss and gradients."""
    plant = make_plant("pacejka", track)
    rng = np.random.default_rng(4)
    obs0 = np.zeros((6, 6))
    obs0[:, 2] = rng.uniform(0.0, 700.0, 6)
    obs0[:, 3] = rng.normal(-0.3, 0.3, 6)
    fast = _Gains(track, fast=True)
    got = _sc(fast, plant, obs0, 30, monkeypatch, numpy_path=True)
    # _sc rolls out twice: its own states (no backward), then the loss's (one backward)
    assert [(s.calls, s.replayed) for s in fast.steps] == [(30, 0), (30, 1)]
    assert bench_rollout.step_path(fast, 6) == "numpy gains"
    plain = _Gains(track, fast=False)
    assert rollout.numpy_step(plain, 6, None) is None
    want = _sc(plain, plant, obs0, 30, monkeypatch, numpy_path=True)
    assert not plain.steps
    np.testing.assert_array_equal(got[0], want[0])  # states
    assert got[1] == want[1]  # loss
    assert sorted(got[2]) == ["gains"]
    torch.testing.assert_close(got[2]["gains"], want[2]["gains"], rtol=0, atol=0)


def test_a_subclass_with_its_own_forward_gets_no_inherited_step(track) -> None:
    """A built-in step computes its class's ``forward``: a subclass that changes what the
    policy computes is called every step, unless it brings a step of its own."""

    class NN(NNPolicy):
        def forward(self, s: torch.Tensor) -> torch.Tensor:
            return 2.0 * super().forward(s)

    class MPC(MPCPolicy):
        def forward(self, s: torch.Tensor) -> torch.Tensor:
            return super().forward(s)

    class NNMPC(NNMPCPolicy):
        def setpoints(self, s: torch.Tensor) -> torch.Tensor:
            return super().setpoints(s)

    class Zero(NumpyStep):
        def __call__(self, s: np.ndarray) -> np.ndarray:
            return np.zeros((len(s), 1))

    class NNMPCWithStep(NNMPC):
        def numpy_step(self, batch: int, mpc: rollout.RecordedMPC | None) -> NumpyStep | None:
            return Zero(self, batch)

    assert rollout.numpy_step(NN(track), 3, None) is None
    kw = {"d_la": 9.72, "backend": "qp"}
    for cls in (MPC, NNMPC, NNMPCWithStep):
        policy = cls(track, "delta", **kw)
        step = rollout.numpy_step(policy, 3, rollout.RecordedMPC(policy.mpc))
        assert (step is not None) == (cls is NNMPCWithStep)
