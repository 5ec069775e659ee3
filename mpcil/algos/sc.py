"""``algo=sc``: closed-loop state cloning (paper sec. 3.4, eq. 4 [eq:bptt]).

From the human's ``s*_0`` of each CL window, the policy drives the black-box plant for T = 10 s;

    L = sum_{t=1}^{T} (d_t - d*_t)^2      (mean over the windows of a batch)

is backpropagated through time, with the plant's Jacobians replaced by the MPC model's at the
visited ``(s_t, a_t)`` (:func:`mpcil.sim.rollout.differentiable_rollout`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import torch

from mpcil.core.model import MPCModel
from mpcil.core.vehicle import VehicleParams
from mpcil.plants.base import Plant
from mpcil.sim.rollout import differentiable_rollout

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.policies.base import Policy

D = 3  # column of d in the canonical state


class StateCloning:
    """L2 on the lateral deviation along closed-loop rollouts on ``plant``."""

    name = "sc"
    data = "cl"
    needs_plant = True
    learns_mpc_weights = True  # NN-MPC's W_u too (paper sec. 4.5)

    def __init__(
        self, plant: Plant | None = None, model: Mapping[str, float] | None = None
    ) -> None:
        """Args:
        plant: the black box to roll out on (or :meth:`bind` it later).
        model: the car of the model f whose Jacobians replace the plant's in the backward
            pass (:class:`mpcil.core.vehicle.VehicleParams` fields; None: the nominal car). A
            policy with an MPC uses its own MPC model instead.
        """
        self.plant: Plant | None = None
        self.model_params = VehicleParams.coerce(model)
        self._models: dict[tuple[int, str], MPCModel] = {}
        self.last_valid_fraction = 1.0
        if plant is not None:
            self.bind(plant)

    def _model(self, policy: Policy) -> MPCModel | None:
        """f for the backward pass of a policy without an MPC (None: the policy's own MPC)."""
        if getattr(policy, "mpc", None) is not None:
            return None
        plant = self.plant
        assert plant is not None  # loss() checks it before calling
        key = (id(plant.track), policy.action)
        if key not in self._models:
            self._models[key] = MPCModel(
                plant.track, policy.action, self.model_params, v_x=plant.v_x
            )
        return self._models[key]

    def bind(self, plant: Plant) -> "StateCloning":
        """Roll out on ``plant`` (the training loop binds the row's plant before the stage).

        Args:
            plant: a :class:`mpcil.plants.Plant`.

        Returns:
            This objective, bound.

        Raises:
            ValueError: ``plant`` is not a Plant.
        """
        if not isinstance(plant, Plant):
            raise ValueError(
                f"state cloning needs a mpcil.plants.Plant to roll out on, got "
                f"{type(plant).__name__}"
            )
        self.plant = plant
        return self

    def loss(self, policy: Policy, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The SC loss of paper sec. 3.4 on CL windows, differentiable by BPTT with the model's
        Jacobians (eq:bptt, :func:`mpcil.sim.rollout.differentiable_rollout`).

        Args:
            policy: the policy being trained.
            batch: CL windows: ``obs0`` (B, 6), the human start, and ``states`` (B, T+1, nx).

        Returns:
            ``sum_t (d_t - d*_t)^2`` averaged over the windows that stayed finite.

        Raises:
            RuntimeError: no plant is bound.
        """
        if self.plant is None:
            raise RuntimeError("StateCloning has no plant: bind(plant) before training")
        target = batch["states"]
        n_steps = target.shape[1] - 1
        states, valid = differentiable_rollout(
            policy, self.plant, batch["obs0"], n_steps, model=self._model(policy)
        )
        err = ((states[:, 1:, D] - target[:, 1:, D].to(states.dtype)) ** 2).sum(1)
        self.last_valid_fraction = float(valid.double().mean())
        if bool(valid.all()):
            return err.mean()
        w = valid.to(err.dtype)
        return (err * w).sum() / w.sum().clamp_min(1.0)


def same_road(a: Track, b: Track) -> bool:
    """Whether two tracks have the same curvature knots.

    Args:
        a: a track.
        b: another track.

    Returns:
        True for the same road.
    """
    return a is b or (
        np.array_equal(a.knots_sigma, b.knots_sigma)
        and np.array_equal(a.knots_kappa, b.knots_kappa)
    )
