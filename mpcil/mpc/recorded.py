"""An MPC layer's solves recorded along a closed loop and replayed for its backward (paper sec. 3.4).

The differentiable rollout of :mod:`mpcil.sim.rollout` solves each step once, keeps ``u0`` with
its gradient rows, and replays them in the backward pass instead of solving again; a policy's
numpy step (:meth:`mpcil.policies.Policy.numpy_step`) solves through the same recorder.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

if TYPE_CHECKING:
    from mpcil.mpc.layer import MPCLayer

__all__ = ["RecordedMPC"]


class RecordedMPC(torch.nn.Module):
    """Stands in for a policy's ``MPCLayer`` during a differentiable rollout.

    ``record``: solves like the layer (same backend call, ``need_grad=True``, failures counted
    on the layer) and keeps ``u0`` with its per-sample gradient rows ``d u0 / d x0`` and
    ``d u0 / d theta`` (the backend's VJP of a unit seed; ``u0`` is scalar per sample, so any
    VJP is a multiple of it). ``replay``: returns the recorded ``u0`` of all steps at once and
    backpropagates through the recorded rows. A policy's numpy step
    (:meth:`mpcil.policies.Policy.numpy_step`) solves through :meth:`record`; the backward's
    ``policy(S)`` goes through :meth:`forward` in replay mode.

    Args:
        layer: the policy's :class:`mpcil.mpc.MPCLayer` (its other attributes are read through).
    """

    def __init__(self, layer: MPCLayer) -> None:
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
        """The layer's call: recorded in the forward loop, replayed in the backward.

        Args:
            x0: states (B, nx); in replay mode all visited states (T*B, nx).
            theta: the MPC's parameters (B, n_theta) or (n_theta,).

        Returns:
            ``u0`` (B, nu); in replay mode the recorded ``u0`` of all steps, with the recorded
            gradient rows as its backward.
        """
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
        """Solve like the layer and keep ``u0`` with its gradient rows for the backward.

        Args:
            x0: finite float64 states (B, nx).
            theta: finite float64 MPC parameters (B, n_theta).

        Returns:
            ``u0`` (B, nu).
        """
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
