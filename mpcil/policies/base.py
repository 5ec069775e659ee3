"""What every policy is: a LightningModule ``u = policy(s)`` that an algorithm can train.

A policy maps canonical states ``s`` (B, nx) (``mpcil.core.model.state_names(action)``) to the action
``u`` (B, 1): the steering angle for ``action="delta"``, the steering rate for ``"delta_rate"``.
It knows its own learning rates (``param_groups``) but not how it is trained: an algorithm from
:mod:`mpcil.algos` is attached as ``policy.objective`` for the duration of a stage, and the
policy's ``training_step`` / ``validation_step`` evaluate it and log
``<stage>/train_loss``, ``<stage>/val_loss`` and, for MPC policies, ``<stage>/mpc_failures``
(samples whose MPC solve fell back, summed over the epoch).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol

import lightning as L
import numpy as np
import torch

from mpcil.core.model import check_action, state_names
from mpcil.core.track import Track

if TYPE_CHECKING:
    from mpcil.core.trajectory import Trajectory
    from mpcil.mpc import MPCLayer
    from mpcil.mpc.recorded import RecordedMPC
    from mpcil.policies.fast_step import NumpyStep

PROBLEM_KEYS = ("lane_penalty_l1", "lane_penalty_l2", "horizon_rounding", "limits", "vehicle")
"""Keys of the ``mpc`` config node that describe the problem (paper sec. 4.3); the others are
one mapping of backend options per backend name (``qp``, ``casadi``, ``cvxpylayers``)."""


def layer_options(
    mpc: Mapping[str, Any] | None, backend: str, extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Keyword options of :class:`mpcil.mpc.MPCLayer` from the ``mpc`` config node.

    Args:
        mpc: problem keys (``PROBLEM_KEYS``; ``vehicle`` is the model's car) and per-backend
            option mappings; None for the defaults.
        backend: the backend in use: only its option mapping is passed on.
        extra: loose layer options (the keyword arguments of older call sites), applied last.

    Returns:
        The keyword arguments of ``MPCLayer(track, action, d_la, cost, backend, **options)``.

    Raises:
        ValueError: an unknown key (the message lists the accepted ones).
    """
    from mpcil.mpc import BACKENDS

    mpc = dict(mpc or {})
    unknown = sorted(set(mpc) - set(PROBLEM_KEYS) - set(BACKENDS))
    if unknown:
        raise ValueError(
            f"unknown mpc key(s) {unknown}; accepted: {', '.join([*PROBLEM_KEYS, *BACKENDS])}"
        )
    out = {k: mpc[k] for k in PROBLEM_KEYS if k in mpc and k != "vehicle"}
    if "vehicle" in mpc:
        out["params"] = mpc["vehicle"]
    out.update(dict(mpc.get(backend) or {}))
    out.update(dict(extra or {}))
    return out


class Objective(Protocol):
    """A training loss (see :mod:`mpcil.algos`)."""

    name: str

    def loss(self, policy: "Policy", batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The stage's loss on one batch.

        Args:
            policy: the policy being trained.
            batch: the window tensors of :class:`mpcil.algos.datamodule.DemoDataModule`.

        Returns:
            A scalar tensor on the policy's graph.
        """
        ...


class Policy(L.LightningModule):
    """Base class of the policies (paper sec. 3.1: ``a_t = pi_theta(s_t)``).

    Subclasses implement :meth:`forward` (states (B, nx) -> actions (B, 1)) and
    :meth:`param_groups`; an MPC-based policy sets ``self.mpc`` to its
    :class:`mpcil.mpc.MPCLayer`.

    Args:
        track: the road the policy drives on.
        action: ``"delta"`` (steering angle) or ``"delta_rate"`` (steering rate).
    """

    kind: str = "policy"
    actions: tuple[str, ...] = ("delta", "delta_rate")  # the actions the policy supports
    replays_demonstrations: bool = False  # True: trains nothing, its laps are the demos'
    has_setpoints: bool = False  # True for policies whose NN outputs MPC setpoints (SL)

    def __init__(self, track: Track, action: str = "delta") -> None:
        super().__init__()
        self.track = track
        self.action = check_action(action)
        self.state_names = state_names(action)
        self.nx = len(self.state_names)
        self.mpc: MPCLayer | None = None  # an MPCLayer for MPC-based policies
        self.objective: Objective | None = None
        self._training_solves = [0, 0]  # MPC solves of the training steps: failed, all

    # ------------------------------------------------------------------ interface
    @property
    def horizon(self) -> int:
        """MPC horizon N (steps); 0 for policies without an MPC."""
        return 0 if self.mpc is None else int(self.mpc.horizon)

    def check_states(self, s: torch.Tensor) -> torch.Tensor:
        """Check that ``s`` is (B, nx) with the policy's state columns.

        Args:
            s: canonical states.

        Returns:
            ``s`` unchanged.

        Raises:
            ValueError: another shape (the message names the expected columns).
        """
        if s.dim() != 2 or s.shape[1] != self.nx:
            raise ValueError(
                f"{self.kind} policy expects states of shape (B, {self.nx}) with columns "
                f"{self.state_names}, got {tuple(s.shape)}"
            )
        return s

    def param_groups(self) -> list[dict[str, Any]]:
        """Adam parameter groups with their learning rates.

        Returns:
            ``[{"params": [...], "lr": ...}, ...]``; empty if nothing is learnable.
        """
        return []

    def learn_mpc_weights(self, flag: bool) -> None:
        """Whether MPC weights that SL keeps fixed are learnable (NN-MPC's log W_u in SC).

        Args:
            flag: True to learn them (paper sec. 4.5: SC learns W_u).
        """

    def setpoints(self, s: torch.Tensor) -> torch.Tensor:
        """The NN's MPC setpoints (NN-MPC only; supervised learning fits them, paper sec. 3.3).

        Args:
            s: canonical states (B, nx).

        Returns:
            ``(d_bar, phi_bar)`` (B, 2) for a policy that has setpoints.

        Raises:
            ValueError: always, for a policy without NN setpoints.
        """
        raise ValueError(
            f"the {self.kind} policy has no NN setpoints; supervised learning (sl) "
            f"needs policy=nnmpc"
        )

    def numpy_step(self, batch: int, mpc: RecordedMPC | None) -> NumpyStep | None:
        """The policy's fast path through state cloning's recorded forward loop (paper sec.
        3.4): ``s_t -> a_t`` in numpy (or C), without a torch operation per step.

        The rollout (:func:`mpcil.sim.rollout.differentiable_rollout`) asks once per rollout and
        calls the step every time step; None (the default) has it call ``policy(s)`` instead.
        A step must give the numbers of ``forward`` to rounding, so an override returns None
        wherever it would not (another dtype or device, a subclass's own ``forward``). The
        contract is :class:`mpcil.policies.fast_step.NumpyStep`.

        Args:
            batch: samples per step.
            mpc: the recorder standing in for ``self.mpc`` during the rollout (its ``record``
                solves and keeps the gradient rows the backward replays, paper eq. 4); None
                for a policy without an MPC or a rollout that records nothing.

        Returns:
            The step, or None (the rollout calls the policy every step).
        """
        return None

    @property
    def param_dtype(self) -> torch.dtype:
        """dtype of the parameters (float64 unless converted); states are cast to it."""
        return next((p.dtype for p in self.parameters()), torch.float64)

    @torch.no_grad()
    def act(self, s: np.ndarray) -> np.ndarray:
        """Numpy convenience: actions for states, without an autograd graph.

        Args:
            s: states (B, nx) or (nx,).

        Returns:
            Actions (B,).
        """
        t = torch.as_tensor(np.atleast_2d(s), dtype=self.param_dtype)
        return self(t)[:, 0].numpy()

    def mpc_failures(self) -> int:
        """Read and reset the MPC fallback counter.

        Returns:
            Samples whose MPC solve fell back since the last call (0 without an MPC).
        """
        return 0 if self.mpc is None else int(self.mpc.reset_failures())

    def training_mpc_solves(self) -> tuple[int, int]:
        """The MPC solves of every training and validation step so far (Lightning's).

        Returns:
            ``(failed, all)`` samples solved; ``(0, 0)`` without an MPC.
        """
        failed, solves = getattr(self, "_training_solves", (0, 0))
        return int(failed), int(solves)

    def own_laps(self) -> list[Trajectory] | None:
        """Laps this policy brings instead of driving the plant (paper sec. 4.4).

        Returns:
            None (the row's closed-loop data is one lap on the plant,
            :func:`mpcil.sim.rollout.row_laps`); the Human row returns its recorded laps.
        """
        return None

    def mpc_parameters(self) -> list[torch.nn.Parameter]:
        """The MPC's learnable parameters theta (paper sec. 4.5), flattened in this order by the
        ``diag/theta_change`` record.

        Returns:
            The parameters; empty for a policy without an MPC.
        """
        return []

    def learned_scalars(self) -> dict[str, float]:
        """The policy's learned scalars worth reading directly.

        Returns:
            Name to value: the MPC's theta, NN-MPC's log W_u; empty for a network alone.
        """
        return {}

    def describe(self) -> dict[str, Any]:
        """Kind, action, horizon, parameter count and learned scalars, for the run's record.

        Returns:
            A flat mapping of plain values.
        """
        return {
            "kind": self.kind,
            "action": self.action,
            "horizon": self.horizon,
            "n_params": sum(p.numel() for p in self.parameters()),
            **self.learned_scalars(),
        }

    # ------------------------------------------------------------------ Lightning
    def _objective(self) -> Objective:
        if self.objective is None:
            raise RuntimeError("no training objective attached; train with mpcil.algos.fit")
        return self.objective

    def _step(self, batch: dict[str, torch.Tensor], split: str) -> torch.Tensor:
        obj = self._objective()
        self.mpc_failures()  # failures of this batch only
        loss = obj.loss(self, batch)
        n = batch["states"].shape[0]
        self.log(
            f"{obj.name}/{split}_loss",
            loss.detach(),
            on_step=False,
            on_epoch=True,
            batch_size=n,
            prog_bar=split == "train",
        )
        if self.mpc is not None:
            solves = int(self.mpc.solves)
            failed = self.mpc_failures()
            tally = self.__dict__.setdefault("_training_solves", [0, 0])
            tally[0] += failed
            tally[1] += solves
            self.log(
                f"{obj.name}/{split}_mpc_failures",
                float(failed),
                on_step=False,
                on_epoch=True,
                reduce_fx="sum",
                batch_size=n,
            )
        return loss

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        """Lightning: the attached objective's loss on a training batch, logged as
        ``<stage>/train_loss`` (and ``<stage>/train_mpc_failures``).

        Args:
            batch: the window tensors.
            batch_idx: the batch's index in the epoch.

        Returns:
            The loss.
        """
        return self._step(batch, "train")

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        """Lightning: the loss on a validation batch, logged as ``<stage>/val_loss``.

        Args:
            batch: the window tensors.
            batch_idx: the batch's index.

        Returns:
            The loss.
        """
        return self._step(batch, "val")

    def configure_optimizers(self) -> torch.optim.Optimizer | None:
        """Lightning: Adam over the learnable :meth:`param_groups` (paper sec. 4.5).

        Returns:
            The optimizer.

        Raises:
            ValueError: the policy has nothing to learn.
        """
        groups = [g for g in self.param_groups() if any(p.requires_grad for p in g["params"])]
        if not groups:
            raise ValueError(f"the {self.kind} policy has no learnable parameters to train")
        return torch.optim.Adam(groups)
