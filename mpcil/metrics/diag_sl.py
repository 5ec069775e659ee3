"""Diagnostics of the NN-MPC setpoint network (paper sec. 3.3, 4.5): what SL has learned.

SL trains the network ``g`` to predict the human's pose ``(d*, phi*)`` at ``t + N`` (the end of
the MPC horizon) as the setpoints ``(d_bar_t, phi_bar_t)``. On the held-out OL windows these
metrics compare that prediction with the simplest one, copying the current pose, and measure
how much the d setpoint follows the current d input: a gain ``d(d_bar)/d(d)`` near 1 means the
network copies its input, the signature of causal confusion (paper sec. 5, finding on 9.72 m).
``diag/sl_gain_d_cl`` is the same gain on the states the closed-loop lap visited: where it
differs from the held-out one, the lap took the network to states unlike the demonstrations'
(covariate shift), where it behaves otherwise.

Not applicable (NaN): policies without setpoints (``nn``, ``mpc``, ``human``) and contexts
without the held-out OL windows (a run rebuilt from artifacts by ``mpcil.recompute``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mpcil.core.trajectory import Trajectory
from mpcil.metrics.context import MetricContext
from mpcil.metrics.registry import register

if TYPE_CHECKING:
    from mpcil.policies.base import Policy

__all__ = ["r2_score", "SetpointData", "setpoint_data", "setpoint_gain", "rollout_states"]

NAN = float("nan")


def r2_score(pred: np.ndarray, target: np.ndarray) -> float:
    """Coefficient of determination ``1 - sum (y - y_hat)^2 / sum (y - mean y)^2``.

    Args:
        pred: predictions y_hat, any shape (flattened).
        target: targets y, as many samples.

    Returns:
        1 for a perfect predictor, 0 for predicting the mean, negative for worse; NaN when the
        target does not vary (or there are no samples).

    Raises:
        ValueError: ``pred`` and ``target`` of different sizes.
    """
    pred = np.asarray(pred, dtype=float).reshape(-1)
    target = np.asarray(target, dtype=float).reshape(-1)
    if pred.shape != target.shape:
        raise ValueError(f"r2_score: pred has {pred.size} samples but target {target.size}")
    if target.size == 0:
        return NAN
    ss_tot = float(np.sum((target - target.mean()) ** 2))
    if not ss_tot > 0:
        return NAN
    return 1.0 - float(np.sum((target - pred) ** 2)) / ss_tot


class SetpointData:
    """The valid steps of the held-out OL windows: states, targets and the policy's setpoints.

    Attributes:
        states: (n, nx) human states ``s*_t`` whose target ``t + N`` lies inside the lap.
        target: (n, 2) the human pose ``(d*, phi*)`` at ``t + N`` (the SL target).
        current: (n, 2) the current pose ``(d*_t, phi*_t)`` (the copy baseline).
        setpoints: (n, 2) the policy's ``(d_bar_t, phi_bar_t)``.
        d_column: column of d in ``states``.
    """

    def __init__(self, policy: Policy, ol_batch: Mapping[str, Any]) -> None:
        """Evaluate the policy's setpoints on the valid steps of ``ol_batch``.

        Args:
            policy: a policy with setpoints (SL, paper sec. 3.2): ``setpoints``, ``state_names``.
            ol_batch: the held-out OL windows: ``states``, ``pose`` and ``pose_valid``.
        """
        states = torch.as_tensor(ol_batch["states"])
        nx = states.shape[-1]
        valid = torch.as_tensor(ol_batch["pose_valid"]).reshape(-1).bool()
        self.states = states.reshape(-1, nx)[valid].to(policy.param_dtype)
        self.target = torch.as_tensor(ol_batch["pose"]).reshape(-1, 2)[valid].double().numpy()
        names = list(policy.state_names)
        self.d_column = names.index("d")
        cols = [self.d_column, names.index("phi")]
        self.current = self.states[:, cols].detach().double().numpy()
        with torch.no_grad():
            self.setpoints = policy.setpoints(self.states).double().numpy()


def setpoint_data(ctx: MetricContext) -> SetpointData | None:
    """The :class:`SetpointData` of the context, cached on it.

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The data, or None when not applicable (no policy with setpoints, or no valid SL target in
        the batch).
    """
    policy, batch = ctx.policy, ctx.ol_batch
    if policy is None or not getattr(policy, "has_setpoints", False):
        return None
    if batch is None or "pose" not in batch or "pose_valid" not in batch:
        return None
    if not bool(torch.as_tensor(batch["pose_valid"]).any()):
        return None
    cached = ctx.__dict__.get("_diag_setpoint_data")
    if cached is None:
        cached = ctx.__dict__["_diag_setpoint_data"] = SetpointData(policy, batch)
    return cached


def setpoint_gain(policy: Policy, states: torch.Tensor, column: int) -> float:
    """Mean over ``states`` of ``d(d_bar)/d(s[:, column])`` by autograd.

    Each sample's setpoint depends on its own state only, so one backward pass of the sum gives
    every sample's derivative.

    Args:
        policy: a policy with setpoints.
        states: states (n, nx) in the policy's dtype.
        column: the state column differentiated (that of d).

    Returns:
        The mean gain (dimensionless; ~1: the setpoint copies its input).
    """
    with torch.enable_grad():
        s = states.detach().clone().requires_grad_(True)
        d_bar = policy.setpoints(s)[:, 0]
        (grad,) = torch.autograd.grad(d_bar.sum(), s)
    return float(grad[:, column].double().mean())


@register("diag/sl_r2_d")
def sl_r2_d(ctx: MetricContext) -> float:
    """R^2 of the d setpoint d_bar_t against the human's d*_{t+N} on the held-out OL windows.

    How well SL's target is met (paper sec. 3.2).

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The R^2; NaN without setpoints.
    """
    data = setpoint_data(ctx)
    return NAN if data is None else r2_score(data.setpoints[:, 0], data.target[:, 0])


@register("diag/sl_r2_d_copy")
def sl_r2_d_copy(ctx: MetricContext) -> float:
    """R^2 of the copy baseline d*_t (the current d) against d*_{t+N}: what SL must beat.

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The R^2; NaN without setpoints.
    """
    data = setpoint_data(ctx)
    return NAN if data is None else r2_score(data.current[:, 0], data.target[:, 0])


@register("diag/sl_r2_phi")
def sl_r2_phi(ctx: MetricContext) -> float:
    """R^2 of the heading setpoint phi_bar_t against the human's phi*_{t+N} (held-out OL).

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The R^2; NaN without setpoints.
    """
    data = setpoint_data(ctx)
    return NAN if data is None else r2_score(data.setpoints[:, 1], data.target[:, 1])


@register("diag/sl_r2_phi_copy")
def sl_r2_phi_copy(ctx: MetricContext) -> float:
    """R^2 of the copy baseline phi*_t against phi*_{t+N} on the held-out OL windows.

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The R^2; NaN without setpoints.
    """
    data = setpoint_data(ctx)
    return NAN if data is None else r2_score(data.current[:, 1], data.target[:, 1])


@register("diag/sl_gain_d")
def sl_gain_d(ctx: MetricContext) -> float:
    """Mean gain d(d_bar)/d(d) of the setpoint network (autograd); ~1: it copies its input.

    On the held-out OL windows' states.

    Args:
        ctx: the row's policy and held-out OL batch.

    Returns:
        The gain; NaN without setpoints or when not finite.
    """
    data = setpoint_data(ctx)
    if data is None or ctx.policy is None:
        return NAN
    gain = setpoint_gain(ctx.policy, data.states, data.d_column)
    return gain if math.isfinite(gain) else NAN


def rollout_states(policy: Policy, rollouts: Iterable[Trajectory]) -> torch.Tensor:
    """The finite states ``(n, nx)`` of the closed-loop ``rollouts`` in the policy's columns.

    Args:
        policy: the policy (its ``state_names``).
        rollouts: trajectories with those signals.

    Returns:
        The states, rows with a non-finite value left out.
    """
    names = list(policy.state_names)
    rows = [np.stack([np.asarray(getattr(t, n), dtype=float) for n in names], 1) for t in rollouts]
    states = np.concatenate(rows) if rows else np.empty((0, len(names)))
    states = states[np.all(np.isfinite(states), axis=1)]
    return torch.as_tensor(states, dtype=getattr(policy, "param_dtype", torch.float64))


@register("diag/sl_gain_d_cl")
def sl_gain_d_cl(ctx: MetricContext) -> float:
    """diag/sl_gain_d on the closed-loop lap's (finite) states instead of the held-out OL
    windows: the gain where the policy actually drove.

    Args:
        ctx: the row's policy and rollouts.

    Returns:
        The gain; NaN without setpoints, finite states or a finite gain.
    """
    policy = ctx.policy
    if policy is None or not getattr(policy, "has_setpoints", False):
        return NAN
    states = rollout_states(policy, ctx.rollouts)
    if states.shape[0] == 0:
        return NAN
    gain = setpoint_gain(policy, states, list(policy.state_names).index("d"))
    return gain if math.isfinite(gain) else NAN
