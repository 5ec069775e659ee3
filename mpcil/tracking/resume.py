"""Is this job already done? The resume lookup a job makes before its heavy imports.

A job whose config hash (:func:`mpcil.tracking.config_hash`) has a FINISHED run reuses it and
trains nothing (docs/tracking.md). Asking that through MLflow costs the import of MLflow and
of its store (seconds) and several round trips; on the embedded SQLite store this module asks
the database file itself, read-only, in one query: the newest active FINISHED run of the
experiment with that hash, and its latest metrics. Any other store, and any doubt (no file, no
such experiment, a schema it does not know, a lock that does not clear: :class:`LookupError`),
is the caller's to ask through :meth:`mpcil.tracking.Tracker.find_finished`, the lookup of
record; the lease of a job that does train (:func:`mpcil.tracking.claim_row`) is unchanged.

Plain Python (no Hydra, no MLflow import on the SQLite path).
"""

from __future__ import annotations

import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

from mpcil.tracking import TAG_HASH, TAG_ROW

__all__ = ["Finished", "sqlite_finished"]

LOCK_TIMEOUT = 30.0
"""Seconds a read waits for a writer's lock on the SQLite file before giving up (then the
lookup goes through MLflow, which retries on its own)."""

_QUERY = """
SELECT r.run_uuid, r.name FROM runs AS r JOIN tags AS t ON t.run_uuid = r.run_uuid
WHERE r.experiment_id = ? AND r.status = 'FINISHED' AND r.lifecycle_stage = 'active'
  AND t.key = ? AND t.value = ?
ORDER BY r.start_time DESC, r.run_uuid LIMIT 1
"""
"""MLflow's ``search_runs`` of :meth:`~mpcil.tracking.Tracker.find_finished`: active runs only,
newest first, ties broken by run id as MLflow's SQL store breaks them."""


@dataclass(frozen=True)
class Finished:
    """A FINISHED run found for a config hash.

    Attributes:
        run_id: the run's id.
        metrics: its latest value of each metric (what ``MlflowClient.get_run`` reports).
        name: its run name.
        row: its row label (tag ``mpcil.row``; None if it has none).
    """

    run_id: str
    metrics: dict[str, float] = field(default_factory=dict)
    name: str = ""
    row: str | None = None


def _sqlite_file(uri: str) -> Path | None:
    prefix = "sqlite:///"
    return Path(uri[len(prefix) :]) if uri.startswith(prefix) else None


def sqlite_finished(uri: str, experiment: str, key: str) -> Finished | None:
    """The newest FINISHED run with config hash ``key`` in a SQLite store, read directly.

    Args:
        uri: a resolved ``sqlite:///`` tracking URI (:func:`mpcil.tracking.resolve_uri`).
        experiment: the experiment's name.
        key: the config hash.

    Returns:
        The run, or None when the store has no such run.

    Raises:
        LookupError: the file cannot answer for sure (missing, not an MLflow store, a schema
            or an experiment it cannot read); the caller then asks MLflow.
    """
    path = _sqlite_file(uri)
    if path is None or not path.is_file():
        raise LookupError(f"not a SQLite store file: {uri}")
    try:
        con = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True, timeout=LOCK_TIMEOUT)
    except sqlite3.Error as exc:
        raise LookupError(str(exc)) from None
    try:
        found = con.execute(
            "SELECT experiment_id, lifecycle_stage FROM experiments WHERE name = ?", (experiment,)
        ).fetchall()
        if len(found) != 1 or found[0][1] != "active":
            raise LookupError(f"experiment {experiment!r}: {len(found)} rows")  # MLflow says why
        row = con.execute(_QUERY, (found[0][0], TAG_HASH, key)).fetchone()
        if row is None:
            return None
        metrics = {
            str(name): math.nan if is_nan else float(value)
            for name, value, is_nan in con.execute(
                "SELECT key, value, is_nan FROM latest_metrics WHERE run_uuid = ?", (row[0],)
            )
        }
        label = con.execute(
            "SELECT value FROM tags WHERE run_uuid = ? AND key = ?", (row[0], TAG_ROW)
        ).fetchone()
        return Finished(str(row[0]), metrics, str(row[1] or ""), label and str(label[0]))
    except sqlite3.Error as exc:
        raise LookupError(str(exc)) from None
    finally:
        con.close()
