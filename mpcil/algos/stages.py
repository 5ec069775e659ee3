"""Training budgets, stages and the staged combinations of Table 1 (``sl_bc``, ``bc_sc``, ``sl_sc``).

A combination runs its stages in order, each starting from the weights the previous one left
(paper sec. 4.5: SC needs an open-loop warm start). Each stage is one Lightning ``Trainer``.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from datetime import timedelta
from typing import TYPE_CHECKING, Any, Protocol, cast

import lightning as L
from lightning.pytorch.callbacks import EarlyStopping

from mpcil.algos.bc import BehaviouralCloning
from mpcil.algos.dagger import DAgger
from mpcil.algos.sc import StateCloning, same_road
from mpcil.algos.sl import SupervisedLearning

if TYPE_CHECKING:
    import torch
    from lightning.pytorch.loggers import Logger

    from mpcil.algos.datamodule import DemoDataModule
    from mpcil.demos.base import Demonstrations
    from mpcil.plants.base import Plant
    from mpcil.policies.base import Objective, Policy

ALGOS: dict[str, tuple[str, ...]] = {
    "none": (),
    "bc": ("bc",),
    "sl": ("sl",),
    "sc": ("sc",),
    "sl_bc": ("sl", "bc"),
    "bc_sc": ("bc", "sc"),
    "sl_sc": ("sl", "sc"),
    "dagger": ("bc", "dagger"),
}


class _BindsPlant(Protocol):
    """An objective that drives the plant (``needs_plant = True``, :class:`StateCloning`)."""

    def bind(self, plant: Plant | None) -> object: ...


class _Interactive(Protocol):
    """An objective that runs its own loop (``interactive = True``, :class:`DAgger`)."""

    def run(
        self,
        policy: Policy,
        datamodule: DemoDataModule,
        logger: Logger | None,
        progress: bool,
        max_time: float | None,
        *,
        fit_stage: Callable[..., dict[str, Any]],
    ) -> tuple[dict[str, Any], dict[str, list[float]]]: ...


OL_BATCHINGS = ("windows", "samples")
"""Readings of the paper's OL batch size (:attr:`Budget.ol_batching`)."""


_NOT_COUNTS = ("ol_batching", "stop_patience", "stop_min_change", "val_share")
"""Budget fields that are not positive counts (checked by :func:`_check_stopping` or apart)."""


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_stopping(budget: "Budget") -> None:
    """The stopping rule's values: patience >= 1 (or None), min change in [0, 1), share in
    (0, 1) and not beside explicit validation counts."""
    patience, change, share = budget.stop_patience, budget.stop_min_change, budget.val_share
    if patience is not None and not (
        isinstance(patience, int) and not isinstance(patience, bool) and patience >= 1
    ):
        raise ValueError(
            f"budget stop_patience must be a number of epochs >= 1, or None (no stopping rule), "
            f"got {patience!r}"
        )
    if not (_number(change) and 0.0 <= change < 1.0):
        raise ValueError(
            f"budget stop_min_change must be a fraction in [0, 1) of the best validation loss "
            f"(0.01: 1 %), got {change!r}"
        )
    if share is not None and not (_number(share) and 0.0 < share < 1.0):
        raise ValueError(
            f"budget val_share must be a share in (0, 1) of the windows (0.2: 20 %) or None, "
            f"got {share!r}"
        )
    if share is not None and (budget.val_windows is not None or budget.cl_val_windows is not None):
        raise ValueError(
            "budget val_share and val_windows / cl_val_windows both size the validation "
            "windows; set one (val_windows=null cl_val_windows=null with val_share)"
        )


@dataclass(frozen=True)
class Budget:
    """How much training a row gets (paper sec. 4.1 and 4.5).

    ``ol_epochs`` for every open-loop stage (BC, SL; paper: 25) unless ``sl_epochs`` sets the SL
    stage's own (``None``: ``ol_epochs``; the paper states no SL epoch count), ``sc_epochs`` for
    state cloning (paper: 100); ``max_*_batches`` caps the batches of one epoch (``None``: all);
    ``val_windows`` / ``cl_val_windows`` the held-out windows (``None``: one batch).
    ``dagger_*`` size ``algo=dagger`` (:mod:`mpcil.algos.dagger`): iterations, BC epochs on the
    aggregate per iteration, policy steps per rollout, start windows per iteration (``None``:
    every CL training window).

    ``ol_batching`` reads the paper's "2257 samples, divided into batches of size 64, and where
    one batch is used for validation" (sec. 4.1), which mpcil's laps cannot match literally
    (they give about 700 two-second windows, not 2257):

    - ``"windows"``: a batch is ``ol_batch`` windows (64 windows, about 11 batches per epoch);
    - ``"samples"``: the demonstrations are cut into as many batches as the paper's,
      ``ceil(ol_samples / ol_batch)`` (36), one of them held out: the paper's number of steps
      per epoch (35), each batch about 20 of mpcil's windows.

    docs/choices.md argues the default; docs/findings.md measures what the choice changes.

    ``ceiling_laps`` and ``ceiling_drivers`` size the Human row's noise ceiling (held-out laps
    of its driver, other drivers of the population, :mod:`mpcil.metrics.ceiling`; 0: none),
    the only evaluation a budget sizes; they train nothing.
    The stopping rule (off by default: every stage runs its epochs): with ``stop_patience`` set,
    a stage stops after ``stop_patience`` epochs in a row whose validation loss is not below
    ``(1 - stop_min_change)`` times the best so far (a relative decrease, so one value serves
    every stage's loss units), and keeps the weights of its best validation epoch (SC: as
    ``sc_restore_best`` says). ``val_share`` holds out that share of the OL and of the CL
    windows (``None``: ``val_windows`` / ``cl_val_windows``), a larger validation set for the
    rule to read. docs/algorithms.md "Training to convergence".
    """

    ol_epochs: int = 25
    sc_epochs: int = 100
    ol_batch: int = 64
    cl_batch: int = 10
    max_ol_batches: int | None = None
    max_cl_batches: int | None = None
    val_windows: int | None = None
    cl_val_windows: int | None = None
    sc_grad_clip: float | None = 1.0
    sc_restore_best: bool = True
    dagger_iterations: int = 4
    dagger_epochs: int = 5
    dagger_steps: int = 100
    dagger_windows: int | None = None
    sl_epochs: int | None = None
    ol_batching: str = "samples"
    ol_samples: int = 2257
    ceiling_laps: int = 10
    ceiling_drivers: int = 4
    stop_patience: int | None = None
    stop_min_change: float = 0.0
    val_share: float | None = None

    def __post_init__(self) -> None:
        if self.ol_batching not in OL_BATCHINGS:
            raise ValueError(
                f"budget ol_batching={self.ol_batching!r} is not a reading of the paper's OL "
                f"batches; accepted: {', '.join(OL_BATCHINGS)}"
            )
        if self.sc_grad_clip is not None and not self.sc_grad_clip > 0:
            raise ValueError(
                f"budget sc_grad_clip must be positive (or None), got {self.sc_grad_clip!r}"
            )
        _check_stopping(self)
        for name, value in asdict(self).items():
            if (name.startswith("sc_") and name != "sc_epochs") or name in _NOT_COUNTS:
                continue
            if name.startswith("ceiling_"):
                if int(value) != value or value < 0:
                    raise ValueError(f"budget {name} must be an integer >= 0, got {value!r}")
                continue
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(
                    f"budget {name} must be a positive integer (or None for the caps), "
                    f"got {value!r}"
                )

    @classmethod
    def paper(cls) -> "Budget":
        """The paper's budget: 25 OL epochs, 100 SC epochs, batches of 64 and 10 windows.

        Returns:
            The budget.
        """
        return cls()

    @classmethod
    def smoke(cls) -> "Budget":
        """A tiny budget for tests and CI: 2 OL epochs of 2 batches of 16 windows (16 held out),
        1 SC epoch of 1 batch of 4 windows (4 held out), no noise ceiling.

        Returns:
            The budget.
        """
        return cls(
            ol_epochs=2,
            ol_batching="windows",
            sc_epochs=1,
            ol_batch=16,
            cl_batch=4,
            max_ol_batches=2,
            max_cl_batches=1,
            val_windows=16,
            cl_val_windows=4,
            dagger_iterations=1,
            dagger_epochs=1,
            dagger_steps=20,
            dagger_windows=4,
            ceiling_laps=0,
            ceiling_drivers=0,
        )

    def epochs_of(self, objective: Objective | None) -> int:
        """Epochs of an OL stage with ``objective``.

        Args:
            objective: the stage's objective; one that sets ``epochs_key = "sl_epochs"`` (SL) reads
                ``sl_epochs``, the others (or None) ``ol_epochs``.

        Returns:
            The number of epochs.
        """
        key = getattr(objective, "epochs_key", "ol_epochs")
        value = getattr(self, key, None) if key in asdict(self) else None
        return int(self.ol_epochs if value is None else value)

    def ol_batches(self) -> int | None:
        """Batches the OL windows are cut into (validation included) under the ``samples`` reading
        of the paper's OL batch size, ``ceil(ol_samples / ol_batch)``.

        Returns:
            The number of batches, or None under the ``windows`` reading.
        """
        if self.ol_batching == "windows":
            return None
        return -(-self.ol_samples // self.ol_batch)

    def with_(self, **changes: Any) -> "Budget":
        """A copy with some fields changed.

        Args:
            **changes: field values.

        Returns:
            The new budget (validated).
        """
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict.

        Returns:
            Field name to value.
        """
        return asdict(self)


@dataclass(frozen=True)
class Stage:
    """One training stage: an objective (loss) on OL or CL windows for some epochs."""

    name: str  # the stage's label: bc | sl | sc | a plugin's (logged as <name>/train_loss)
    epochs: int
    max_batches: int | None = None
    grad_clip: float | None = None
    restore_best: bool = False
    objective: Objective | None = None  # the loss object; None: the built-in one named ``name``
    patience: int | None = None  # the stopping rule (Budget.stop_patience); None: all epochs
    min_change: float = 0.0  # relative decrease that counts as an improvement

    def __post_init__(self) -> None:
        if self.objective is None:
            if self.name not in OBJECTIVES:
                raise ValueError(
                    f"stage {self.name!r} has no objective; built-in ones: {', '.join(OBJECTIVES)}"
                )
            object.__setattr__(self, "objective", OBJECTIVES[self.name]())

    @property
    def data(self) -> str:
        """``ol`` (2 s windows) or ``cl`` (10 s windows), as the objective declares."""
        return str(getattr(self.objective, "data", "ol"))

    @property
    def learn_mpc_weights(self) -> bool:
        """SC also learns the MPC weights that SL keeps fixed (paper sec. 4.5)."""
        return bool(getattr(self.objective, "learns_mpc_weights", False))


OBJECTIVES: dict[str, type] = {
    "bc": BehaviouralCloning,
    "sl": SupervisedLearning,
    "sc": StateCloning,
    "dagger": DAgger,
}
"""The built-in losses by stage name (what ``make_stages("sl_sc")`` uses)."""


def make_stages(algo: str | Mapping[str, Any] | None, budget: Budget | None = None) -> list[Stage]:
    """The stages of ``algo`` at ``budget`` (default: the paper's; combinations run in order,
    paper sec. 4.5).

    Args:
        algo: a mapping stage label -> objective object, run in its order (what the ``algo``
            config group builds), or a built-in name (``bc``, ``sl``, ``sc``, ``sl_bc``,
            ``bc_sc``, ``sl_sc``; ``none`` for no training).
        budget: epochs and caps; OL stages get ``ol_epochs`` (SL: ``sl_epochs`` when set),
            CL stages ``sc_epochs`` with
            the SC gradient clip and best-epoch restore; every stage gets the stopping rule
            (``stop_patience``, ``stop_min_change``), with which OL stages also restore their
            best validation epoch.

    Returns:
        The :class:`Stage` list (empty for ``none``).

    Raises:
        ValueError: an unknown algorithm name or stage.
    """
    budget = budget or Budget.paper()
    if algo is None or isinstance(algo, str):
        key = (algo or "none").replace("+", "_").lower()
        if key not in ALGOS:
            raise ValueError(f"unknown algo {algo!r}; accepted: {', '.join(ALGOS)}")
        algo = {name: OBJECTIVES[name]() for name in ALGOS[key]}
    out = []
    patience, change = budget.stop_patience, budget.stop_min_change
    for name, objective in algo.items():
        check_label(name, objective)
        if hasattr(objective, "use_budget"):  # sizes itself from the budget (dagger)
            objective.use_budget(budget)
        if getattr(objective, "data", "ol") == "cl":
            out.append(
                Stage(
                    name,
                    budget.sc_epochs,
                    budget.max_cl_batches,
                    grad_clip=budget.sc_grad_clip,
                    restore_best=budget.sc_restore_best,
                    objective=objective,
                    patience=patience,
                    min_change=change,
                )
            )
        else:
            epochs = budget.epochs_of(objective)
            out.append(
                Stage(
                    name,
                    epochs,
                    budget.max_ol_batches,
                    restore_best=patience is not None,
                    objective=objective,
                    patience=patience,
                    min_change=change,
                )
            )
    return out


def check_label(label: str, objective: Objective) -> None:
    """A stage's label (its key in ``algo.stages``) must be its objective's ``name``: the policy
    logs the loss as ``<name>/train_loss`` and the stage reads it back (its history, the best
    epoch) under ``<label>/``.

    Args:
        label: the stage's key.
        objective: the loss object.

    Raises:
        ValueError: no ``name``, or another one (the message gives the label to use).
    """
    name = getattr(objective, "name", None)
    if name != label:
        raise ValueError(
            f"algo stage {label!r}: its objective {type(objective).__name__} is named {name!r}; "
            f"the stage's label must be the objective's name (use algo.stages.{name}, or set "
            f"the class's name = {label!r})"
        )


def make_datamodule(
    demos: Demonstrations,
    policy: Policy,
    budget: Budget | None = None,
    seed: int = 0,
    windows: Mapping[str, float] | None = None,
) -> DemoDataModule:
    """The :class:`mpcil.algos.datamodule.DemoDataModule` for ``policy`` at ``budget``.

    Args:
        demos: the demonstrations.
        policy: the policy (its action and MPC horizon shape the windows).
        budget: batch sizes and held-out windows (default: the paper's).
        seed: the train/validation split's seed.
        windows: ``ol_seconds``, ``cl_seconds`` and ``overlap`` of the training windows (the
            ``data`` config node; paper sec. 4.1: 2 s, 10 s and T/2).

    Returns:
        The datamodule.
    """
    from mpcil.algos.datamodule import DemoDataModule

    budget = budget or Budget.paper()
    extra: dict[str, Any] = dict(windows or {})  # keywords of DemoDataModule (a typo raises)
    return DemoDataModule(
        demos,
        policy.action,
        horizon=policy.horizon,
        ol_batch=budget.ol_batch,
        ol_batches=budget.ol_batches(),
        cl_batch=budget.cl_batch,
        val_windows=budget.val_windows,
        cl_val_windows=budget.cl_val_windows,
        val_share=budget.val_share,
        seed=seed,
        **extra,
    )


def _objective(stage: Stage, plant: Plant | None) -> Objective:
    objective = stage.objective
    assert objective is not None, "Stage.__post_init__ sets the built-in one"
    if getattr(objective, "needs_plant", False):
        cast("_BindsPlant", objective).bind(plant)
    return objective


def _check(
    policy: Policy, stages: list[Stage], datamodule: DemoDataModule, plant: Plant | None
) -> None:
    if not stages:
        return
    if not any(True for _ in policy.parameters()):
        raise ValueError(f"the {policy.kind} policy has no parameters to train; use algo=none")
    if datamodule.action != policy.action:
        raise ValueError(
            f"datamodule action {datamodule.action!r} differs from the policy's {policy.action!r}"
        )
    for stage in stages:
        objective = stage.objective
        if getattr(objective, "needs_setpoints", False):
            if not getattr(policy, "has_setpoints", False):
                raise ValueError(
                    f"algo stage {stage.name} trains NN setpoints; policy "
                    f"{policy.kind!r} has none (use policy=nnmpc, or bc / sc)"
                )
            if datamodule.horizon != policy.horizon:
                raise ValueError(
                    f"SL targets are at t + N: the datamodule was built with "
                    f"horizon {datamodule.horizon}, the policy's MPC horizon is "
                    f"{policy.horizon}"
                )
        if getattr(objective, "needs_plant", False):
            if plant is None:
                raise ValueError(f"stage {stage.name} (closed loop) needs a plant to roll out on")
            if not same_road(plant.track, policy.track):
                raise ValueError("the plant's road differs from the policy's; SC needs one track")


class _History(L.Callback):
    """Per-epoch values of this stage's metrics (also sent to the logger by Lightning)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.values: dict[str, list[float]] = {}

    def _grab(self, trainer: L.Trainer, split: str) -> None:
        for key, value in trainer.callback_metrics.items():
            if key.startswith(f"{self.prefix}/{split}_"):
                self.values.setdefault(key, []).append(float(value))

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._grab(trainer, "val")

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._grab(trainer, "train")


class _ThetaHistory(L.Callback):
    """theta (the policy's ``mpc_parameters()``) at the stage's start and after every training
    epoch, for the ``diag/theta_change`` metric; it only reads the parameters."""

    def __init__(self, stage: str) -> None:
        self.stage = stage
        self.learned = False
        self.values: list[list[float]] = []

    def _snapshot(self, pl_module: L.LightningModule) -> None:
        params = cast("Policy", pl_module).mpc_parameters()
        self.values.append([float(v) for p in params for v in p.detach().reshape(-1)])

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.learned = any(p.requires_grad for p in cast("Policy", pl_module).mpc_parameters())
        self._snapshot(pl_module)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._snapshot(pl_module)

    def record(self, names: list[str]) -> dict[str, Any]:
        """``{"stage", "learned", "names", "values"}``: ``values[e]`` is theta after epoch ``e``
        (``values[0]``: before the first)."""
        return {"stage": self.stage, "learned": self.learned, "names": names, "values": self.values}


class _RestoreBest(L.Callback):
    """Remember the weights of the epoch with the lowest ``monitor`` and put them back at the end."""

    def __init__(self, monitor: str) -> None:
        self.monitor = monitor
        self.best = float("inf")
        self.best_epoch = -1
        self.state: dict[str, Any] | None = None

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metric = trainer.callback_metrics.get(self.monitor)
        if metric is None:
            return
        value = float(metric)
        if value == value and value < self.best:  # not NaN and better
            self.best, self.best_epoch = value, int(trainer.current_epoch)
            self.state = copy.deepcopy(pl_module.state_dict())

    def restore(self, policy: Policy) -> dict[str, Any]:
        if self.state is None:
            return {}
        policy.load_state_dict(self.state)
        return {"best_epoch": self.best_epoch, "best_val_loss": self.best}


class _Stopping(EarlyStopping):
    """Lightning's ``EarlyStopping`` on ``<stage>/val_loss`` with a relative minimum change.

    An epoch improves when its validation loss is below ``(1 - min_change)`` times the best so
    far (Lightning's ``min_delta`` is absolute: it is set from the best before every check);
    after ``patience`` epochs in a row without improvement the Trainer stops. A non-finite loss
    is no improvement (it counts towards the patience, it does not stop by itself).
    """

    def __init__(self, monitor: str, patience: int, min_change: float) -> None:
        super().__init__(
            monitor=monitor, patience=patience, min_delta=0.0, mode="min", check_finite=False
        )
        self.min_change = float(min_change)

    def _evaluate_stopping_criteria(self, current: torch.Tensor) -> tuple[bool, str | None]:
        best = float(self.best_score)
        self.min_delta = -self.min_change * abs(best) if math.isfinite(best) else 0.0
        return super()._evaluate_stopping_criteria(current)


@contextlib.contextmanager
def _quiet_lightning():
    """Hide Lightning's start-up banners (accelerator, tips) and known-harmless warnings."""
    names = ("lightning.pytorch.utilities.rank_zero", "lightning.pytorch.accelerators.cuda")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*does not have many workers.*")
            warnings.filterwarnings("ignore", message=".*number of training batches.*")
            warnings.filterwarnings("ignore", message=".*treespec, LeafSpec.*")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _fit_one(
    policy: Policy,
    name: str,
    epochs: int,
    max_batches: int | None,
    objective: Objective,
    datamodule: DemoDataModule,
    progress: bool,
    max_time: float | None,
    *,
    plant: Plant | None,
    **stage_options: Any,
) -> dict[str, Any]:
    """One stage of an interactive objective's own loop (DAgger's aggregated BC), by :func:`fit`;
    ``stage_options`` are the :class:`Stage`'s other fields (the stopping rule's)."""
    stage = Stage(name, epochs, max_batches, objective=objective, **stage_options)
    return fit(
        policy, [stage], datamodule, plant, logger=None, progress=progress, max_time=max_time
    )


def fit(
    policy: Policy,
    stages: list[Stage],
    datamodule: DemoDataModule,
    plant: Plant | None = None,
    logger: Logger | None = None,
    progress: bool = True,
    max_time: float | None = None,
) -> dict[str, Any]:
    """Train ``policy`` in place through ``stages`` (one Lightning Trainer each, CPU, float64,
    no checkpoints).

    Args:
        policy: a :class:`mpcil.policies.Policy`.
        stages: from :func:`make_stages`.
        datamodule: a :class:`mpcil.algos.datamodule.DemoDataModule` for the policy's action (and MPC
            horizon when a stage is ``sl``).
        plant: the black-box simulator (needed by ``sc``).
        logger: a Lightning logger (e.g. ``MLFlowLogger``) receiving ``<stage>/train_loss``,
            ``<stage>/val_loss`` and ``<stage>/{train,val}_mpc_failures`` per epoch.
        progress: Lightning's progress bar.
        max_time: wall-clock limit (s) over all stages; training stops at the next check after it.

    Returns:
        ``{"stages": [per-stage summary], "history": {metric: per-epoch list}, "theta": [per
        stage: theta before and after each epoch, see _ThetaHistory.record], "metrics":
        {name: value} (what stages report for the run, e.g. ``dagger/labels``), "time_s": float}``
        (``theta`` is empty for a policy without MPC parameters). A stage whose objective is
        ``interactive`` (:class:`mpcil.algos.dagger.DAgger`) runs its own loop
        (``objective.run``) instead of one Trainer.
    """
    _check(policy, stages, datamodule, plant)
    t0 = time.perf_counter()
    summaries: list[dict[str, Any]] = []
    history: dict[str, Any] = {}
    thetas: list[Any] = []
    mpc_params = getattr(policy, "mpc_parameters", None)
    has_theta = mpc_params is not None and bool(mpc_params())
    for stage in stages:
        elapsed = time.perf_counter() - t0
        if max_time is not None and elapsed >= max_time:
            summaries.append({"name": stage.name, "epochs": 0, "skipped": True})
            continue
        objective = _objective(stage, plant)
        if getattr(objective, "interactive", False):  # runs its own loop (dagger)
            remaining = None if max_time is None else max_time - elapsed
            summary, values = cast("_Interactive", objective).run(
                policy,
                datamodule,
                logger,
                progress,
                remaining,
                fit_stage=functools.partial(_fit_one, plant=plant),
            )
            summaries.append(summary)
            history.update(values)
            continue
        policy.objective = objective
        policy.learn_mpc_weights(stage.learn_mpc_weights)
        rec = _History(stage.name)
        callbacks: list[L.Callback] = [rec]
        best = _RestoreBest(f"{stage.name}/val_loss") if stage.restore_best else None
        if best is not None:
            callbacks.append(best)
        theta = _ThetaHistory(stage.name) if has_theta else None
        if theta is not None:
            callbacks.append(theta)
        stopping = None
        if stage.patience is not None:
            stopping = _Stopping(f"{stage.name}/val_loss", stage.patience, stage.min_change)
            callbacks.append(stopping)
        ts = time.perf_counter()
        with _quiet_lightning():
            trainer = L.Trainer(
                max_epochs=stage.epochs,
                max_time=None if max_time is None else timedelta(seconds=max_time - elapsed),
                accelerator="cpu",
                devices=1,
                precision="64-true",
                logger=logger if logger is not None else False,
                enable_checkpointing=False,
                enable_progress_bar=progress,
                enable_model_summary=False,
                num_sanity_val_steps=0,
                log_every_n_steps=1,
                limit_train_batches=stage.max_batches,
                callbacks=callbacks,
                gradient_clip_val=stage.grad_clip,
                gradient_clip_algorithm="norm",
            )
            trainer.fit(
                policy,
                train_dataloaders=datamodule.loader(stage.data, "train"),
                val_dataloaders=datamodule.loader(stage.data, "val"),
            )
        policy.objective = None
        history.update(rec.values)
        last = {k.split("/", 1)[1]: v[-1] for k, v in rec.values.items() if v}
        extra = best.restore(policy) if best is not None else {}
        if theta is not None:
            thetas.append(theta.record(_theta_names(policy)))
        ran = int(trainer.current_epoch)
        stop = {}
        if stopping is not None:  # the epoch it stopped at (1-based: epochs run), as a metric
            stop = {
                "stopped_early": stopping.stopped_epoch > 0,
                "metrics": {f"train/{stage.name}/epochs": float(ran)},
            }
        summaries.append(
            {
                "name": stage.name,
                "epochs": ran,
                "time_s": time.perf_counter() - ts,
                "skipped": False,
                **last,
                **extra,
                **stop,
            }
        )
    metrics = {k: v for s in summaries for k, v in (s.get("metrics") or {}).items()}
    return {
        "stages": summaries,
        "history": history,
        "theta": thetas,
        "metrics": metrics,
        "time_s": time.perf_counter() - t0,
    }


def _theta_names(policy: Policy) -> list[str]:
    """Names of the flattened ``mpc_parameters()``: the learned scalars' when they match one to
    one (the MPC's theta names, NN-MPC's log_W_u), else ``theta_0, theta_1, ...``."""
    n = sum(p.numel() for p in policy.mpc_parameters())
    names = list(policy.learned_scalars())
    return names if len(names) == n else [f"theta_{i}" for i in range(n)]
