"""Training curves from Lightning into an MLflow run: :class:`CurveLogger` writes every stage's
per-epoch values (kept apart from :mod:`mpcil.tracking`: Lightning is slow to import). The
figures are :mod:`mpcil.report.curves`; ``python -m mpcil.curves`` draws stored runs."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import lightning.pytorch.loggers as pl_loggers

__all__ = ["CurveLogger", "MetricSink"]


class MetricSink(Protocol):
    """What the logger writes to: a run with an id that takes metrics by step
    (:class:`mpcil.tracking.TrackedRun`, or any recorder of a row)."""

    run_id: str

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics at one step.

        Args:
            metrics: metric name -> value.
            step: the step (None: 0).
        """
        ...


class CurveLogger(pl_loggers.Logger):
    """A Lightning logger that writes training curves to a :class:`TrackedRun`.

    Used instead of Lightning's ``MLFlowLogger``, which builds its own client (on a file store
    unless told otherwise) and does not retry on a locked SQLite database. Epoch-level values
    (Lightning adds the ``epoch`` key to them) are logged with the epoch as the MLflow step, so
    curves have per-epoch steps; ``mpcil.algos`` prefixes the keys with the stage name
    (``sl/train_loss``), so stages do not overwrite each other, and this logger prefixes them
    with ``prefix`` (``train/sl/train_loss``), so that curves sit apart from Table 1's metrics.
    """

    def __init__(self, run: MetricSink, prefix: str = "train/") -> None:
        """Write to ``run`` with keys prefixed by ``prefix``.

        Args:
            run: where the curves go (a :class:`MetricSink`).
            prefix: prepended to every key (``train/``).
        """
        super().__init__()
        self.run = run
        self.prefix = prefix

    @property
    def name(self) -> str:
        """The logger's name for Lightning (``mpcil``)."""
        return "mpcil"

    @property
    def version(self) -> str:
        """The run's id (Lightning's version of the logger)."""
        return self.run.run_id

    def log_hyperparams(self, params: Any, *args: Any, **kwargs: Any) -> None:
        """Hyper-parameters are logged by the pipeline as run params; nothing to do here.

        Args:
            params: Lightning's hyper-parameters (ignored).
            *args: ignored.
            **kwargs: ignored.
        """

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log Lightning's metrics, at the epoch when they carry one (``epoch`` is dropped).

        Args:
            metrics: metric name -> value.
            step: Lightning's global step, used when there is no ``epoch`` key.
        """
        epoch = metrics.get("epoch")
        step = int(epoch) if epoch is not None else int(step or 0)
        clean = {f"{self.prefix}{k}": float(v) for k, v in metrics.items() if k != "epoch"}
        if clean:
            self.run.log_metrics(clean, step=step)
