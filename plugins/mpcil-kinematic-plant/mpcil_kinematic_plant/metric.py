"""``peak_lateral_acceleration``: an mpcil metric registered through the ``mpcil.metrics`` entry
point of this package (see its pyproject.toml and mpcil's docs/plugins.md).

It tells whether a closed-loop rollout stayed where the kinematic plant is valid: the kinematic
single-track model ignores tyre slip and holds only well below the tyres' limit (about
``0.5 mu g``, Polack et al., IEEE IV 2017), i.e. about 4.4 m/s^2 on dry asphalt (mu = 0.9).
"""

from __future__ import annotations

import numpy as np

__all__ = ["peak_lateral_acceleration"]


def peak_lateral_acceleration(ctx) -> float:
    """Peak |a_y|: largest absolute lateral acceleration over the rollouts (m/s^2)."""
    a_y = np.concatenate([np.asarray(traj.a_y, dtype=float) for traj in ctx.rollouts])
    if a_y.size == 0 or not np.all(np.isfinite(a_y)):
        raise ValueError(
            "peak_lateral_acceleration needs finite a_y samples (the rollout diverged or is empty)"
        )
    return float(np.abs(a_y).max())
