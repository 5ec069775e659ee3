"""``policy=nnmpc``: the hierarchical NN-MPC policy (paper sec. 3.3 and 4.5).

The NN of the baseline (same features, same 64-32-16 ReLU layers) outputs the setpoints
``(d_bar_t, phi_bar_t)`` of an MPC with ``cost="setpoint"``:

    min  sum_k (d_k - d_bar_t)^2 + (phi_k - phi_bar_t)^2 + W_u u_k^2,
    theta_t = (d_bar_t, phi_bar_t, log W_u).

``log W_u`` is one scalar parameter, 0 (``W_u = 1``) and fixed for SL and BC, learned in SC
(paper: "In this case, the parameter W_delta is also learned by the SC algorithm"). The network's
two outputs are multiplied by fixed scales (``D_SCALE`` m, ``PHI_SCALE`` rad) of the features.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn

from mpcil.core.features import D_SCALE, N_FEATURES, PHI_SCALE, features, features_numpy
from mpcil.core.track import Track
from mpcil.mpc import MPCLayer
from mpcil.policies.base import Policy, layer_options
from mpcil.policies.fast_step import (
    FeatureStep,
    NumpyStep,
    compiled_features,
    compiled_mlp,
    runs_in_numpy,
)
from mpcil.policies.nn import (
    HIDDEN,
    MAX_PARAMS,
    MLP,
    check_hidden,
    check_size,
    mlp,
    parameter_count,
)

if TYPE_CHECKING:
    from mpcil.core.features_c import CompiledFeatures
    from mpcil.mpc.recorded import RecordedMPC
    from mpcil.policies.mlp_c import CompiledMLP


class NNMPCPolicy(Policy):
    """The hierarchical NN-MPC policy (paper sec. 3.3, 4.5): ``u = MPC(s; g(chi(s)), log W_u)``,
    the network ``g`` giving the MPC's setpoints ``(d_bar_t, phi_bar_t)``.

    Args:
        track: the road.
        action: ``delta`` or ``delta_rate``.
        d_la: look-ahead (m).
        backend: MPC backend (``qp``, ``casadi``).
        lr: Adam learning rate of the setpoint network (paper sec. 4.5: 1e-4).
        mpc_lr: learning rate of log W_u (SC only).
        seed: network initialisation seed.
        hidden: hidden layer sizes (paper: 64, 32, 16).
        mpc: the ``mpc`` config node (see :func:`mpcil.policies.base.layer_options`).
        max_params: most trainable parameters accepted (checked before the network is
            allocated; the app passes ``limits.policy_params``).
    """

    kind = "nnmpc"
    mpc: MPCLayer  # always set (the base class allows None)
    has_setpoints = True

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        d_la: float = 30.0,
        backend: str = "qp",
        lr: float = 1e-4,
        mpc_lr: float = 1e-2,
        seed: int = 0,
        hidden: tuple[int, ...] = HIDDEN,
        mpc: Mapping[str, Any] | None = None,
        max_params: int = MAX_PARAMS,
    ) -> None:
        """See the class docstring."""
        super().__init__(track, action)
        check_size(N_FEATURES, hidden, 2, max_params, extra=1)
        self.lr, self.mpc_lr = float(lr), float(mpc_lr)
        self.net = mlp(N_FEATURES, 2, tuple(hidden), seed)
        self.mpc = MPCLayer(
            track, action, d_la, cost="setpoint", backend=backend, **layer_options(mpc, backend)
        )
        self.log_w_u = nn.Parameter(torch.zeros(1, dtype=torch.float64), requires_grad=False)
        self.register_buffer(
            "setpoint_scale", torch.tensor([D_SCALE, PHI_SCALE], dtype=torch.float64)
        )
        self.double()

    @classmethod
    def parameter_count(cls, hidden: Sequence[int] = HIDDEN, **_: Any) -> int:
        """Trainable parameters of the policy these config values build (before building it):
        the setpoint network's and log W_u.

        Args:
            hidden: hidden layer sizes.
            **_: the policy's other config values (they add none).

        Returns:
            The count.

        Raises:
            ValueError: bad sizes (:func:`mpcil.policies.nn.check_hidden`).
        """
        return parameter_count((N_FEATURES, *check_hidden(hidden), 2)) + 1

    def setpoints(self, s: torch.Tensor) -> torch.Tensor:
        """The network's MPC setpoints, scaled to physical units.

        Args:
            s: canonical states (B, nx).

        Returns:
            ``(d_bar_t, phi_bar_t)`` (B, 2) in m and rad.
        """
        self.check_states(s)
        return self.net(features(s, self.track)) * self.setpoint_scale.to(s.dtype)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The MPC's first control for the network's setpoints and the current W_u.

        Args:
            s: canonical states (B, nx).

        Returns:
            ``u0`` (B, 1); differentiable in the network's weights and log W_u.
        """
        sp = self.setpoints(s)
        theta = torch.cat([sp, self.log_w_u.to(s.dtype).expand(s.shape[0], 1)], dim=1)
        return self.mpc(s, theta)

    def numpy_step(self, batch: int, mpc: RecordedMPC | None) -> NumpyStep | None:
        """The features, the setpoint network and theta in numpy and C, and the recorder's solve
        (:class:`SetpointStep`), for a float64 CPU policy with this class's ``forward`` and
        ``setpoints`` and an :class:`mpcil.policies.nn.MLP`. Each C part is used wherever it
        builds and agrees with torch, numpy features and the torch network otherwise.

        Args:
            batch: samples per step.
            mpc: the recorder of the layer; None: no step.

        Returns:
            The step, or None (the rollout calls the policy).
        """
        kind = type(self)
        if (
            not runs_in_numpy(self)
            or mpc is None
            or kind.forward is not NNMPCPolicy.forward
            or kind.setpoints is not NNMPCPolicy.setpoints
            or type(self.net) is not MLP
        ):
            return None
        scale = cast(torch.Tensor, self.setpoint_scale)  # a buffer
        net = compiled_mlp(self, self.net, scale.detach().numpy(), batch)
        feats = compiled_features(self.track, self.nx)
        if feats is not None and not feats.agrees_with_torch(batch):
            feats = None
        return SetpointStep(self, net, feats, mpc, batch)

    def learn_mpc_weights(self, flag: bool) -> None:
        """Learn log W_u (state cloning, paper sec. 4.5) or keep it at 0 (W_u = 1; SL).

        Args:
            flag: True to learn it.
        """
        self.log_w_u.requires_grad_(bool(flag))

    def param_groups(self) -> list[dict[str, Any]]:
        """The network at ``lr`` and log W_u at ``mpc_lr``.

        Returns:
            The parameter groups.
        """
        return [
            {"params": list(self.net.parameters()), "lr": self.lr},
            {"params": [self.log_w_u], "lr": self.mpc_lr},
        ]

    def mpc_parameters(self) -> list[nn.Parameter]:
        """The MPC's parameters: the input weight log W_u (learned by SC, paper sec. 3.4 and 4.5;
        the network gives the setpoints).

        Returns:
            ``[log_w_u]``, one (1,) parameter.
        """
        return [self.log_w_u]

    def learned_scalars(self) -> dict[str, float]:
        """The learned MPC weight.

        Returns:
            ``{"log_W_u": ...}``.
        """
        return {"log_W_u": float(self.log_w_u.detach())}


class SetpointStep(FeatureStep):
    """One forward step of an NN-MPC policy in numpy: the features in one C call
    (:class:`mpcil.core.features_c.CompiledFeatures`, else :func:`mpcil.core.features.features_numpy`),
    the setpoint network and its scale in one C call (:class:`mpcil.policies.mlp_c.CompiledMLP`, else
    torch), ``theta = (d_bar, phi_bar, log W_u)`` and the recorder's solve (paper sec. 3.3).
    The numbers of ``policy(s)`` to rounding.

    Args:
        policy: the NN-MPC policy.
        net: the compiled ``setpoint_scale * policy.net``, or None (torch evaluates it).
        feats: the compiled features of the policy's road, or None (numpy features).
        mpc: the recorder of the policy's layer.
        batch: samples per step.
    """

    policy: NNMPCPolicy

    def __init__(
        self,
        policy: NNMPCPolicy,
        net: CompiledMLP | None,
        feats: CompiledFeatures | None,
        mpc: RecordedMPC,
        batch: int,
    ) -> None:
        super().__init__(policy, feats, batch)
        self.mpc = mpc
        self.forward_net: Callable[[np.ndarray], np.ndarray] = (
            net if net is not None else _torch_net(policy)
        )
        self.features: Callable[[np.ndarray], np.ndarray]
        if feats is not None:
            self.features = feats
        else:
            self.features = lambda s: features_numpy(s, policy.track)
        self.theta = np.empty((batch, 3))
        self.log_w_u = policy.log_w_u.detach().numpy()  # a view: the value of this rollout
        # both in C: the features written into the network's input, the parameters bound once
        self.fused: (
            tuple[np.ndarray, Callable[[np.ndarray], np.ndarray], Callable[[], np.ndarray]] | None
        ) = None
        if feats is not None and net is not None:
            x, run_net = net.prepared(batch)
            self.fused = (x, feats.prepared(batch, x), run_net)
        self.path = f"{'C' if feats is not None else 'numpy'} features, " + (
            "C network" if net is not None else "torch network"
        )

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """The MPC's first control at ``s`` for the network's setpoints; chi is recorded.

        Args:
            s: states (B, nx).

        Returns:
            ``u0`` (B, 1).
        """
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
        recorded by the forward: the same numbers :func:`mpcil.core.features.features` gives), and
        ``K = d sum(u) / d states`` (T*B, nx) as autograd computes it through the features,
        whose part is :meth:`features_vjp`. Autograd sums three gradients into ``states``: the
        MPC's ``d u0 / d x0`` and the zero-filled ones of the two slices of the features
        (columns 2 and 3-4); every column of that sum has at most two nonzero terms and one
        zero, so ``(jx + f) + 0.0`` rounds as it does.

        Args:
            states: the visited states (T*B, nx).

        Returns:
            ``(u, K)``.
        """
        policy = self.policy
        chi = self.recorded_chi(states.dtype)
        scale = cast(torch.Tensor, policy.setpoint_scale)
        sp = policy.net(chi) * scale.to(states.dtype)  # NNMPCPolicy.setpoints
        log_w_u = policy.log_w_u.to(states.dtype).expand(states.shape[0], 1)
        u = policy.mpc(states, torch.cat([sp, log_w_u], dim=1))  # NNMPCPolicy.forward
        g_x0, g_chi = torch.autograd.grad(u.sum(), (states, chi), retain_graph=True)
        return u, (g_x0.numpy() + self.features_vjp(states, g_chi)) + 0.0


def _torch_net(policy: NNMPCPolicy) -> Callable[[np.ndarray], np.ndarray]:
    """``x -> setpoint_scale * policy.net(x)`` in torch, on numpy arrays (the fallback)."""
    scale = cast(torch.Tensor, policy.setpoint_scale)

    def run(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return (policy.net(torch.from_numpy(np.ascontiguousarray(x))) * scale).numpy()

    return run
