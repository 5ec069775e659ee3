"""``policy=human``: the demonstrations themselves (the Human row of Table 1).

Nothing is trained. The row's closed-loop data are the recorded laps (:meth:`HumanPolicy.own_laps`).
As a state -> action map the policy replays one lap by position: the recorded action at the
state's arc length ``sigma`` (linear interpolation), which makes its open-loop prediction
defined on any state (the paper reports "/" for the human's OL error).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mpcil.core.trajectory import Trajectory
from mpcil.policies.base import Policy


class HumanPolicy(Policy):
    """The Human row: replays the demonstrations' actions by position along the road.

    Args:
        demos: a :class:`mpcil.demos.Demonstrations` with at least one lap.
        action: which recorded action to replay (``delta`` or ``delta_rate``).
        lap: the lap whose actions :meth:`forward` interpolates in sigma.
    """

    kind = "human"
    replays_demonstrations = True  # trains nothing: its laps are the demonstrations'

    # ``demos`` stays Any: the config checks read this signature's hints at run time
    # (typing.get_type_hints), where a name imported for annotations only does not resolve.
    def __init__(self, demos: Any, action: str = "delta", lap: int = 0) -> None:
        laps = list(getattr(demos, "laps", []) or [])
        if not laps:
            raise ValueError("policy=human needs demonstrations with at least one lap (demos=...)")
        if not 0 <= lap < len(laps):
            raise ValueError(f"lap {lap} out of range; the demonstrations have {len(laps)} laps")
        super().__init__(demos.track, action)
        self.laps: list[Trajectory] = laps
        self.lap = int(lap)
        self.demos = demos
        ref = laps[lap]
        self._sigma = np.asarray(ref.sigma, dtype=float)
        if np.any(np.diff(self._sigma) <= 0):
            raise ValueError(f"lap {lap}: sigma must be strictly increasing to replay by position")
        self._actions = np.asarray(ref.actions(action), dtype=float)
        self.double()

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The recorded action of lap ``lap`` at each state's arc length.

        Args:
            s: canonical states (B, nx).

        Returns:
            Actions (B, 1), linearly interpolated in sigma (no gradient).
        """
        self.check_states(s)
        sigma = s[:, 2].detach().cpu().double().numpy()
        u = np.interp(sigma, self._sigma, self._actions)
        return torch.as_tensor(u, dtype=s.dtype, device=s.device).unsqueeze(1)

    def own_laps(self) -> list[Trajectory]:
        """The recorded laps: the Human row's closed-loop data (paper sec. 4.4).

        Returns:
            The demonstrations' laps (the plant is not driven).
        """
        return list(self.laps)
