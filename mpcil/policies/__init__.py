"""Policies (group ``policy``): ``nn``, ``mpc``, ``nnmpc`` and the ``human`` replay."""

from __future__ import annotations

from typing import Any

from mpcil.core.track import Track
from mpcil.policies.base import PROBLEM_KEYS, Policy
from mpcil.policies.fast_step import NumpyStep
from mpcil.policies.human import HumanPolicy
from mpcil.policies.mpc import MPCPolicy
from mpcil.policies.nn import HIDDEN, NNPolicy
from mpcil.policies.nnmpc import NNMPCPolicy

POLICIES = {"nn": NNPolicy, "mpc": MPCPolicy, "nnmpc": NNMPCPolicy, "human": HumanPolicy}
DEFAULT_LR = {"nn": 1e-4, "mpc": 1e-2, "nnmpc": 1e-4}


def make_policy(
    kind: str,
    track: Track,
    action: str = "delta",
    d_la: float = 30.0,
    backend: str = "qp",
    lr: float | None = None,
    seed: int = 0,
    demos: Any = None,
    mpc_lr: float = 1e-2,
    hidden: tuple[int, ...] = HIDDEN,
    **mpc_options: Any,
) -> Policy:
    """Build a policy (float64) of paper sec. 4.5: NN, MPC or hierarchical NN-MPC (sec. 3.3).

    Args:
        kind: ``nn``, ``mpc``, ``nnmpc`` or ``human``.
        track: the road (features and the MPC's curvature).
        action: ``delta`` or ``delta_rate`` (``nn`` accepts only ``delta``).
        d_la: MPC lookahead (m); ignored by ``nn`` and ``human``.
        backend: MPC backend ``qp`` or ``casadi`` (``mpc``, ``nnmpc``).
        lr: Adam learning rate of the main parameters (NN weights; theta for ``mpc``); default
            1e-4 for NN weights and 1e-2 for ``mpc`` (paper sec. 4.5).
        seed: NN initialisation seed.
        demos: the demonstrations (``human`` only).
        mpc_lr: learning rate of NN-MPC's log W_u (learned in SC).
        hidden: hidden layer sizes of the NN (``nn``, ``nnmpc``; paper: 64, 32, 16).
        **mpc_options: passed to :class:`mpcil.mpc.MPCLayer`.

    Returns:
        The policy, a :class:`mpcil.policies.Policy` (a LightningModule).

    Raises:
        ValueError: an unknown kind, an action the policy does not support, or MPC options
            given to ``nn``.
    """
    if kind not in POLICIES:
        raise ValueError(f"unknown policy {kind!r}; accepted: {', '.join(POLICIES)}")
    if kind == "human":
        return HumanPolicy(demos, action)
    lr = DEFAULT_LR[kind] if lr is None else float(lr)
    if kind == "nn":
        if mpc_options:
            raise ValueError(f"policy=nn takes no MPC options, got {sorted(mpc_options)}")
        return NNPolicy(track, action, lr=lr, seed=seed, hidden=tuple(hidden))
    mpc = _mpc_node(backend, mpc_options)
    if kind == "mpc":
        return MPCPolicy(track, action, d_la, backend=backend, lr=lr, mpc=mpc)
    return NNMPCPolicy(
        track,
        action,
        d_la,
        backend=backend,
        lr=lr,
        mpc_lr=mpc_lr,
        seed=seed,
        hidden=tuple(hidden),
        mpc=mpc,
    )


def _mpc_node(backend: str, options: dict[str, Any]) -> dict[str, Any]:
    """Loose MPC layer options as the ``mpc`` config node: problem keys at the top, the rest
    under the backend's name."""
    node: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in options.items():
        if key in PROBLEM_KEYS:
            node[key] = value
        elif key == "params":
            node["vehicle"] = value
        else:
            rest[key] = value
    if rest:
        node[backend] = rest
    return node


__all__ = [
    "POLICIES",
    "HumanPolicy",
    "MPCPolicy",
    "NNMPCPolicy",
    "NNPolicy",
    "NumpyStep",
    "Policy",
    "make_policy",
]
