"""The MLflow record of mpcil: store URIs, runs, params, metrics, curves, artifacts, resume keys.

Plain Python (no Hydra): the apps pass plain dicts. The embedded default store is SQLite
(``sqlite:///mlflow.db``, resolved against the launch directory); MLflow 3 no longer accepts the
old ``./mlruns`` file store, so every client here is built with an explicit tracking URI.
SQLite serialises writers, so calls that hit ``database is locked`` (two joblib jobs writing at
once) are retried with back-off. See docs/tracking.md.

One job per module; this package re-exports their public names:

- :mod:`~mpcil.tracking.uri`: store URIs (resolve, tell SQLite from a server, probe, redact);
- :mod:`~mpcil.tracking.names`: experiment names (a name, never a path);
- :mod:`~mpcil.tracking.faults`: a store checked before any run, a store fault as one line;
- :mod:`~mpcil.tracking.keys`: resume keys (the config hash and what it leaves out);
- :mod:`~mpcil.tracking.retry`: calls retried while SQLite is locked;
- :mod:`~mpcil.tracking.provenance`: git commit and library versions;
- :mod:`~mpcil.tracking.runs`: :class:`Tracker` and :class:`TrackedRun`;
- :mod:`~mpcil.tracking.leases`: heartbeats, stale runs, the claim of a row;
- :mod:`~mpcil.tracking.handoff`: the files between a launcher and its jobs;
- :mod:`~mpcil.tracking.tags`: the tags and file names they share;
- and :mod:`~mpcil.tracking.store`, :mod:`~mpcil.tracking.resume`, :mod:`~mpcil.tracking.curves`,
  :mod:`~mpcil.tracking.numerics`, :mod:`~mpcil.tracking.plugins`.

May import: :mod:`mpcil.policies` and :mod:`mpcil.core` (the provenance of the compiled
paths); nothing above it.
"""

from __future__ import annotations

from mpcil.tracking.faults import SQLITE_HEADER, store_fault, store_problem
from mpcil.tracking.handoff import read_parent_file, write_parent_file
from mpcil.tracking.keys import HASH_DEFAULTS, HASH_EXCLUDE, config_hash, sweep_key, sweep_overrides
from mpcil.tracking.leases import (
    Heartbeat,
    claim_row,
    heartbeat_of,
    is_stale,
    latest_attempts,
    owner_gone,
    owner_tag,
    read_job_files,
    write_job_file,
)
from mpcil.tracking.names import (
    EXPERIMENT_NAME_BYTES,
    check_experiment_name,
    experiment_name_problem,
)
from mpcil.tracking.provenance import LIBRARIES, git_info, library_versions
from mpcil.tracking.retry import with_retry
from mpcil.tracking.runs import TrackedRun, Tracker, quiet_run_urls
from mpcil.tracking.tags import (
    EXPERIMENT_KIND_TRAINING,
    HEARTBEAT_INTERVAL,
    HEARTBEAT_TIMEOUT,
    JOB_FILE,
    KIND_REPORT,
    KIND_ROW,
    KIND_SWEEP,
    PARENT_ENV,
    PARENT_FILE,
    TAG_EXPERIMENT_KIND,
    TAG_HASH,
    TAG_HEARTBEAT,
    TAG_KIND,
    TAG_OWNER,
    TAG_PARENT,
    TAG_ROW,
    TAG_SWEEP_KEY,
)
from mpcil.tracking.uri import (
    DEFAULT_URI,
    TrackingError,
    is_database_uri,
    probe_database,
    probe_server,
    redact_uri,
    resolve_uri,
)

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
    "DEFAULT_URI",
    "TrackingError",
    "is_database_uri",
    "probe_database",
    "probe_server",
    "redact_uri",
    "resolve_uri",
    "EXPERIMENT_NAME_BYTES",
    "check_experiment_name",
    "experiment_name_problem",
    "SQLITE_HEADER",
    "store_fault",
    "store_problem",
    "HASH_DEFAULTS",
    "HASH_EXCLUDE",
    "config_hash",
    "sweep_key",
    "sweep_overrides",
    "with_retry",
    "LIBRARIES",
    "git_info",
    "library_versions",
    "TrackedRun",
    "Tracker",
    "quiet_run_urls",
    "Heartbeat",
    "claim_row",
    "heartbeat_of",
    "is_stale",
    "latest_attempts",
    "owner_gone",
    "owner_tag",
    "read_job_files",
    "write_job_file",
    "read_parent_file",
    "write_parent_file",
]
