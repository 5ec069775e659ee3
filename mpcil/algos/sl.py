"""``algo=sl``: open-loop supervised learning of the NN-MPC setpoints (paper sec. 4.5).

    L = mean_t  w_d (d_bar_t - d*_{t+N})^2 + w_phi (phi_bar_t - phi*_{t+N})^2   (w = 1: the paper)

``g`` is the setpoint network of ``policy=nnmpc`` and ``N`` the MPC horizon: the human's pose
``N dt`` seconds ahead is the goal the MPC should track. Physical units (m, rad), as the paper
writes the loss; steps whose ``t + N`` lies past the end of the lap are left out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from mpcil.policies.base import Policy


class SupervisedLearning:
    """L2 between the NN setpoints and the human pose N steps ahead, on OL windows."""

    name = "sl"
    data = "ol"
    needs_setpoints = True
    epochs_key = "sl_epochs"  # Budget field of its epochs (None there: ol_epochs)

    def __init__(self, weight_d: float = 1.0, weight_phi: float = 1.0) -> None:
        """Args:
        weight_d: weight of the squared setpoint error in d (1/m^2; the paper's loss: 1).
        weight_phi: weight of the squared error in phi (1/rad^2; the paper's loss: 1).
        """
        for name, w in (("weight_d", weight_d), ("weight_phi", weight_phi)):
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not w >= 0:
                raise ValueError(f"SL {name}={w!r} must be a number >= 0")
        if weight_d == 0 and weight_phi == 0:
            raise ValueError("SL weight_d and weight_phi are both 0: nothing would be learned")
        self.weights = (float(weight_d), float(weight_phi))

    def loss(self, policy: Policy, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The weighted squared setpoint error to the human pose N steps ahead (module docstring).

        Args:
            policy: an NN-MPC policy (it has :meth:`setpoints`).
            batch: OL windows: ``states``, ``pose`` (B, T, 2) and ``pose_valid`` (B, T).

        Returns:
            The scalar loss over the valid steps.

        Raises:
            ValueError: no step of the batch has a target (every ``t + N`` past the lap's end).
        """
        s = batch["states"]
        sp = policy.setpoints(s.reshape(-1, s.shape[-1]))
        target = batch["pose"].reshape(-1, 2).to(sp.dtype)
        valid = batch["pose_valid"].reshape(-1)
        sq = (sp - target) ** 2
        err = self.weights[0] * sq[:, 0] + self.weights[1] * sq[:, 1]
        if not bool(valid.any()):
            raise ValueError("no SL targets in this batch: every t + N lies past the lap's end")
        return err[valid].mean()
