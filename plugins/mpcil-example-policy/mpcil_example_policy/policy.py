"""``policy=linear``: a linear state-feedback steering law with learnable gains.

    u = -(k_d d + k_phi phi)                       (rad: the road-wheel angle, action=delta)

The smallest complete mpcil policy: the members the training loop, the rollouts and the run's
record use (``kind``, ``actions``, ``forward``, ``param_groups``, ``learned_scalars``) and a
fast path for state cloning's recorded loop (``numpy_step``, :class:`GainsStep`) with its
replay for the backward pass. See mpcil's docs/plugins.md, "A policy".
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from mpcil.core.track import Track
from mpcil.policies import NumpyStep, Policy
from mpcil.policies.fast_step import runs_in_numpy

D, PHI = 3, 4  # columns of d and phi in the canonical state (mpcil.core.model.state_names)


class LinearFeedback(Policy):
    """``u = -(k_d d + k_phi phi)``, the gains learned by any mpcil algorithm.

    Args:
        track: the road (unused by the law; every policy gets it).
        action: must be ``"delta"`` (the law is a steering angle).
        k_d: initial gain on the lateral deviation (rad/m).
        k_phi: initial gain on the heading error (rad/rad).
        lr: Adam learning rate of the gains.
    """

    kind = "linear"
    actions = ("delta",)

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        k_d: float = 0.05,
        k_phi: float = 0.5,
        lr: float = 1e-2,
    ) -> None:
        super().__init__(track, action)
        if action not in self.actions:
            raise ValueError(f"policy=linear supports only action=delta, got action={action}")
        for name, value in (("k_d", k_d), ("k_phi", k_phi)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"policy.{name}={value!r} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"policy.{name}={value!r} must be finite")
        self.gains = nn.Parameter(torch.tensor([k_d, k_phi], dtype=torch.float64))
        self.lr = float(lr)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The steering angle.

        Args:
            s: canonical states (B, 5), float64.

        Returns:
            ``u`` (B, 1) in rad.
        """
        self.check_states(s)
        return -(s[:, D : PHI + 1] * self.gains.to(s.dtype)).sum(1, keepdim=True)

    def param_groups(self) -> list[dict]:
        """One Adam group: the gains at ``lr``.

        Returns:
            The parameter groups.
        """
        return [{"params": [self.gains], "lr": self.lr}]

    def learned_scalars(self) -> dict[str, float]:
        """The gains, logged by a run as ``learned/k_d`` and ``learned/k_phi``.

        Returns:
            Name to value.
        """
        k_d, k_phi = self.gains.detach().tolist()
        return {"k_d": k_d, "k_phi": k_phi}

    def numpy_step(self, batch: int, mpc: object) -> NumpyStep | None:
        """The law in numpy for state cloning's recorded loop, where it computes ``forward``'s
        numbers: float64 parameters on the CPU and this class's ``forward``.

        Args:
            batch: samples per step.
            mpc: the MPC recorder (None: this policy has no MPC).

        Returns:
            The step, or None (the rollout calls the policy every step).
        """
        if not runs_in_numpy(self) or type(self).forward is not LinearFeedback.forward:
            return None
        return GainsStep(self, batch)


class GainsStep(NumpyStep):
    """One step of :class:`LinearFeedback` in numpy, and its replay: ``K = d u / d s`` is the
    constant row ``(0, 0, 0, -k_d, -k_phi)``."""

    path = "numpy gains"

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """The actions at ``s``.

        Args:
            s: states (B, 5), float64.

        Returns:
            ``u`` (B, 1), float64: ``forward``'s numbers (the same operations in order).
        """
        self.check(s)
        k = self.policy.gains.detach().numpy()
        return -(s[:, D : PHI + 1] * k).sum(1, keepdims=True)

    def replays(self) -> bool:
        """The replay below stands in for the policy in the backward.

        Returns:
            True.
        """
        return True

    def replay(self, states: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
        """``u = policy(S)`` on the graph to the gains, and ``K = d sum(u) / d S``.

        Args:
            states: all visited states (T*B, 5), time-major.

        Returns:
            ``(u, K)``: (T*B, 1) and (T*B, 5).
        """
        u = -(states.detach()[:, D : PHI + 1] * self.policy.gains).sum(1, keepdim=True)
        k = np.zeros(tuple(states.shape))
        k[:, D : PHI + 1] = -self.policy.gains.detach().numpy()
        return u, k
