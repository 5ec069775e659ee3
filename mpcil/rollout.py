"""Closed-loop simulation of a policy on a plant, plain or differentiable (paper sec. 3.4, 4.4).

- :func:`closed_loop`: one lap for evaluation, from ``s0 = 0`` (centreline, sigma 0, at rest
  laterally) to the road's end, recorded as a :class:`mpcil.trajectory.Trajectory`.
- :func:`simulate`: the same loop for a batch of start states, no autograd graph.
- :func:`differentiable_rollout`: the rollout that state cloning backpropagates through. Forward
  steps the black-box plant (numpy); backward multiplies by the MPC model's Jacobians
  ``A = df/dx``, ``B = df/du`` at the visited ``(s_t, a_t)`` (paper eq. 4, eq:bptt). The policy state
  is the MPC model state (``mpcil.model.state_names(action)``): the first 5 observation columns
  for ``action="delta"`` and all 6 (delta included, integrated exactly by both) for
  ``"delta_rate"``. The forward loop builds no graph; the backward is batched over all the
  steps (the model's Jacobians in one call, the policy replayed once on all visited states, the
  adjoint recursion in numpy), see :class:`_Rollout`. For the MPC and NN-MPC policies the
  forward loop runs no torch operation per step, for the NN policy one (its last layer)
  (:func:`numpy_step`: the same numbers in numpy and C: :mod:`mpcil.features_c`,
  :mod:`mpcil.mlp_c`), and the NN-MPC and NN backwards replay the network from the recorded
  features, their VJP in C (:meth:`_SetpointStep.replay`, :meth:`_FeatureNetStep.replay`).

A car that leaves the road keeps going (the paper's off-road rows report d of -153 m), so the
metrics always see a whole lap.
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Iterable, Iterator
from typing import Any, cast

import numpy as np
import torch

from mpcil.model import MPCModel
from mpcil.plants.base import OBS_NAMES, Plant
from mpcil.track import Track
from mpcil.trajectory import Trajectory
from mpcil.vehicle import DT


def lap_steps(track: Track, v_x: float, sigma0: float = 0.0, dt: float = DT) -> int:
    """Steps from ``sigma0`` to the road's end: ``round((length - sigma0) / (v_x dt))``."""
    n = int(round((track.length - sigma0) / (v_x * dt)))
    if n < 1:
        raise ValueError(f"start sigma0={sigma0} m is at or past the road's end ({track.length} m)")
    return n


def _as_obs(s0: Any, n_batch: int | None = None) -> np.ndarray:
    """Start states as plant observations (B, 6); 5-column states get ``delta = 0``."""
    if s0 is None:
        return np.zeros((n_batch or 1, len(OBS_NAMES)))
    s0 = np.atleast_2d(np.asarray(s0.detach().cpu() if torch.is_tensor(s0) else s0, dtype=float))
    if s0.shape[1] == 5:
        s0 = np.concatenate([s0, np.zeros((s0.shape[0], 1))], axis=1)
    if s0.ndim != 2 or s0.shape[1] != len(OBS_NAMES):
        raise ValueError(f"s0 must have 5 or 6 columns {OBS_NAMES}, got shape {s0.shape}")
    if not np.all(np.isfinite(s0)):
        raise ValueError("s0 contains non-finite values")
    return s0


@torch.no_grad()
def simulate(
    policy: Any, plant: Plant, s0: Any = None, n_steps: int | None = None, progress: bool = False
) -> dict[str, np.ndarray]:
    """Run ``policy`` on ``plant`` from ``s0`` (B, 5 or 6) for ``n_steps`` steps.

    Returns arrays ``obs`` (B, T, 6) at the sampling instants ``t = 0 .. T-1``, ``action``
    (B, T) applied over ``[t, t+1)``, ``a_y`` (B, T) from the plant's dynamics at ``t`` and
    ``delta`` (B, T), the commanded road-wheel angle over ``[t, t+1)`` (for ``delta_rate``: the
    angle at ``t``, from which the command ramps).
    """
    obs0 = _as_obs(s0)
    n = (
        lap_steps(plant.track, plant.v_x, float(obs0[:, 2].min()))
        if n_steps is None
        else int(n_steps)
    )
    if n < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    action, nx = policy.action, policy.nx
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    b = obs0.shape[0]
    obs = np.empty((b, n, len(OBS_NAMES)))
    act = np.empty((b, n))
    a_y = np.empty((b, n))
    state = plant.initial_state(obs0)
    o = plant.observe(state)
    steps: Iterable[int] = range(n)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc=f"closed loop ({policy.kind})", unit="step", leave=False)
    for t in steps:
        obs[:, t] = o
        a_y[:, t] = plant.lateral_acceleration(state)
        u = policy(torch.from_numpy(o[:, :nx]).to(dtype))[:, 0].numpy().astype(float)
        act[:, t] = u
        state = plant.step(state, u, action)
        o = plant.observe(state)
    delta = act.copy() if action == "delta" else obs[:, :, 5].copy()
    return {"obs": obs, "action": act, "a_y": a_y, "delta": delta}


def closed_loop(
    policy: Any,
    plant: Plant,
    track: Track | None = None,
    s0: Any = None,
    n_steps: int | None = None,
    progress: bool = False,
) -> Trajectory:
    """One closed-loop lap of ``policy`` on ``plant`` (paper sec. 4.4: ``s_0 = 0``).

    Args:
        policy: a :class:`mpcil.policies.Policy` (any module ``u = policy(s)`` with ``action``,
            ``nx`` and ``kind``).
        plant: the black-box simulator; its track is used unless ``track`` is given (they must
            be the same road).
        s0: start state, 5 or 6 values ``(beta, yaw_rate, sigma, d, phi[, delta])``; default 0.
        n_steps: default: until the road's end, ``round((length - sigma0) / (v_x dt))``.
    """
    if track is not None and track is not plant.track:
        raise ValueError("closed_loop: track differs from the plant's track; pass the plant's road")
    if s0 is not None and _as_obs(s0).shape[0] != 1:
        raise ValueError(
            "closed_loop runs one lap; s0 must be a single state (use simulate for batches)"
        )
    if hasattr(policy, "mpc_failures"):
        policy.mpc_failures()  # count this lap only
    out = simulate(policy, plant, s0, n_steps, progress)
    failures = policy.mpc_failures() if hasattr(policy, "mpc_failures") else 0
    obs = out["obs"][0]
    n = obs.shape[0]
    sig = {name: obs[:, i] for i, name in enumerate(OBS_NAMES[:5])}
    return Trajectory(
        t=np.arange(n) * DT,
        **sig,
        delta=out["delta"][0],
        a_y=out["a_y"][0],
        action=out["action"][0],
        dt=DT,
        lane_width=plant.track.lane_width,
        steering_ratio=plant.steering_ratio,
        meta={
            "source": "closed_loop",
            "policy": getattr(policy, "kind", type(policy).__name__),
            "action_kind": policy.action,
            "plant": plant.name,
            "mpc_failures": int(failures),
        },
    )


# ---------------------------------------------------------------------- differentiable rollout
class _Simulation:
    """The plant's internal state of a batch rollout and the visited ``(s_t, a_t)``, written
    into arrays allocated once: ``states`` (B, T+1, nx) and ``actions`` (T, B, nu)."""

    def __init__(
        self, plant: Plant, model: MPCModel, obs0: np.ndarray, nx: int, n_steps: int
    ) -> None:
        self.plant, self.model, self.nx, self.n = plant, model, nx, n_steps
        self.state = plant.initial_state(obs0)
        first = plant.observe(self.state)[:, :nx]
        self.states = np.empty((first.shape[0], n_steps + 1, nx))
        self.states[:, 0] = first
        self.actions = np.empty((n_steps, first.shape[0], model.nu))
        self.valid = np.all(np.isfinite(first), axis=1)
        self.all_valid = bool(self.valid.all())
        self.t = 0
        stepper = getattr(plant, "stepper", None)  # a duck-typed plant may have none
        if stepper is None:
            action = model.action
            self._step = lambda state, u: plant.step(state, u, action)
        else:
            self._step = stepper(model.action, first.shape[0])

    def advance(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u`` (B, nu) at the current state; returns ``s_{t+1}`` (B, nx)."""
        t = self.t
        self.actions[t] = u
        self.state = self._step(self.state, u[:, 0])
        nxt = self.plant.observe(self.state)[:, : self.nx]
        finite = np.isfinite(nxt)
        if self.all_valid and finite.all():  # the usual case, in two array operations
            self.states[:, t + 1] = nxt
            self.t = t + 1
            return self.states[:, t + 1]
        self.valid &= finite.all(axis=1)
        self.all_valid = bool(self.valid.all())
        if self.all_valid:
            self.states[:, t + 1] = nxt
        else:  # a blown-up sample is frozen at its last finite state
            self.states[:, t + 1] = np.where(self.valid[:, None], nxt, self.states[:, t])
        self.t = t + 1
        return self.states[:, t + 1]

    def jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A_t, B_t)`` of the model at all visited ``(s_t, a_t)``, one batched call:
        (T, B, nx, nx), (T, B, nx, nu); zero for frozen samples (they get no gradient)."""
        T, B = self.t, self.states.shape[0]
        x = np.ascontiguousarray(self.states[:, :T].transpose(1, 0, 2)).reshape(T * B, self.nx)
        a, bu = self.model.jacobians(np.nan_to_num(x), self.actions[:T].reshape(T * B, -1))
        a, bu = a.reshape(T, B, self.nx, self.nx), bu.reshape(T, B, self.nx, -1)
        if not self.valid.all():
            keep = self.valid[None, :, None, None]
            a, bu = np.where(keep, a, 0.0), np.where(keep, bu, 0.0)
        return a, bu


class _Rollout(torch.autograd.Function):
    """``states = rollout(params)``: forward steps the plant (numpy) with the policy under
    ``no_grad``; backward is BPTT with the model's Jacobians (paper eq. 4, eq:bptt), evaluated batched
    over all steps:

    1. the policy once more on all visited states ``S`` (T*B, nx), its MPC replayed from the
       forward (:class:`_RecordedMPC`: the recorded ``u0`` and ``d u0 / d (x0, theta)``, no solve),
       which gives each sample's ``K_t = d a_t / d s_t`` in one backward;
    2. the adjoint ``lambda_t = g_t + lambda_{t+1} (A_t + B_t K_t)`` backwards in time
       (``g_t`` the loss's gradient of ``s_t``), and ``v_t = lambda_{t+1} B_t``;
    3. the parameters' gradient ``sum_t v_t d a_t / d params`` in one backward of step 1.
    """

    @staticmethod
    def forward(ctx: Any, run: "_Recording", *params: torch.Tensor) -> torch.Tensor:
        run.forward()
        ctx.run = run
        return torch.from_numpy(run.sim.states).to(run.dtype)

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[Any, ...]:
        return (None, *ctx.run.backward(g))


class _RecordedMPC(torch.nn.Module):
    """Stands in for a policy's ``MPCLayer`` during a differentiable rollout.

    ``record``: solves like the layer (same backend call, ``need_grad=True``, failures counted
    on the layer) and keeps ``u0`` with its per-sample gradient rows ``d u0 / d x0`` and
    ``d u0 / d theta`` (the backend's VJP of a unit seed; ``u0`` is scalar per sample, so any
    VJP is a multiple of it). ``replay``: returns the recorded ``u0`` of all steps at once and
    backpropagates through the recorded rows.
    """

    def __init__(self, layer: Any) -> None:
        super().__init__()
        object.__setattr__(self, "layer", layer)  # not a submodule: no double registration
        self.u0: list[np.ndarray] = []
        self.jx: list[np.ndarray] = []
        self.jth: list[np.ndarray] = []
        self.replaying = False
        self._seeds: dict[int, np.ndarray] = {}  # the unit seeds of the VJP, per batch size

    def __getattr__(self, name: str) -> Any:
        return getattr(object.__getattribute__(self, "layer"), name)

    def forward(self, x0: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        if theta.dim() == 1:
            theta = theta.expand(x0.shape[0], -1)
        if self.replaying:
            cat = lambda xs: torch.from_numpy(np.concatenate(xs)).to(x0.dtype)  # noqa: E731
            return _Replay.apply(x0, theta, cat(self.u0), cat(self.jx), cat(self.jth))
        layer = self.layer
        if x0.dim() != 2 or x0.shape[1] != layer.nx or theta.shape != (x0.shape[0], layer.n_theta):
            return layer(x0, theta)  # the layer's own error message
        x0_np = x0.detach().cpu().double().numpy()
        th_np = theta.detach().cpu().double().numpy()
        if not (np.isfinite(x0_np).all() and np.isfinite(th_np).all()):
            return layer(x0, theta)  # raises with the samples named
        return torch.as_tensor(self.record(x0_np, th_np), dtype=x0.dtype, device=x0.device)

    def record(self, x0: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Solve for finite float64 ``x0`` (B, nx), ``theta`` (B, n_theta) and keep ``u0``
        (B, nu) with its gradient rows; returns ``u0``."""
        layer = self.layer
        u0, status, solver_ctx = layer.backend.solve(x0, theta, need_grad=True)
        layer._record(status)
        seed = self._seeds.get(len(u0))
        if seed is None:
            seed = self._seeds[len(u0)] = np.ones((len(u0), 1))
        jx, jth = layer.backend.vjp(solver_ctx, seed)
        self.u0.append(u0)
        self.jx.append(jx)
        self.jth.append(jth)
        return u0


class _Replay(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        x0: torch.Tensor,
        theta: torch.Tensor,
        u0: torch.Tensor,
        jx: torch.Tensor,
        jth: torch.Tensor,
    ) -> torch.Tensor:
        ctx.save_for_backward(jx, jth)
        return u0

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[Any, ...]:
        jx, jth = ctx.saved_tensors
        return g * jx, g * jth, None, None, None


class _Recording:
    """One differentiable rollout: the forward loop and its backward (see :class:`_Rollout`)."""

    def __init__(
        self,
        policy: Any,
        plant: Plant,
        model: MPCModel,
        obs0: np.ndarray,
        n_steps: int,
        params: list[torch.Tensor],
        dtype: torch.dtype,
        record: bool = True,
    ) -> None:
        self.policy, self.params, self.dtype = policy, params, dtype
        self.sim = _Simulation(plant, model, obs0, policy.nx, n_steps)
        layer = getattr(policy, "mpc", None)
        self.mpc = _RecordedMPC(layer) if record and isinstance(layer, torch.nn.Module) else None

    @contextlib.contextmanager
    def _swapped(self) -> Iterator[None]:
        """Context in which ``policy.mpc`` is the recorder (restored on exit)."""
        if self.mpc is None:
            yield
            return
        layer = self.policy.mpc
        self.policy.mpc = self.mpc
        try:
            yield
        finally:
            self.policy.mpc = layer

    def forward(self) -> None:
        sim, policy, dtype = self.sim, self.policy, self.dtype
        act = numpy_step(policy, sim.states.shape[0], self.mpc)
        self.step = act
        # no_grad, not inference mode: a backend may differentiate inside its solve (the qp
        # backend's torch engine builds its condensing graph under enable_grad)
        with torch.no_grad(), self._swapped():
            if act is not None:  # the same numbers without a torch op per layer
                s_np = np.ascontiguousarray(sim.states[:, 0])
                for _ in range(sim.n):
                    s_np = np.ascontiguousarray(sim.advance(act(s_np)))
                return
            s = torch.from_numpy(sim.states[:, 0].copy()).to(dtype)
            for _ in range(sim.n):
                a = policy(s).detach().cpu().double().numpy()
                s = torch.from_numpy(sim.advance(a).copy()).to(dtype)

    def backward(self, g: torch.Tensor) -> list[torch.Tensor | None]:
        sim, policy = self.sim, self.policy
        T, B, nx = sim.t, sim.states.shape[0], sim.nx
        a_jac, b_jac = sim.jacobians()
        # 1. the policy on all visited states, its MPC replayed: K_t = d a_t / d s_t
        S = (
            torch.from_numpy(
                np.ascontiguousarray(sim.states[:, :T].transpose(1, 0, 2)).reshape(T * B, nx)
            )
            .to(self.dtype)
            .requires_grad_(True)
        )
        if self.mpc is not None:
            self.mpc.replaying = True
        try:
            with torch.enable_grad(), self._swapped():
                step = getattr(self, "step", None)
                if isinstance(step, _FeatureStep) and step.replays():
                    u, k_np = step.replay(S)
                else:
                    u = policy(S)
                    (k_t,) = torch.autograd.grad(u.sum(), S, retain_graph=True)
                    k_np = k_t.detach().cpu().double().numpy()
        finally:
            if self.mpc is not None:
                self.mpc.replaying = False
        k = k_np.reshape(T, B, 1, nx)
        # 2. the adjoint backwards in time, lambda_t = g_t + lambda_{t+1} M_t
        g_np = g.detach().cpu().double().numpy()  # (B, T+1, nx)
        m = a_jac + b_jac @ k  # (T, B, nx, nx)
        lam_next = np.empty((T, B, 1, nx))  # lambda_{t+1}
        lam = g_np[:, T][:, None, :]
        for t in range(T - 1, -1, -1):
            lam_next[t] = lam
            lam = g_np[:, t][:, None, :] + lam @ m[t]
        v = (lam_next @ b_jac).reshape(T * B, -1)  # dL/da_t
        # 3. the parameters' gradient through the policy on all steps
        grads = torch.autograd.grad(
            u, self.params, torch.from_numpy(v).to(u.dtype), allow_unused=True
        )
        return list(grads)


class _FeatureStep:
    """What the numpy steps of the two policies with a network share (paper sec. 4.5): the
    check of the states, chi of every step kept for the backward's replay, and the features'
    part of ``K = d u / d s`` there, from the C VJP
    (:meth:`mpcil.features_c.CompiledFeatures.vjp`, used where :meth:`replays`)."""

    def __init__(self, policy: Any, feats: Any, batch: int) -> None:
        from mpcil.policies.base import Policy

        self.policy, self.compiled_features = policy, feats
        self.chis: list[np.ndarray] = []
        self.shape = (batch, policy.nx)
        self.plain_check = type(policy).check_states is Policy.check_states  # a shape check

    def check(self, s: np.ndarray) -> None:
        """The policy's check of the states (skipped where it is the shape the step has)."""
        if not (self.plain_check and s.shape == self.shape):
            self.policy.check_states(torch.from_numpy(s))

    def replays(self) -> bool:
        """Can the step's ``replay`` stand in for the policy in the backward (the features'
        VJP in C equals autograd's)?"""
        feats = self.compiled_features
        return feats is not None and bool(self.chis) and feats.vjp_agrees_with_torch()

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """The backward's step 1 on all visited ``states``: ``(u, K)`` (each policy's own)."""
        raise NotImplementedError

    def recorded_chi(self, dtype: torch.dtype) -> torch.Tensor:
        """chi of all steps (T*B, 9), as the forward computed it: the leaf of the replay."""
        return torch.from_numpy(np.concatenate(self.chis)).to(dtype).requires_grad_(True)

    def features_vjp(self, states: torch.Tensor, g_chi: torch.Tensor) -> np.ndarray:
        """``d sum(g_chi * chi(states)) / d states`` (T*B, nx): the C VJP in the columns chi
        reads (sigma, d, phi), zero in the others. Autograd adds ``0.0`` to every column on
        top (it sums the zero-filled gradients of the features' two slices of ``states``)."""
        s_np = states.detach().numpy()
        out = np.zeros(s_np.shape)
        out[:, 2:5] = self.compiled_features.vjp(s_np, g_chi.numpy())
        return out


class _SetpointStep(_FeatureStep):
    """One forward step of an NN-MPC policy (:class:`mpcil.policies.nnmpc.NNMPCPolicy`) in
    numpy: the features in one C call (:class:`mpcil.features_c.CompiledFeatures`, else
    :func:`mpcil.features.features_numpy`), the setpoint network and its scale in one C call
    (:class:`mpcil.mlp_c.CompiledMLP`, else torch), ``theta = (d_bar, phi_bar, log W_u)`` and
    the recorder's solve (paper sec. 3.3). The numbers of ``policy(s)`` to rounding."""

    def __init__(self, policy: Any, net: Any, feats: Any, mpc: "_RecordedMPC", batch: int) -> None:
        from mpcil.features import features_numpy

        super().__init__(policy, feats, batch)
        self.mpc = mpc
        self.forward_net = net if net is not None else _torch_net(policy)
        if feats is not None:
            self.features = feats
        else:
            self.features = lambda s: features_numpy(s, policy.track)
        self.theta = np.empty((batch, 3))
        self.log_w_u = policy.log_w_u.detach().numpy()  # a view: the value of this rollout
        # both in C: the features written into the network's input, the parameters bound once
        self.fused = None
        if feats is not None and net is not None:
            x, run_net = net.prepared(batch)
            self.fused = (x, feats.prepared(batch, x), run_net)
        self.path = f"{'C' if feats is not None else 'numpy'} features, " + (
            "C network" if net is not None else "torch network"
        )
        """What computes the step (the bench reports it)."""

    def __call__(self, s: np.ndarray) -> np.ndarray:
        self.check(s)
        if self.fused is not None:
            x, run_features, run_net = self.fused
            run_features(s)
            self.chis.append(x.copy())
            self.theta[:, :2] = run_net()
        else:
            chi = self.features(s)
            self.chis.append(chi.copy())
            self.theta[:, :2] = self.forward_net(chi)
        self.theta[:, 2] = self.log_w_u[0]
        if not np.isfinite(self.theta).all():
            self.mpc.layer(torch.from_numpy(s), torch.from_numpy(self.theta))  # raises
        return self.mpc.record(s, self.theta)

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """The backward's step 1 for all visited ``states`` (T*B, nx), in the recorder's replay
        mode: ``u = policy(states)`` with the graph from the network's inputs on (chi as
        recorded by the forward: the same numbers :func:`mpcil.features.features` gives), and
        ``K = d sum(u) / d states`` (T*B, nx) as autograd computes it through the features,
        whose part is :meth:`features_vjp`. Autograd sums three gradients into ``states``: the
        MPC's ``d u0 / d x0`` and the zero-filled ones of the two slices of the features
        (columns 2 and 3-4); every column of that sum has at most two nonzero terms and one
        zero, so ``(jx + f) + 0.0`` rounds as it does."""
        policy = self.policy
        chi = self.recorded_chi(states.dtype)
        scale = cast(torch.Tensor, policy.setpoint_scale)
        sp = policy.net(chi) * scale.to(states.dtype)  # NNMPCPolicy.setpoints
        log_w_u = policy.log_w_u.to(states.dtype).expand(states.shape[0], 1)
        u = policy.mpc(states, torch.cat([sp, log_w_u], dim=1))  # NNMPCPolicy.forward
        g_x0, g_chi = torch.autograd.grad(u.sum(), (states, chi), retain_graph=True)
        return u, (g_x0.numpy() + self.features_vjp(states, g_chi)) + 0.0


class _FeatureNetStep(_FeatureStep):
    """One forward step of the NN policy (:class:`mpcil.policies.nn.NNPolicy`) in numpy: the
    features in C written into the input of its network, the whole network and the action
    scale in C (:class:`mpcil.mlp_c.CompiledMLP`), the ops of ``policy(s)`` (paper sec. 4.5)
    to rounding."""

    def __init__(self, policy: Any, net: Any, feats: Any, batch: int) -> None:
        from mpcil.policies.nn import ACTION_SCALE

        super().__init__(policy, feats, batch)
        self.x, self.run_net = net.prepared(batch)
        self.run_features = feats.prepared(batch, self.x)
        self.scale = ACTION_SCALE
        self.path = "C features, C network"
        """What computes the step (the bench reports it)."""

    def __call__(self, s: np.ndarray) -> np.ndarray:
        self.check(s)
        self.run_features(s)
        self.chis.append(self.x.copy())
        return self.run_net().copy()

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """The backward's step 1 for all visited ``states`` (T*B, nx): ``u = policy(states)``
        with the graph from the network's input on (chi as the forward recorded it), and
        ``K = d sum(u) / d states`` through the features (:meth:`features_vjp`). Autograd
        sums the zero-filled gradients of the features' two slices of ``states``, so every
        column is its one term plus ``0.0``."""
        chi = self.recorded_chi(states.dtype)
        u = self.scale * self.policy.net(chi)  # NNPolicy.forward
        (g_chi,) = torch.autograd.grad(u.sum(), chi, retain_graph=True)
        return u, self.features_vjp(states, g_chi) + 0.0


class _WeightsStep:
    """One forward step of an MPC policy (:class:`mpcil.policies.mpc.MPCPolicy`) in numpy: its
    shared theta for every sample and the recorder's solve (the numbers of ``policy(s)``)."""

    def __init__(self, policy: Any, mpc: "_RecordedMPC", batch: int) -> None:
        self.policy, self.mpc, self.batch = policy, mpc, batch
        self.path = "numpy theta"
        """What computes the step (the bench reports it)."""

    def __call__(self, s: np.ndarray) -> np.ndarray:
        theta = np.ascontiguousarray(
            np.broadcast_to(self.policy.theta.detach().numpy(), (self.batch, self.mpc.n_theta))
        )
        if not np.isfinite(theta).all():
            self.mpc.layer(torch.from_numpy(s), torch.from_numpy(theta))  # raises
        return self.mpc.record(s, theta)


def numpy_step(policy: Any, batch: int, mpc: "_RecordedMPC | None") -> Any:
    """``s (B, nx) -> u (B, 1)`` in numpy for the recorded forward loop of the built-in
    policies (float64 on the CPU, their own ``forward``; the MPC policies with their recorder
    ``mpc``), or None (the loop calls ``policy``). The compiled features and network are the
    path of record wherever they build; the step equals ``policy(s)`` to rounding.

    Args:
        policy: the policy being rolled out.
        batch: samples per step.
        mpc: the recorder standing in for the policy's MPC layer (None for the NN policy).

    Returns:
        The step, or None where the policy has no numpy step.
    """
    from mpcil.policies.mpc import MPCPolicy
    from mpcil.policies.nn import MLP, NNPolicy
    from mpcil.policies.nnmpc import NNMPCPolicy

    if not isinstance(policy, (MPCPolicy, NNMPCPolicy, NNPolicy)):
        return None
    if policy.param_dtype != torch.float64 or policy.device.type != "cpu":
        return None
    kind = type(policy)
    if isinstance(policy, NNPolicy):
        if kind.forward is not NNPolicy.forward or type(policy.net) is not MLP:
            return None
        return _nn_step(policy, batch)
    if mpc is None:
        return None
    if isinstance(policy, MPCPolicy) and kind.forward is MPCPolicy.forward:
        return _WeightsStep(policy, mpc, batch)
    if not (
        isinstance(policy, NNMPCPolicy)
        and kind.forward is NNMPCPolicy.forward
        and kind.setpoints is NNMPCPolicy.setpoints
        and type(policy.net) is MLP
    ):
        return None
    scale = cast(torch.Tensor, policy.setpoint_scale)  # a buffer of NNMPCPolicy
    net = _compiled_net(policy, scale.detach().numpy(), batch)
    feats = _compiled_features(policy.track, policy.nx)
    if feats is not None and not feats.agrees_with_torch(batch):
        feats = None
    return _SetpointStep(policy, net, feats, mpc, batch)


_COMPILED_NETS: "weakref.WeakKeyDictionary[Any, Any]" = weakref.WeakKeyDictionary()


def _compiled_net(policy: Any, out_scale: Any, batch: int) -> Any:
    """The C evaluator of ``out_scale * policy.net`` (kept per policy, rebuilt when the network's
    tensors change), or None without the library or where it does not agree with torch."""
    from mpcil import mlp_c

    if not mlp_c.available():
        return None
    net = _COMPILED_NETS.get(policy)
    if net is None or not net.bound_to(policy.net) or not np.array_equal(net.scale, out_scale):
        try:
            net = mlp_c.CompiledMLP(policy.net, out_scale)
        except ValueError:
            return None
        _COMPILED_NETS[policy] = net
    return net if net.agrees_with_torch(batch) else None


def _torch_net(policy: Any) -> Any:
    """``x -> setpoint_scale * policy.net(x)`` in torch, on numpy arrays (the fallback)."""
    scale = cast(torch.Tensor, policy.setpoint_scale)

    def run(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return (policy.net(torch.from_numpy(np.ascontiguousarray(x))) * scale).numpy()

    return run


def _nn_step(policy: Any, batch: int) -> "_FeatureNetStep | None":
    """The NN policy's numpy step, or None without the C features and network."""
    from mpcil.policies.nn import ACTION_SCALE

    net = _compiled_net(policy, ACTION_SCALE, batch)
    feats = _compiled_features(policy.track, policy.nx)
    if net is None or feats is None or not feats.agrees_with_torch(batch):
        return None
    return _FeatureNetStep(policy, net, feats, batch)


_COMPILED_FEATURES: dict[tuple[int, int], tuple[Track, Any]] = {}


def _compiled_features(track: Track, nx: int) -> Any:
    """The C features of ``track`` for ``nx``-column states (built once per road), or None
    where the C code does not take the road."""
    from mpcil.features_c import CompiledFeatures

    key = (id(track), nx)
    hit = _COMPILED_FEATURES.get(key)
    if hit is None or hit[0] is not track:
        if len(_COMPILED_FEATURES) > 64:
            _COMPILED_FEATURES.clear()
        try:
            compiled = CompiledFeatures(track, nx)
        except ValueError:
            compiled = None
        hit = _COMPILED_FEATURES[key] = (track, compiled)
    return hit[1]


def differentiable_rollout(
    policy: Any, plant: Plant, obs0: Any, n_steps: int, model: MPCModel | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll ``policy`` out on ``plant`` from observations ``obs0`` (B, 6) for ``n_steps``.

    Returns ``(states, valid)``: the policy states ``s_0 .. s_T`` as a tensor (B, T+1, nx) that
    backpropagates into the policy's parameters through time with the model's Jacobians, and a
    boolean mask (B,) of the samples that stayed finite (a sample whose plant state blew up is
    frozen at its last finite state and gets no gradient). The policy's actions must depend on
    each sample's own state only (true of every policy: one state in, one action out).
    """
    obs0 = _as_obs(obs0)
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if model is None:
        model = _model_for(policy, plant)
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    params = [p for p in policy.parameters() if p.requires_grad]
    differentiate = torch.is_grad_enabled() and bool(params)
    run = _Recording(policy, plant, model, obs0, int(n_steps), params, dtype, differentiate)
    if differentiate:
        states = _Rollout.apply(run, *params)
    else:
        run.forward()
        states = torch.from_numpy(run.sim.states).to(dtype)
    return states, torch.as_tensor(run.sim.valid)


def _model_for(policy: Any, plant: Plant) -> MPCModel:
    """The MPC model f used for the backward pass: the policy's own when it has an MPC, else
    the nominal model on the plant's road (built once and kept on the policy)."""
    mpc = getattr(policy, "mpc", None)
    if mpc is not None:
        return mpc.problem.model
    model = getattr(policy, "_backward_model", None)
    if model is None or model.track is not plant.track or model.v_x != plant.v_x:
        model = MPCModel(plant.track, policy.action, v_x=plant.v_x)
        policy._backward_model = model
    return model
