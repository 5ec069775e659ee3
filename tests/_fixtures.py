"""Small demonstrations for the learning tests: a feedback driver on the bicycle plant.

The driver is a preview controller (feed-forward of the curvature 10 m ahead plus feedback on
``d - d_ref`` and ``phi``) with a per-lap preferred offset and a slow sinusoidal weave, so that
laps differ. It is deterministic given the seed and drives the car in its lane.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import torch

from mpcil.core.track import Curve, Track
from mpcil.core.trajectory import Trajectory
from mpcil.core.vehicle import V_X, VehicleParams
from mpcil.plants import make_plant
from mpcil.sim.rollout import closed_loop


def small_track() -> Track:
    """A 320 m road with a left and a right curve (radii 250 m and 400 m)."""
    curves = [
        Curve(kappa=1 / 250, arc=30.0, entry=30.0, exit=30.0),
        Curve(kappa=-1 / 400, arc=30.0, entry=30.0, exit=30.0),
    ]
    return Track.from_curves(curves, [40.0, 50.0, 50.0], name="test-small")


class FeedbackDriver(torch.nn.Module):
    """``delta = G kappa(sigma + 10) - k_d (d - d_ref(sigma)) - k_phi phi`` (steering angle)."""

    kind = "feedback"
    action = "delta"
    nx = 5

    def __init__(
        self,
        track: Track,
        offset: float = -0.5,
        weave: float = 0.2,
        phase: float = 0.0,
        k_d: float = 0.01,
        k_phi: float = 0.15,
    ) -> None:
        super().__init__()
        p = VehicleParams()
        wheelbase = p.lf + p.lr
        understeer = p.mass / wheelbase * (p.lr / p.cf - p.lf / p.cr)
        self.gain = wheelbase + understeer * V_X**2  # steady-state steering per curvature (rad m)
        self.track, self.offset, self.weave, self.phase = track, offset, weave, phase
        self.k_d, self.k_phi = k_d, k_phi

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        sigma, d, phi = s[:, 2], s[:, 3], s[:, 4]
        d_ref = self.offset + self.weave * torch.sin(2 * np.pi * sigma / 120.0 + self.phase)
        u = (
            self.gain * self.track.kappa_torch(sigma + 10.0)
            - self.k_d * (d - d_ref)
            - self.k_phi * phi
        )
        return u.unsqueeze(1)


@dataclass
class Demos:
    """Stands in for ``mpcil.demos.Demonstrations`` (same fields)."""

    laps: list[Trajectory]
    track: Track
    digest: str
    source: str = "tests.feedback_driver"


def make_demos(n_laps: int = 3, seed: int = 0, track: Track | None = None) -> Demos:
    """``n_laps`` laps of the feedback driver on the bicycle plant, s0 = 0."""
    track = track or small_track()
    plant = make_plant("bicycle", track)
    rng = np.random.default_rng(seed)
    laps = []
    for _ in range(n_laps):
        drv = FeedbackDriver(
            track,
            offset=float(rng.normal(-0.5, 0.15)),
            weave=float(rng.uniform(0.1, 0.3)),
            phase=float(rng.uniform(0, 6.28)),
        )
        laps.append(closed_loop(drv, plant))
    h = hashlib.sha256(b"".join(lap.d.tobytes() for lap in laps)).hexdigest()
    return Demos(laps, track, h)


# preset -> (policy, algo, action, d_la): the paper's Table 1 rows.
TABLE1_ROWS: dict[str, tuple[str, str, str, float]] = {
    "row1_nn_bc": ("nn", "bc", "delta", 30.0),
    "row2_mpc_bc": ("mpc", "bc", "delta", 30.0),
    "row3_nnmpc_sl": ("nnmpc", "sl", "delta", 30.0),
    "row4_nnmpc_sl_rate": ("nnmpc", "sl", "delta_rate", 30.0),
    "row5_nnmpc_sl_rate_d9_72": ("nnmpc", "sl", "delta_rate", 9.72),
    "row6_nnmpc_sl_bc_rate_d9_72": ("nnmpc", "sl_bc", "delta_rate", 9.72),
    "row7_nn_bc_sc": ("nn", "bc_sc", "delta", 30.0),
    "row8_nnmpc_sl_sc_rate_d9_72": ("nnmpc", "sl_sc", "delta_rate", 9.72),
}
"""The Table 1 presets -> (policy, algo, action, d_la), in the paper's order (tests of the
config and of the table)."""
