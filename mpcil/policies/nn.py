"""``policy=nn``: the neural-network baseline (paper sec. 4.5).

chi (9 features, :mod:`mpcil.core.features`) -> 4 dense layers with hidden sizes 64, 32, 16 and ReLU
-> the steering angle. The network's output is multiplied by a fixed ``ACTION_SCALE`` so that
it works with numbers of order one (lane keeping on the paper road needs ~0.01 rad).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from mpcil.core.features import N_FEATURES, features
from mpcil.core.track import Track
from mpcil.policies.base import Policy
from mpcil.policies.fast_step import (
    FeatureStep,
    NumpyStep,
    compiled_features,
    compiled_mlp,
    runs_in_numpy,
)

if TYPE_CHECKING:
    from mpcil.core.features_c import CompiledFeatures
    from mpcil.mpc.recorded import RecordedMPC
    from mpcil.policies.mlp_c import CompiledMLP

HIDDEN: tuple[int, ...] = (64, 32, 16)
ACTION_SCALE: float = 0.01
"""Road-wheel angle (rad) of a unit network output: about the steady-state steering of the paper
road's tightest curve (wheelbase x kappa plus understeer, 2.63 m x 1/330 m + 0.0024 rad)."""


class MLP(nn.Module):
    """Dense layers with ReLU between them. ``forward`` calls the functional ops directly:
    rollouts evaluate it once per time step on tiny batches, where module-call overhead would
    cost as much as the arithmetic."""

    def __init__(self, sizes: tuple[int, ...]) -> None:
        """Linear layers ``sizes[0] -> sizes[1] -> ... -> sizes[-1]``.

        Args:
            sizes: layer widths, input first.
        """
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the layers.

        Args:
            x: inputs (B, sizes[0]).

        Returns:
            Outputs (B, sizes[-1]).
        """
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            lin = cast(nn.Linear, layer)  # ModuleList is not generic: its items are Modules
            x = F.linear(x, lin.weight, lin.bias)
            if i < last:
                x = F.relu(x)
        return x


def check_hidden(hidden: object) -> tuple[int, ...]:
    """Validate hidden layer sizes (paper: 64, 32, 16).

    Args:
        hidden: a non-empty list or tuple of integers >= 1.

    Returns:
        The sizes as a tuple of ints.

    Raises:
        ValueError: anything else.
    """
    sizes = tuple(hidden) if isinstance(hidden, (list, tuple)) else ()
    if not sizes or any(isinstance(h, bool) or int(h) != h or h < 1 for h in sizes):
        raise ValueError(
            f"hidden={list(hidden) if isinstance(hidden, (list, tuple)) else hidden!r}"
            " must be a non-empty list of layer sizes >= 1, e.g. [64, 32, 16]"
        )
    return tuple(int(h) for h in sizes)


MAX_PARAMS = 10_000_000
"""Most trainable parameters a policy network may have by default (80 MB of float64 weights,
about four times that while training with Adam); the paper's 9-64-32-16-1 network has 3,265.
The app's value is ``limits.policy_params``."""


def parameter_count(sizes: tuple[int, ...]) -> int:
    """Weights and biases of the dense network ``sizes[0] -> ... -> sizes[-1]``.

    Args:
        sizes: layer widths, input first.

    Returns:
        The number of trainable parameters.
    """
    return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))


def check_size(
    n_in: int,
    hidden: object,
    n_out: int,
    max_params: int = MAX_PARAMS,
    option: str = "max_params=",
    extra: int = 0,
) -> tuple[int, ...]:
    """Validate hidden layer sizes and the network's size before anything is allocated.

    Args:
        n_in: input size.
        hidden: hidden layer sizes (:func:`check_hidden`).
        n_out: output size.
        max_params: most trainable parameters accepted.
        option: what raises the limit, for the message (e.g. ``limits.policy_params=``).
        extra: trainable parameters of the policy besides the network (e.g. log W_u).

    Returns:
        The sizes as a tuple of ints.

    Raises:
        ValueError: bad sizes, or a network over ``max_params`` (one line naming the sizes,
            the count, the limit and ``option``).
    """
    sizes = check_hidden(hidden)
    n = parameter_count((n_in, *sizes, n_out)) + extra
    if n > max_params:
        shown = str(list(sizes)) if len(sizes) <= 8 else f"[{sizes[0]}, ... ({len(sizes)} layers)]"
        raise ValueError(
            f"hidden={shown} gives a policy of {n:,} trainable parameters "
            f"({8 * n / 1e9:.3g} GB of float64 weights, several times that to train), over the "
            f"limit of {max_params:,}; accepted: at most {max_params:,} (raise the limit with "
            f"{option}<count>)"
        )
    return sizes


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...] = HIDDEN, seed: int = 0) -> MLP:
    """Dense ReLU network ``n_in -> hidden... -> n_out`` (PyTorch default init, seeded, float64).

    Args:
        n_in: input size.
        n_out: output size.
        hidden: hidden layer sizes.
        seed: initialisation seed (the global RNG state is left untouched).

    Returns:
        The :class:`MLP`.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return MLP((n_in, *hidden, n_out)).double()


class NNPolicy(Policy):
    """The NN baseline (paper sec. 4.5): ``u = ACTION_SCALE * MLP(chi(s))``, steering angle only.

    The paper's NN outputs the steering angle; its features do not contain the current angle, so
    a steering-rate NN could not know what it integrates. ``action="delta_rate"`` is rejected.

    Args:
        track: the road (the features look ahead along it).
        action: must be ``"delta"``.
        lr: Adam learning rate (paper: 1e-4).
        seed: initialisation seed.
        hidden: hidden layer sizes (paper: 64, 32, 16).
        max_params: most trainable parameters accepted (checked before the network is
            allocated; the app passes ``limits.policy_params``).
    """

    kind = "nn"
    actions = ("delta",)  # the actions the policy supports (checked before a run starts)

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        lr: float = 1e-4,
        seed: int = 0,
        hidden: tuple[int, ...] = HIDDEN,
        max_params: int = MAX_PARAMS,
    ) -> None:
        super().__init__(track, action)
        if action != "delta":
            raise ValueError(
                "policy=nn supports only action=delta (paper sec. 4.5: the NN outputs "
                "the steering angle); use policy=mpc or policy=nnmpc for delta_rate"
            )
        if not float(lr) > 0:
            raise ValueError(f"lr={lr!r} must be a learning rate > 0")
        self.lr = float(lr)
        self.net = mlp(N_FEATURES, 1, check_size(N_FEATURES, hidden, 1, max_params), seed)
        self.double()

    @classmethod
    def parameter_count(cls, hidden: Sequence[int] = HIDDEN, **_: Any) -> int:
        """Trainable parameters of the policy these config values build (before building it).

        Args:
            hidden: hidden layer sizes.
            **_: the policy's other config values (they add none).

        Returns:
            The count.

        Raises:
            ValueError: bad sizes (:func:`check_hidden`).
        """
        return parameter_count((N_FEATURES, *check_hidden(hidden), 1))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Steering angle from the road features (:func:`mpcil.core.features.features`).

        Args:
            s: canonical states (B, 5).

        Returns:
            ``delta`` (B, 1) in rad.
        """
        self.check_states(s)
        return ACTION_SCALE * self.net(features(s, self.track))

    def numpy_step(self, batch: int, mpc: RecordedMPC | None) -> NumpyStep | None:
        """The features and the whole network in C (:class:`FeatureNetStep`), for a float64
        CPU policy with this class's ``forward`` and an :class:`MLP`, wherever both C parts
        build and agree with torch.

        Args:
            batch: samples per step.
            mpc: unused (no MPC).

        Returns:
            The step, or None (the rollout calls the policy).
        """
        if (
            not runs_in_numpy(self)
            or type(self).forward is not NNPolicy.forward
            or type(self.net) is not MLP
        ):
            return None
        net = compiled_mlp(self, self.net, ACTION_SCALE, batch)
        feats = compiled_features(self.track, self.nx)
        if net is None or feats is None or not feats.agrees_with_torch(batch):
            return None
        return FeatureNetStep(self, net, feats, batch)

    def param_groups(self) -> list[dict[str, Any]]:
        """One Adam group: the network's weights at ``lr``.

        Returns:
            The parameter groups.
        """
        return [{"params": list(self.net.parameters()), "lr": self.lr}]


class FeatureNetStep(FeatureStep):
    """One forward step of the NN policy in numpy: the features in C written into the input of
    its network, the whole network and the action scale in C (:class:`mpcil.policies.mlp_c.CompiledMLP`),
    the ops of ``policy(s)`` (paper sec. 4.5) to rounding.

    Args:
        policy: the NN policy.
        net: the compiled ``ACTION_SCALE * policy.net``.
        feats: the compiled features of the policy's road.
        batch: samples per step.
    """

    policy: NNPolicy
    path = "C features, C network"

    def __init__(
        self, policy: NNPolicy, net: CompiledMLP, feats: CompiledFeatures, batch: int
    ) -> None:
        super().__init__(policy, feats, batch)
        self.x, self.run_net = net.prepared(batch)
        self.run_features = feats.prepared(batch, self.x)
        self.scale = ACTION_SCALE

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """The steering angle at ``s``; chi is recorded.

        Args:
            s: states (B, 5).

        Returns:
            ``delta`` (B, 1).
        """
        self.check(s)
        self.run_features(s)
        self.chis.append(self.x.copy())
        return self.run_net().copy()

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """The backward's step 1 for all visited ``states`` (T*B, nx): ``u = policy(states)``
        with the graph from the network's input on (chi as the forward recorded it), and
        ``K = d sum(u) / d states`` through the features (:meth:`features_vjp`). Autograd
        sums the zero-filled gradients of the features' two slices of ``states``, so every
        column is its one term plus ``0.0``.

        Args:
            states: the visited states (T*B, nx).

        Returns:
            ``(u, K)``.
        """
        chi = self.recorded_chi(states.dtype)
        u = self.scale * self.policy.net(chi)  # NNPolicy.forward
        (g_chi,) = torch.autograd.grad(u.sum(), chi, retain_graph=True)
        return u, self.features_vjp(states, g_chi) + 0.0
