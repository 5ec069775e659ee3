"""Diagnostics of the MPC part of a policy (paper sec. 4.3, 4.5): is theta converged, and how
often does the closed loop run into the MPC's bounds?

- ``diag/theta_change``: the norm ``||theta(E) - theta(E - k)||_2`` of the learned MPC
  parameters over the last ``k = min(5, E)`` of the ``E`` epochs of a stage (``theta(0)``: at the
  stage's start), in theta's own units (log weights, and m for ``d_bar``). 0: converged; of the
  order of the whole stage's change: still moving. It is the last stage that learned theta;
  ``diag/theta_change_stage_<stage>`` gives every trained stage (NaN where theta was fixed,
  e.g. NN-MPC's ``log W_u`` in SL and BC). NaN for rows that learned no MPC parameter.
- ``diag/saturated_fraction``: the share of closed-loop steps whose applied control is at the
  MPC's box ``|u| <= u_max`` or, for ``action=delta_rate``, whose steering angle is at the MPC's
  angle bound ``|delta| <= delta_max``. NaN for policies without an MPC (``nn``, ``human``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpcil.metrics.context import MetricContext
from mpcil.metrics.registry import register

__all__ = ["THETA_CHANGE_EPOCHS", "SATURATION_RTOL", "theta_change", "saturated_steps"]

NAN = float("nan")
THETA_CHANGE_EPOCHS = 5
"""k: epochs over which theta's last change is measured (fewer if the stage ran fewer)."""
SATURATION_RTOL = 1e-3
"""A control counts as saturated when ``|u| >= (1 - SATURATION_RTOL) u_max`` (solver accuracy)."""


def theta_change(values: Sequence[Sequence[float]], k: int = THETA_CHANGE_EPOCHS) -> float:
    """How much theta moved over the last ``k`` epochs:
    ``||values[-1] - values[-1 - min(k, E)]||_2``.

    Args:
        values: the ``E + 1`` snapshots of theta (before the first epoch and after each).
        k: epochs of the lag.

    Returns:
        The Euclidean norm of the change; NaN with fewer than two snapshots.

    Raises:
        ValueError: ``k`` is not a positive integer.
    """
    if int(k) != k or k < 1:
        raise ValueError(f"theta_change: k={k!r} must be a positive number of epochs")
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < 2:
        return NAN
    lag = min(int(k), arr.shape[0] - 1)
    return float(np.linalg.norm(arr[-1] - arr[-1 - lag]))


def _theta_records(ctx: MetricContext) -> list[Mapping[str, Any]]:
    training = ctx.training
    return list((training or {}).get("theta") or [])


@register("diag/theta_change")
def theta_change_metric(ctx: MetricContext) -> float:
    """||theta(last) - theta(last - 5 epochs)||, last stage that learned the MPC's theta.

    ~0: converged; comparable to the stage's whole change: still moving (paper sec. 4.5).

    Args:
        ctx: the row's training record (``ctx.training["theta"]``).

    Returns:
        The change (units of theta); NaN when no stage learned theta.
    """
    learned = [r for r in _theta_records(ctx) if r.get("learned")]
    return theta_change(learned[-1]["values"]) if learned else NAN


def _stage_key(name: str) -> str:
    return re.sub(r"[^a-z0-9_]", "_", str(name).lower()) or "stage"


@register("diag/theta_change_stage")
def theta_change_stage(ctx: MetricContext) -> float | dict[str, float]:
    """diag/theta_change of every trained stage (NaN where theta was fixed); NaN untrained.

    Args:
        ctx: the row's training record.

    Returns:
        ``{stage: change}`` (NaN where theta was fixed), or NaN for an untrained row.
    """
    records = _theta_records(ctx)
    if not records:
        return NAN
    return {
        _stage_key(r["stage"]): theta_change(r["values"]) if r.get("learned") else NAN
        for r in records
    }


def saturated_steps(
    action: np.ndarray,
    delta: np.ndarray,
    u_max: float,
    delta_max: float | None = None,
    rtol: float = SATURATION_RTOL,
) -> tuple[int, int]:
    """Steps whose control sits at its bound: finite ``action`` and
    ``|action| >= (1 - rtol) u_max`` or (``delta_max`` given) ``|delta| >= (1 - rtol) delta_max``.

    Args:
        action: the applied controls (T,).
        delta: the road-wheel angles (T,, rad).
        u_max: the control's bound (rad or rad/s).
        delta_max: the angle's bound (rad) for ``delta_rate``; None: not checked.
        rtol: relative tolerance of "at the bound" (solver accuracy).

    Returns:
        ``(saturated, steps)``: saturated steps and finite steps.

    Raises:
        ValueError: ``action`` and ``delta`` of different sizes, or a bound <= 0.
    """
    u = np.asarray(action, dtype=float).reshape(-1)
    d = np.asarray(delta, dtype=float).reshape(-1)
    if u.shape != d.shape:
        raise ValueError(f"saturated_steps: {u.size} actions but {d.size} steering angles")
    if not (u_max > 0 and (delta_max is None or delta_max > 0)):
        raise ValueError(f"saturated_steps: bounds must be > 0, got {u_max}, {delta_max}")
    ok = np.isfinite(u)
    hit = np.abs(u) >= (1.0 - rtol) * u_max
    if delta_max is not None:
        hit |= np.abs(d) >= (1.0 - rtol) * delta_max
    return int(np.sum(hit & ok)), int(np.sum(ok))


@register("diag/saturated_fraction")
def saturated_fraction(ctx: MetricContext) -> float:
    """Share of closed-loop steps with the control (or delta_rate's angle) at the MPC's bound.

    How often the MPC's physical boxes (paper sec. 4.3) shape the drive rather than its cost.

    Args:
        ctx: the row's rollouts and policy (its MPC's limits).

    Returns:
        The share in [0, 1]; NaN for a policy without an MPC or without recorded actions.
    """
    problem = getattr(getattr(ctx.policy, "mpc", None), "problem", None)
    if problem is None:
        return NAN
    delta_max = problem.limits.delta if problem.action == "delta_rate" else None
    hits = steps = 0
    for traj in ctx.rollouts:
        if traj.action is None:
            continue
        h, n = saturated_steps(traj.action, traj.delta, problem.u_max, delta_max)
        hits, steps = hits + h, steps + n
    return hits / steps if steps else NAN
