"""``algo=bc``: open-loop behavioural cloning (paper sec. 4.5).

    L = mean_t || pi_theta(s*_t) - a*_t ||^2

over every step of the OL windows of a batch (human states in, human actions as targets). The
same predictions on the held-out batch give the OL error metric (:func:`ol_predictions`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from mpcil.algos.datamodule import DemoDataModule
    from mpcil.policies.base import Policy


class BehaviouralCloning:
    """L2 between the policy's action and the human's on OL windows."""

    name = "bc"
    data = "ol"

    def loss(self, policy: Policy, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Mean squared action error ``(pi(s*_t) - a*_t)^2`` over the steps of OL windows (BC, paper
        sec. 4.5).

        Args:
            policy: the policy being trained.
            batch: OL windows: ``states`` (B, T, nx) and ``actions`` (B, T, 1), float64.

        Returns:
            The scalar loss.
        """
        s = batch["states"]
        u = policy(s.reshape(-1, s.shape[-1]))
        return ((u - batch["actions"].reshape(-1, 1).to(u.dtype)) ** 2).mean()


@torch.no_grad()
def ol_predictions(policy: Policy, datamodule: DemoDataModule) -> tuple[np.ndarray, np.ndarray]:
    """Policy actions ``pi(s*_t)`` and human actions ``a*_t`` on every step of the held-out OL
    windows (input of the ``ol_error`` metric, paper sec. 4.4).

    Args:
        policy: the trained policy.
        datamodule: the :class:`mpcil.algos.datamodule.DemoDataModule` of the run.

    Returns:
        ``(pred, target)``, flattened 1-D numpy arrays (rad or rad/s).

    Raises:
        ValueError: the datamodule's action differs from the policy's.
    """
    if datamodule.action != policy.action:
        raise ValueError(
            f"datamodule action {datamodule.action!r} differs from the policy's {policy.action!r}"
        )
    batch = datamodule.validation_batch("ol")
    s = batch["states"]
    dtype = next((p.dtype for p in policy.parameters()), torch.float64)
    pred = policy(s.reshape(-1, s.shape[-1]).to(dtype))[:, 0]
    return pred.double().numpy(), batch["actions"].reshape(-1).double().numpy()
