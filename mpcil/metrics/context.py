"""What a metric sees: the closed-loop rollouts, the demonstrations, the open-loop batch and,
for the diagnostics (``diag/`` metrics), the trained policy and its training record."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcil.core.trajectory import Trajectory
from mpcil.metrics.likelihood import HumanLateralModel

if TYPE_CHECKING:
    from mpcil.core.track import Track
    from mpcil.demos.base import Demonstrations
    from mpcil.policies.base import Policy

__all__ = ["MetricContext"]


class MetricContext:
    """Inputs of every metric (docs/architecture.md, "Metrics").

    Attributes:
        rollouts: closed-loop trajectories to judge: one lap for a policy, the recorded laps
            for the Human row.
        demos: the demonstrations (``mpcil.demos.Demonstrations`` or any object with
            ``.laps: list[Trajectory]`` and ``.track``).
        ol: ``(pred, target)``: the policy's actions and the human actions on the validation
            batch (arrays or tensors of equal shape), or ``None`` (no policy, e.g. the Human row).
        human_model: the :class:`HumanLateralModel` of ``demos.laps``; fitted lazily on first
            access, once per process for the same laps (:meth:`HumanLateralModel.shared`), or
            passed in.
        policy: the trained policy (:class:`mpcil.policies.Policy`) whose rollouts are judged,
            or ``None`` (a context rebuilt from artifacts). Read by the ``diag/`` metrics only.
        ol_batch: the held-out open-loop windows (``DemoDataModule.validation_batch("ol")``:
            ``states`` (W, T, nx), ``pose`` (W, T, 2) = the human's ``(d*, phi*)`` at
            ``t + N``, ``pose_valid`` (W, T)), or ``None``.
        training: what :func:`mpcil.algos.fit` returned (``stages``, ``history``, ``theta``),
            or ``None`` when nothing was trained.
    """

    def __init__(
        self,
        rollouts: list[Trajectory] | Trajectory,
        demos: Demonstrations,
        ol: tuple[Any, Any] | None = None,
        human_model: HumanLateralModel | None = None,
        *,
        policy: Policy | None = None,
        ol_batch: Mapping[str, Any] | None = None,
        training: Mapping[str, Any] | None = None,
    ) -> None:
        """Check the inputs (one line naming the first bad one) and hold them.

        Args:
            rollouts: the attribute (a single Trajectory is a list of one).
            demos: the attribute.
            ol: the attribute.
            human_model: the attribute; None: fitted on first use.
            policy: the attribute.
            ol_batch: the attribute.
            training: the attribute.

        Raises:
            ValueError: no rollout, a rollout that is not a Trajectory of >= 2 samples, demos
                without ``.laps``, or an ``ol`` that is not a pair of equal shapes.
        """
        if isinstance(rollouts, Trajectory):
            rollouts = [rollouts]
        rollouts = list(rollouts)
        if not rollouts:
            raise ValueError("MetricContext.rollouts must hold at least one Trajectory")
        for i, r in enumerate(rollouts):
            if not isinstance(r, Trajectory):
                raise ValueError(
                    f"MetricContext.rollouts[{i}] is a {type(r).__name__}; expected "
                    "mpcil.core.trajectory.Trajectory"
                )
            if len(r) < 2:
                raise ValueError(f"MetricContext.rollouts[{i}] has {len(r)} samples; need >= 2")
        if not hasattr(demos, "laps"):
            raise ValueError(
                f"MetricContext.demos must have .laps (list of Trajectory) and .track; got "
                f"{type(demos).__name__}"
            )
        if ol is not None:
            if not (isinstance(ol, (tuple, list)) and len(ol) == 2):
                raise ValueError("MetricContext.ol must be a (pred, target) pair or None")
            pred, target = (_to_numpy(a) for a in ol)
            if pred.shape != target.shape:
                raise ValueError(
                    f"MetricContext.ol: pred has shape {pred.shape} but target {target.shape}"
                )
            ol = (pred, target)
        if ol_batch is not None:
            if not isinstance(ol_batch, Mapping) or "states" not in ol_batch:
                raise ValueError(
                    "MetricContext.ol_batch must be a mapping with 'states' (W, T, nx) and, for "
                    "the SL diagnostics, 'pose' and 'pose_valid' (DemoDataModule."
                    f"validation_batch('ol')); got {type(ol_batch).__name__}"
                )
        if training is not None and not isinstance(training, Mapping):
            raise ValueError(
                "MetricContext.training must be the mapping mpcil.algos.fit returns or None; "
                f"got {type(training).__name__}"
            )
        self.rollouts = rollouts
        self.demos = demos
        self.ol = ol
        self.policy = policy
        self.ol_batch = ol_batch
        self.training = training
        if human_model is not None:
            self.__dict__["human_model"] = human_model

    @cached_property
    def human_model(self) -> HumanLateralModel:
        """Gaussian-process model of the human d*(sigma), fitted on ``demos.laps`` (cached, and
        shared in the process with every context of the same laps:
        :meth:`HumanLateralModel.shared`)."""
        return HumanLateralModel.shared(self.demos.laps)

    @property
    def track(self) -> Track | None:
        """The demonstrations' track (``None`` if the demos object has none)."""
        return getattr(self.demos, "track", None)

    def __repr__(self) -> str:
        n_ol = None if self.ol is None else self.ol[0].shape
        return (
            f"MetricContext(rollouts={len(self.rollouts)}, demo_laps={len(self.demos.laps)}, "
            f"ol={n_ol})"
        )


def _to_numpy(a: Any) -> np.ndarray:
    if hasattr(a, "detach"):  # torch.Tensor
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=float)
