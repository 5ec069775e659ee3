"""Closed-loop simulation of a policy on a plant, plain or differentiable (paper sec. 3.4, 4.4).

- :func:`closed_loop`: one lap for evaluation, from ``s0 = 0`` (centreline, sigma 0, at rest
  laterally) to the road's end, recorded as a :class:`mpcil.core.trajectory.Trajectory`.
- :func:`simulate`: the same loop for a batch of start states, no autograd graph.
- :func:`differentiable_rollout`: the rollout that state cloning backpropagates through. Forward
  steps the black-box plant (numpy); backward multiplies by the MPC model's Jacobians
  ``A = df/dx``, ``B = df/du`` at the visited ``(s_t, a_t)`` (paper eq. 4, eq:bptt). The policy state
  is the MPC model state (``mpcil.core.model.state_names(action)``): the first 5 observation columns
  for ``action="delta"`` and all 6 (delta included, integrated exactly by both) for
  ``"delta_rate"``. The forward loop builds no graph; the backward is batched over all the
  steps (the model's Jacobians in one call, the policy replayed once on all visited states, the
  adjoint recursion in numpy), see :class:`_Rollout`. A policy may step the forward loop in
  numpy through its own hook (:meth:`mpcil.policies.Policy.numpy_step`, the contract
  :class:`mpcil.policies.fast_step.NumpyStep`); the rollout asks for it without knowing the
  policy's class. The built-in policies' steps run no torch operation per step (the features
  and networks in C: :mod:`mpcil.core.features_c`, :mod:`mpcil.policies.mlp_c`), and the NN-MPC and NN
  backwards replay the network from the recorded features, their VJP in C
  (:meth:`mpcil.policies.nnmpc.SetpointStep.replay`,
  :meth:`mpcil.policies.nn.FeatureNetStep.replay`).

A car that leaves the road keeps going (the paper's off-road rows report d of -153 m), so the
metrics always see a whole lap.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt
import torch

from mpcil.core.model import MPCModel
from mpcil.core.track import Track
from mpcil.core.trajectory import Trajectory
from mpcil.core.vehicle import DT
from mpcil.mpc.recorded import RecordedMPC
from mpcil.plants.base import OBS_NAMES, Plant

if TYPE_CHECKING:
    from mpcil.mpc.layer import MPCLayer
    from mpcil.policies.base import Policy
    from mpcil.policies.fast_step import NumpyStep


def row_laps(policy: Policy, plant: Plant, progress: bool = False) -> list[Trajectory]:
    """A row's closed-loop data (paper sec. 4.4): the policy's own laps if it brings them
    (:meth:`mpcil.policies.Policy.own_laps`, the Human row), else one lap on ``plant`` from the
    centreline, ``s0 = 0``.

    Args:
        policy: the trained policy.
        plant: the black-box simulator to drive.
        progress: show a progress bar.

    Returns:
        One :class:`mpcil.core.trajectory.Trajectory` per lap.
    """
    own = policy.own_laps()
    return list(own) if own is not None else [closed_loop(policy, plant, progress=progress)]


def lap_steps(track: Track, v_x: float, sigma0: float = 0.0, dt: float = DT) -> int:
    """Steps from ``sigma0`` to the road's end: ``round((length - sigma0) / (v_x dt))``.

    Args:
        track: the road.
        v_x: longitudinal speed (m/s).
        sigma0: start arc length (m).
        dt: sampling time (s).

    Returns:
        The number of steps of one lap, >= 1.

    Raises:
        ValueError: ``sigma0`` is at or past the road's end.
    """
    n = int(round((track.length - sigma0) / (v_x * dt)))
    if n < 1:
        raise ValueError(f"start sigma0={sigma0} m is at or past the road's end ({track.length} m)")
    return n


def _as_obs(s0: npt.ArrayLike | torch.Tensor | None, n_batch: int | None = None) -> np.ndarray:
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
    policy: Policy,
    plant: Plant,
    s0: npt.ArrayLike | torch.Tensor | None = None,
    n_steps: int | None = None,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """Run ``policy`` on ``plant`` from ``s0`` for ``n_steps`` steps, a batch of laps at once.

    Args:
        policy: the policy (``u = policy(s)`` on its ``nx`` state columns).
        plant: the black-box simulator.
        s0: start states (B, 5 or 6) ``(beta, yaw_rate, sigma, d, phi[, delta])``; None: one
            lap from rest at the road's start.
        n_steps: steps to run; None: until the road's end from the smallest start sigma
            (:func:`lap_steps`).
        progress: show a progress bar.

    Returns:
        Arrays ``obs`` (B, T, 6) at the sampling instants ``t = 0 .. T-1``, ``action`` (B, T)
        applied over ``[t, t+1)``, ``a_y`` (B, T, m/s^2) from the plant's dynamics at ``t`` and
        ``delta`` (B, T, rad), the commanded road-wheel angle over ``[t, t+1)`` (for
        ``delta_rate``: the angle at ``t``, from which the command ramps).

    Raises:
        ValueError: a bad ``s0`` (columns, non-finite values) or ``n_steps < 1``.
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
    policy: Policy,
    plant: Plant,
    track: Track | None = None,
    s0: npt.ArrayLike | torch.Tensor | None = None,
    n_steps: int | None = None,
    progress: bool = False,
) -> Trajectory:
    """One closed-loop lap of ``policy`` on ``plant`` (paper sec. 4.4: ``s_0 = 0``).

    Args:
        policy: a :class:`mpcil.policies.Policy` (any module ``u = policy(s)`` with ``action``,
            ``nx`` and ``kind``).
        plant: the black-box simulator; its track is used unless ``track`` is given (they must
            be the same road).
        track: the plant's road, or None.
        s0: start state, 5 or 6 values ``(beta, yaw_rate, sigma, d, phi[, delta])``; default 0.
        n_steps: default: until the road's end, ``round((length - sigma0) / (v_x dt))``.
        progress: show a progress bar.

    Returns:
        The lap as a :class:`mpcil.core.trajectory.Trajectory` sampled every ``DT``; its
        ``meta`` holds the policy kind and the lap's MPC solve failures.

    Raises:
        ValueError: ``track`` is not the plant's, or ``s0`` holds more than one state.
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
       forward (:class:`RecordedMPC`: the recorded ``u0`` and ``d u0 / d (x0, theta)``, no solve),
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


class _Recording:
    """One differentiable rollout: the forward loop and its backward (see :class:`_Rollout`)."""

    def __init__(
        self,
        policy: Policy,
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
        self.mpc = (
            RecordedMPC(cast("MPCLayer", layer))
            if record and isinstance(layer, torch.nn.Module)
            else None
        )

    @contextlib.contextmanager
    def _swapped(self) -> Iterator[None]:
        """Context in which ``policy.mpc`` is the recorder (restored on exit)."""
        if self.mpc is None:
            yield
            return
        layer = self.policy.mpc
        setattr(self.policy, "mpc", self.mpc)  # the recorder stands in for the layer it wraps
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
                if step is not None and step.replays():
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


def numpy_step(policy: Policy, batch: int, mpc: RecordedMPC | None) -> NumpyStep | None:
    """The policy's numpy step for the recorded forward loop: what its ``numpy_step`` hook
    returns (:meth:`mpcil.policies.Policy.numpy_step`), or None for a policy without the hook
    (the loop then calls ``policy``). The rollout knows no policy class; the built-in policies
    give theirs for float64 on the CPU with their own ``forward``.

    Args:
        policy: the policy being rolled out.
        batch: samples per step.
        mpc: the recorder standing in for the policy's MPC layer (None without one).

    Returns:
        The step (:class:`mpcil.policies.fast_step.NumpyStep`), or None.
    """
    hook = getattr(policy, "numpy_step", None)
    return None if hook is None else hook(batch, mpc)


def differentiable_rollout(
    policy: Policy, plant: Plant, obs0: npt.ArrayLike, n_steps: int, model: MPCModel | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll ``policy`` out on ``plant`` from observations ``obs0`` for ``n_steps``, differentiably
    (state cloning, paper sec. 3.4 and eq. 4 [eq:bptt]).

    The forward pass steps the black-box plant; the backward pass propagates through time with
    the Jacobians of the model f (``model``). The policy's actions must depend on each sample's own
    state only (true of every policy: one state in, one action out).

    Args:
        policy: the policy whose parameters receive the gradient.
        plant: the black-box simulator.
        obs0: start observations (B, 6).
        n_steps: steps T >= 1.
        model: the model f of the backward pass; None: the policy's MPC model, else the nominal
            model on the plant's road.

    Returns:
        ``(states, valid)``: the policy states ``s_0 .. s_T`` as a tensor (B, T+1, nx) that
        backpropagates into the policy's parameters, and a boolean mask (B,) of the samples that
        stayed finite (a sample whose plant state blew up is frozen at its last finite state and
        gets no gradient).

    Raises:
        ValueError: bad ``obs0`` or ``n_steps < 1``.
    """
    obs0 = _as_obs(obs0)
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if model is None:
        model = _model_for(policy, plant)
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    params: list[torch.Tensor] = [p for p in policy.parameters() if p.requires_grad]
    differentiate = torch.is_grad_enabled() and bool(params)
    run = _Recording(policy, plant, model, obs0, int(n_steps), params, dtype, differentiate)
    if differentiate:
        states = _Rollout.apply(run, *params)
    else:
        run.forward()
        states = torch.from_numpy(run.sim.states).to(dtype)
    return states, torch.as_tensor(run.sim.valid)


def _model_for(policy: Policy, plant: Plant) -> MPCModel:
    """The MPC model f used for the backward pass: the policy's own when it has an MPC, else
    the nominal model on the plant's road (built once and kept on the policy)."""
    mpc = getattr(policy, "mpc", None)
    if mpc is not None:
        return mpc.problem.model
    model = getattr(policy, "_backward_model", None)
    if model is None or model.track is not plant.track or model.v_x != plant.v_x:
        model = MPCModel(plant.track, policy.action, v_x=plant.v_x)
        setattr(policy, "_backward_model", model)  # kept on the policy, not its state_dict
    return model
