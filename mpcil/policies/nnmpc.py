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

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from mpcil.features import D_SCALE, N_FEATURES, PHI_SCALE, features
from mpcil.mpc import MPCLayer
from mpcil.policies.base import Policy, layer_options
from mpcil.policies.nn import HIDDEN, MAX_PARAMS, check_hidden, check_size, mlp, parameter_count
from mpcil.track import Track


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
    def parameter_count(cls, hidden: Any = HIDDEN, **_: Any) -> int:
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
        return [self.log_w_u]

    def learned_scalars(self) -> dict[str, float]:
        """The learned MPC weight.

        Returns:
            ``{"log_W_u": ...}``.
        """
        return {"log_W_u": float(self.log_w_u.detach())}
