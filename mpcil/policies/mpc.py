"""``policy=mpc``: the MPC with learnable cost weights (paper sec. 4.5, "MPC policy").

    min  sum_k W_d (d_k - d_bar)^2 + W_phi phi_k^2 + W_u u_k^2
    theta = (log W_d, log W_phi, log W_u, d_bar), initialised to zeros (paper)

``theta`` is one ``nn.Parameter`` shared by every state (the same MPC everywhere on the road).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from mpcil.core.track import Track
from mpcil.mpc import MPCLayer
from mpcil.policies.base import Policy, layer_options
from mpcil.policies.fast_step import NumpyStep, runs_in_numpy

if TYPE_CHECKING:
    from mpcil.mpc.recorded import RecordedMPC


class MPCPolicy(Policy):
    """The MPC policy (paper sec. 4.5, rows 2-3): ``u = MPC(s; theta)`` with
    ``MPCLayer(cost="weights")``, theta = (log W_d, log W_phi, log W_u, d_bar) learned.

    Args:
        track: the road.
        action: ``delta`` or ``delta_rate``.
        d_la: look-ahead (m); N = round(d_la / (v_x dt)).
        backend: MPC backend (``qp``, ``casadi``).
        lr: Adam learning rate of theta (paper: 1e-2).
        mpc: the ``mpc`` config node (problem and backend options, see
            :func:`mpcil.policies.base.layer_options`).
    """

    kind = "mpc"
    mpc: MPCLayer  # always set (the base class allows None)

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        d_la: float = 30.0,
        backend: str = "qp",
        lr: float = 1e-2,
        mpc: Mapping[str, Any] | None = None,
    ) -> None:
        """See the class docstring."""
        super().__init__(track, action)
        self.lr = float(lr)
        self.mpc = MPCLayer(
            track, action, d_la, cost="weights", backend=backend, **layer_options(mpc, backend)
        )
        self.theta = nn.Parameter(torch.zeros(self.mpc.n_theta, dtype=torch.float64))
        self.double()

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The MPC's first control with the learned theta shared by the batch.

        Args:
            s: canonical states (B, nx).

        Returns:
            ``u0`` (B, 1); differentiable in theta (paper sec. 3.2).
        """
        self.check_states(s)
        return self.mpc(s, self.theta.to(s.dtype).expand(s.shape[0], -1))

    def numpy_step(self, batch: int, mpc: RecordedMPC | None) -> NumpyStep | None:
        """The shared theta and the recorder's solve (:class:`WeightsStep`), for a float64 CPU
        policy with this class's ``forward``.

        Args:
            batch: samples per step.
            mpc: the recorder of the layer; None: no step.

        Returns:
            The step, or None (the rollout calls the policy).
        """
        if not runs_in_numpy(self) or mpc is None or type(self).forward is not MPCPolicy.forward:
            return None
        return WeightsStep(self, mpc, batch)

    def param_groups(self) -> list[dict[str, Any]]:
        """One Adam group: theta at ``lr``.

        Returns:
            The parameter groups.
        """
        return [{"params": [self.theta], "lr": self.lr}]

    def mpc_parameters(self) -> list[nn.Parameter]:
        """The MPC's parameters: theta = (log W_d, log W_phi, log W_u, d_bar) (paper sec. 4.5).

        Returns:
            ``[theta]``, one (4,) parameter shared by every state.
        """
        return [self.theta]

    def learned_scalars(self) -> dict[str, float]:
        """The learned cost parameters.

        Returns:
            theta by name (``log_W_d``, ``log_W_phi``, ``log_W_u``, ``d_bar``).
        """
        return {n: float(v) for n, v in zip(self.mpc.theta_names, self.theta.detach())}


class WeightsStep(NumpyStep):
    """One forward step of an MPC policy in numpy: its shared theta for every sample and the
    recorder's solve (the numbers of ``policy(s)``; the backward calls the policy, its MPC
    replayed by the recorder).

    Args:
        policy: the MPC policy.
        mpc: the recorder of its layer.
        batch: samples per step.
    """

    policy: MPCPolicy
    path = "numpy theta"

    def __init__(self, policy: MPCPolicy, mpc: RecordedMPC, batch: int) -> None:
        super().__init__(policy, batch)
        self.mpc = mpc

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """The MPC's first control at ``s`` with theta broadcast to the batch.

        Args:
            s: states (B, nx).

        Returns:
            ``u0`` (B, 1).
        """
        theta = np.ascontiguousarray(
            np.broadcast_to(self.policy.theta.detach().numpy(), (self.batch, self.mpc.n_theta))
        )
        if not np.isfinite(theta).all():
            self.mpc.layer(torch.from_numpy(s), torch.from_numpy(theta))  # raises
        return self.mpc.record(s, theta)
