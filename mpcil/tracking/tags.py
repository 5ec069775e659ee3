"""The tags and files by which mpcil's runs, sweeps and jobs know each other."""

from __future__ import annotations

__all__ = [
    "EXPERIMENT_KIND_TRAINING",
    "HEARTBEAT_INTERVAL",
    "HEARTBEAT_TIMEOUT",
    "JOB_FILE",
    "KIND_REPORT",
    "KIND_ROW",
    "KIND_SWEEP",
    "PARENT_ENV",
    "PARENT_FILE",
    "TAG_EXPERIMENT_KIND",
    "TAG_HASH",
    "TAG_HEARTBEAT",
    "TAG_KIND",
    "TAG_OWNER",
    "TAG_PARENT",
    "TAG_ROW",
    "TAG_SWEEP_KEY",
]

TAG_HASH = "mpcil.config_hash"

TAG_KIND = "mpcil.kind"

TAG_ROW = "mpcil.row"

TAG_SWEEP_KEY = "mpcil.sweep_key"

TAG_PARENT = "mlflow.parentRunId"

TAG_HEARTBEAT = "mpcil.heartbeat"
"""Unix time (s) of a RUNNING run's last sign of life, refreshed by :class:`Heartbeat`."""

TAG_OWNER = "mpcil.owner"
"""``host:pid`` of the process holding a RUNNING run."""

TAG_EXPERIMENT_KIND = "mlflow.experimentKind"
"""The experiment tag from which the MLflow UI reads what an experiment holds."""

EXPERIMENT_KIND_TRAINING = "custom_model_development"
"""Its value for training runs (the UI's "Machine learning" / "Model training" kind); untagged,
the UI guesses the kind. MLflow 3.18's per-browser "GenAI | Model training" switch takes
precedence over the tag: :mod:`mpcil.report.mlflow_ui`'s links set that mode themselves."""

HEARTBEAT_INTERVAL = 5.0
"""Seconds between two heartbeats of a live run."""

HEARTBEAT_TIMEOUT = 60.0
"""A RUNNING run whose heartbeat is older than this (s) is stale: its process is gone."""

JOB_FILE = "mpcil_job.json"
"""File in a job's output directory saying what the job did (run id, status, error)."""

KIND_ROW, KIND_SWEEP, KIND_REPORT = "row", "sweep", "report"

PARENT_FILE = "mlflow_parent_run.json"
"""File in a sweep's directory through which the sweep callback hands its parent run to jobs."""

PARENT_ENV = "MPCIL_PARENT_RUN_ID"
"""Environment variable carrying the parent run id to local (joblib) workers."""
