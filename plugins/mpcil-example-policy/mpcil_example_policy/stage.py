"""``algo=huber``: open-loop behavioural cloning with the Huber loss, an mpcil algorithm stage.

    L = mean_t huber_delta(pi_theta(s*_t) - a*_t),
    huber_delta(e) = e^2 / 2 for |e| <= delta, delta (|e| - delta / 2) beyond

(Huber 1964): quadratic near the human's action like BC's L2, linear for the large errors of a
demonstration's outliers. See mpcil's docs/plugins.md, "An algorithm stage".
"""

from __future__ import annotations

import math
from typing import Any

import torch


class HuberBC:
    """The Huber loss between the policy's action and the human's on OL windows.

    Args:
        delta: where the loss turns from quadratic to linear (rad for ``action=delta``, rad/s
            for ``delta_rate``).
    """

    name = "huber"  # the stage label in algo.stages; logged as huber/train_loss, huber/val_loss
    data = "ol"  # open-loop windows: budget.ol_epochs, budget.max_ol_batches

    def __init__(self, delta: float = 0.01) -> None:
        if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not delta > 0:
            raise ValueError(f"algo.stages.huber.delta={delta!r} must be a number > 0")
        if not math.isfinite(delta):
            raise ValueError(f"algo.stages.huber.delta={delta!r} must be finite")
        self.delta = float(delta)

    def loss(self, policy: Any, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The mean Huber loss over every step of the batch's windows.

        Args:
            policy: the policy being trained.
            batch: OL windows: ``states`` (B, T, nx) and ``actions`` (B, T, 1), float64.

        Returns:
            The scalar loss, on the graph to the policy's parameters.
        """
        s = batch["states"]
        u = policy(s.reshape(-1, s.shape[-1]))
        target = batch["actions"].reshape(-1, 1).to(u.dtype)
        return torch.nn.functional.huber_loss(u, target, delta=self.delta)
