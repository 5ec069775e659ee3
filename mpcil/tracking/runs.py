"""The store as mpcil writes it: :class:`Tracker` (experiments, sweeps, searches) and :class:`TrackedRun` (params, metrics, curves, artifacts)."""

from __future__ import annotations

import contextlib
import logging
import os
import random
import time
from collections.abc import Iterable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

from mpcil.tracking.leases import _age_key, is_stale
from mpcil.tracking.names import check_experiment_name
from mpcil.tracking.retry import with_retry
from mpcil.tracking.tags import (
    EXPERIMENT_KIND_TRAINING,
    HEARTBEAT_TIMEOUT,
    KIND_SWEEP,
    TAG_EXPERIMENT_KIND,
    TAG_HASH,
    TAG_KIND,
    TAG_PARENT,
    TAG_SWEEP_KEY,
)
from mpcil.tracking.uri import (
    TrackingError,
    _sqlite_path,
    is_database_uri,
    probe_database,
    probe_server,
    redact_uri,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from mlflow import MlflowClient
    from mlflow.entities import Run, RunInfo

__all__ = ["TrackedRun", "Tracker", "quiet_run_urls"]

log = logging.getLogger("mpcil.tracking")


@contextlib.contextmanager
def _store_setup_lock(uri: str) -> Iterator[None]:
    """An exclusive ``flock`` on ``<db>.lock`` beside a SQLite store (no-op for servers)."""
    db = _sqlite_path(uri)
    if db is None:
        yield
        return
    import fcntl

    try:
        db.parent.mkdir(parents=True, exist_ok=True)
        handle = open(db.with_name(db.name + ".lock"), "a")
    except OSError:  # a read-only directory: readers of an existing store need no lock
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def quiet_run_urls() -> None:
    """Stop MLflow printing "View run ... at: URL" lines to stdout for server URIs.

    stdout carries mpcil's own output (``python -m mpcil.table --format csv > t.csv``); the
    MLflow UI lists the runs anyway. ``MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT=false`` in the
    environment brings the lines back.
    """
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def _quiet_mlflow_logs() -> None:
    for name in ("alembic", "alembic.runtime.migration", "mlflow.store.db.utils"):
        logging.getLogger(name).setLevel(logging.WARNING)
    db_log = logging.getLogger("mlflow.store.db.utils")
    if _drop_raised not in db_log.filters:
        db_log.addFilter(_drop_raised)


def _drop_raised(record: logging.LogRecord) -> bool:
    """MLflow logs each database error's traceback, then raises it: the error is reported
    once, as one line (:func:`store_fault`), its traceback in the job's error file."""
    return not (record.levelno >= logging.ERROR and record.exc_info)


class TrackedRun:
    """One MLflow run written through a client with retries (what :mod:`mpcil.experiment.pipeline` logs to)."""

    def __init__(self, client: MlflowClient, run_id: str) -> None:
        """Write to the run ``run_id`` through ``client``.

        Args:
            client: the store's MLflow client.
            run_id: an existing run.
        """
        self.client = client
        self.run_id = run_id

    # params / tags / metrics
    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log params, 100 per batch call (MLflow's limit); values as strings, None as ``none``.

        Args:
            params: param name -> value.
        """
        from mlflow.entities import Param

        items = [Param(str(k), "none" if v is None else str(v)) for k, v in params.items()]
        for i in range(0, len(items), 100):
            with_retry(self.client.log_batch, self.run_id, params=items[i : i + 100])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags in one batch call; values as strings.

        Args:
            tags: tag name -> value.
        """
        from mlflow.entities import RunTag

        items = [RunTag(str(k), str(v)) for k, v in tags.items()]
        if items:
            with_retry(self.client.log_batch, self.run_id, tags=items)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics at one step and the current time, 500 per batch call.

        Args:
            metrics: metric name -> value (as float).
            step: the step of every value (None: 0).
        """
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(str(k), float(v), now, int(step or 0)) for k, v in metrics.items()]
        for i in range(0, len(items), 500):
            with_retry(self.client.log_batch, self.run_id, metrics=items[i : i + 500])

    def log_curve(self, name: str, values: Iterable[float], start_step: int = 0) -> None:
        """A training curve: ``values[i]`` at step ``start_step + i``, 500 points per batch call.

        Args:
            name: the metric name, e.g. ``train/bc/val_loss``.
            values: the curve's values.
            start_step: the step of the first value.
        """
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(name, float(v), now, start_step + i) for i, v in enumerate(values)]
        for i in range(0, len(items), 500):
            with_retry(self.client.log_batch, self.run_id, metrics=items[i : i + 500])

    # artifacts
    def log_file(self, local_path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Copy a local file into the run's artifacts.

        Args:
            local_path: the file.
            artifact_path: the artifact directory (None: the root).
        """
        with_retry(self.client.log_artifact, self.run_id, str(local_path), artifact_path)

    def log_text(self, text: str, artifact_file: str) -> None:
        """Write ``text`` as the artifact ``artifact_file``.

        Args:
            text: the file's content.
            artifact_file: its path in the run's artifacts.
        """
        with_retry(self.client.log_text, self.run_id, text, artifact_file)

    def log_dict(self, obj: Mapping[str, Any], artifact_file: str) -> None:
        """Write ``obj`` as JSON, or YAML when ``artifact_file`` ends in .yaml/.yml.

        Args:
            obj: a JSON-able mapping.
            artifact_file: its path in the run's artifacts.
        """
        with_retry(self.client.log_dict, self.run_id, dict(obj), artifact_file)

    def log_figure(self, figure: Figure, artifact_file: str) -> None:
        """Save a matplotlib figure as an image artifact (PNG for ``.png``).

        Args:
            figure: the figure.
            artifact_file: its path in the run's artifacts.
        """
        with_retry(self.client.log_figure, self.run_id, figure, artifact_file)

    # lifecycle
    def finish(self, status: str = "FINISHED") -> None:
        """End the run.

        Args:
            status: ``FINISHED``, ``FAILED`` or ``KILLED``.
        """
        with_retry(self.client.set_terminated, self.run_id, status)

    @property
    def info(self) -> RunInfo:
        """The run's current :class:`mlflow.entities.RunInfo` (status, times, name), read from the store."""
        return with_retry(self.client.get_run, self.run_id).info


class Tracker:
    """An MLflow experiment on a store: finds, creates and closes mpcil's runs.

    Args:
        uri: tracking URI, already resolved (:func:`resolve_uri`).
        experiment: experiment name, created on first use. With a SQLite store its artifacts go
            to ``mlartifacts/`` beside the database file.
        create: if False, a missing experiment is a :class:`TrackingError` (readers).
        artifact_location: where a new experiment keeps its artifacts (a shared path or an
            object-store URI such as ``s3://bucket/mlflow``). Required with a database URI
            (``postgresql://``...), where MLflow would otherwise write to ``./mlruns`` of each
            machine; default beside the database for SQLite, the server's choice for http(s).
    """

    def __init__(
        self,
        uri: str,
        experiment: str = "mpcil",
        create: bool = True,
        artifact_location: str | None = None,
    ) -> None:
        from mlflow.tracking import MlflowClient

        _quiet_mlflow_logs()
        quiet_run_urls()
        if not experiment:
            raise TrackingError("tracking.experiment must be a non-empty name")
        if create:  # a new experiment's artifacts go to <artifact root>/<name>
            check_experiment_name(experiment)
        if create and artifact_location is None and is_database_uri(uri):
            raise TrackingError(
                f"tracking.uri {redact_uri(uri)} is a database: set tracking.artifact_location to "
                "a location every machine reaches (a shared directory or s3://bucket/path); "
                "without it MLflow writes artifacts to ./mlruns of each machine"
            )
        if is_database_uri(uri):
            probe_database(uri)
        elif uri.startswith(("http:", "https:")):
            probe_server(uri)
        self.uri = uri
        self.artifact_location = artifact_location
        self.experiment_name = experiment
        # The first client on a new SQLite file creates and migrates its schema; two processes
        # doing so at once collide ("duplicate column"), so the set-up is serialised by a lock.
        with _store_setup_lock(self.uri):
            self.client = with_retry(MlflowClient, tracking_uri=uri)
            self.experiment_id = with_retry(self._ensure_experiment, create)

    def _ensure_experiment(self, create: bool = True) -> str:
        found = self.client.get_experiment_by_name(self.experiment_name)
        if found is None and not create:
            names = [e.name for e in self.client.search_experiments()]
            raise TrackingError(
                f"no MLflow experiment {self.experiment_name!r} at {self.uri}; "
                f"experiments there: {', '.join(names) or 'none'}"
            )
        if found is not None:
            if found.lifecycle_stage == "deleted":
                raise TrackingError(
                    f"MLflow experiment {self.experiment_name!r} is deleted; "
                    "restore it or choose another tracking.experiment"
                )
            if TAG_EXPERIMENT_KIND not in (found.tags or {}):  # a store made before the tag
                self._mark_training(found.experiment_id, required=create)
            return found.experiment_id
        location = self.artifact_location
        db = _sqlite_path(self.uri)
        if location is None and db is not None:
            location = (db.parent / "mlartifacts" / self.experiment_name).as_uri()
        try:
            return self.client.create_experiment(
                self.experiment_name,
                artifact_location=location,
                tags={TAG_EXPERIMENT_KIND: EXPERIMENT_KIND_TRAINING},
            )
        except Exception as exc:  # created concurrently by another job
            found = self.client.get_experiment_by_name(self.experiment_name)
            if found is None:
                raise exc
            if TAG_EXPERIMENT_KIND not in (found.tags or {}):
                self._mark_training(found.experiment_id)
            return found.experiment_id

    def _mark_training(self, experiment_id: str, required: bool = True) -> None:
        """Tag an experiment as model training (``mlflow.experimentKind``), which the MLflow UI
        reads to show runs rather than GenAI traces; a kind someone chose is never replaced.

        Args:
            experiment_id: the experiment.
            required: if False (a reader, maybe of a read-only store), a failed write is ignored.
        """
        try:
            with_retry(
                self.client.set_experiment_tag,
                experiment_id,
                TAG_EXPERIMENT_KIND,
                EXPERIMENT_KIND_TRAINING,
            )
        except Exception:  # the tag only changes how the UI opens (re-raised if required)
            if required:
                raise
            log.debug("mpcil: experiment %s not tagged as model training", experiment_id)

    # ------------------------------------------------------------------ queries
    def search(
        self, filter_string: str = "", max_results: int = 5000, order_by: list[str] | None = None
    ) -> list[Run]:
        """Runs of the experiment matching an MLflow filter string.

        Args:
            filter_string: an MLflow search filter, e.g. ``tags.`mpcil.kind` = 'row'`` ("": all).
            max_results: at most this many runs.
            order_by: MLflow order clauses (default: newest first).

        Returns:
            The runs.
        """
        return with_retry(
            self.client.search_runs,
            [self.experiment_id],
            filter_string,
            max_results=max_results,
            order_by=order_by or ["attributes.start_time DESC"],
        )

    def find_finished(self, config_hash_value: str) -> Run | None:
        """The newest FINISHED row run with this config hash (the resume lookup).

        Args:
            config_hash_value: the run's config hash (:func:`mpcil.tracking.keys.config_hash`).

        Returns:
            The run, or None.
        """
        runs = self.search(
            f"tags.`{TAG_HASH}` = '{config_hash_value}' and attributes.status = 'FINISHED'",
            max_results=1,
        )
        return runs[0] if runs else None

    def find_sweep(self, key: str) -> Run | None:
        """The newest parent run of the sweep ``key``.

        Args:
            key: the sweep key (:func:`mpcil.tracking.keys.sweep_key`).

        Returns:
            The run, or None.
        """
        runs = self.search(
            f"tags.`{TAG_SWEEP_KEY}` = '{key}' and tags.`{TAG_KIND}` = '{KIND_SWEEP}'",
            max_results=1,
        )
        return runs[0] if runs else None

    def children(self, parent_run_id: str) -> list[Run]:
        """The runs whose parent is ``parent_run_id`` (a sweep's rows).

        Args:
            parent_run_id: the parent run.

        Returns:
            The runs, newest first.
        """
        return self.search(f"tags.`{TAG_PARENT}` = '{parent_run_id}'")

    def run_count(self) -> int:
        """Number of runs in the experiment (any kind, any status).

        Returns:
            The count.
        """
        return len(self.search())

    # ------------------------------------------------------------------ lifecycle
    def start_run(
        self, name: str, tags: Mapping[str, Any] | None = None, parent_run_id: str | None = None
    ) -> TrackedRun:
        """Create a RUNNING run.

        Args:
            name: the run name.
            tags: its tags.
            parent_run_id: its parent (tag ``mlflow.parentRunId``), or None.

        Returns:
            The new run.
        """
        all_tags = {str(k): str(v) for k, v in (tags or {}).items()}
        if parent_run_id:
            all_tags[TAG_PARENT] = parent_run_id
        run = with_retry(self.client.create_run, self.experiment_id, tags=all_tags, run_name=name)
        return TrackedRun(self.client, run.info.run_id)

    def open_run(self, run_id: str) -> TrackedRun:
        """An existing run to write to.

        Args:
            run_id: the run.

        Returns:
            A :class:`TrackedRun` on the experiment's client.
        """
        return TrackedRun(self.client, run_id)

    def set_status(self, run_id: str, status: str) -> None:
        """Set a run's status (``RUNNING`` again, or terminated).

        Args:
            run_id: the run.
            status: ``RUNNING``, ``FINISHED``, ``FAILED`` or ``KILLED``.
        """
        if status == "RUNNING":
            with_retry(self.client.update_run, run_id, status="RUNNING")
        else:
            with_retry(self.client.set_terminated, run_id, status)

    def kill_stale(
        self, filter_string: str, keep: Iterable[str] = (), timeout: float = HEARTBEAT_TIMEOUT
    ) -> list[str]:
        """Mark RUNNING runs matching ``filter_string`` KILLED if their heartbeat is stale.

        A run whose heartbeat (tag ``mpcil.heartbeat``, else its start time) is younger than
        ``timeout`` seconds belongs to a live job, maybe of a concurrent launch, and is kept.

        Args:
            filter_string: an MLflow filter ("": every RUNNING run).
            keep: run ids never killed.
            timeout: heartbeat age (s) beyond which a run is stale.

        Returns:
            The ids of the runs marked KILLED.
        """
        keep = set(keep)
        stale = self.search(
            f"{filter_string} and attributes.status = 'RUNNING'"
            if filter_string
            else "attributes.status = 'RUNNING'"
        )
        ids = [r.info.run_id for r in stale if r.info.run_id not in keep and is_stale(r, timeout)]
        for run_id in ids:
            self.set_status(run_id, "KILLED")
        return ids

    def delete(self, run_id: str) -> None:
        """Delete a run (it leaves the experiment's listings; MLflow keeps it restorable).

        Args:
            run_id: the run.
        """
        with_retry(self.client.delete_run, run_id)

    def open_sweep(
        self, key: str, name: str, tags: Mapping[str, Any] | None = None
    ) -> tuple[TrackedRun, bool]:
        """The parent run of the sweep ``key``: reused (set RUNNING again) or created.

        On reuse, children still RUNNING with a stale heartbeat (a sweep killed part-way) are marked
        KILLED; they do not count and their rows run again. Two launches of the same sweep at once end
        with one parent: a launch that sees another parent with this key after creating its own
        deletes its own and uses the other.

        Args:
            key: the sweep key.
            name: the run name of a new parent.
            tags: more tags of a new parent.

        Returns:
            ``(run, reused)``.

        Raises:
            TrackingError: no parent could be settled in 20 attempts.
        """
        for attempt in range(20):
            found = self._sweeps(key)
            if found:
                break
            all_tags = {TAG_KIND: KIND_SWEEP, TAG_SWEEP_KEY: key, **(tags or {})}
            mine = self.start_run(name, all_tags)
            # write, then read (as claim_row): seeing no other parent makes this one the parent
            if not [r for r in self._sweeps(key) if r.info.run_id != mine.run_id]:
                return mine, False
            self.delete(mine.run_id)
            time.sleep(random.uniform(0.0, 0.2 * 2 ** min(attempt, 4)))
        else:
            raise TrackingError(f"could not open the parent run of sweep {key[:12]}")
        run_id = found[0].info.run_id
        self.kill_stale(f"tags.`{TAG_PARENT}` = '{run_id}'")
        self.set_status(run_id, "RUNNING")
        return TrackedRun(self.client, run_id), True

    def _sweeps(self, key: str) -> list[Run]:
        runs = self.search(
            f"tags.`{TAG_SWEEP_KEY}` = '{key}' and tags.`{TAG_KIND}` = '{KIND_SWEEP}'",
            order_by=["attributes.start_time ASC"],
        )
        return sorted(runs, key=_age_key)
