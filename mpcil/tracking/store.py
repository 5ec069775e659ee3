"""The MLflow store as a user reaches it: the readers open an existing one, the app says how to
look at the one it wrote.

    tracker = open_store(args.tracking_uri, args.experiment)   # table, findings, recompute
    for line in results_commands(uri, "mpcil", launch_dir):    # the end of a run or a sweep
        print(line)

The reading apps (``python -m mpcil.table``, ``mpcil.findings``, ``mpcil.recompute``) never
create a store: a SQLite file that does not exist is one :class:`mpcil.tracking.TrackingError`
line (each app exits 2 on it), checked before MLflow could create the file or its directory.
Plain Python, no Hydra.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from mpcil.tracking import DEFAULT_URI, Tracker, TrackingError, redact_uri, resolve_uri

__all__ = ["ENV_URI", "open_store", "reader_uri", "results_commands"]

ENV_URI = "MLFLOW_TRACKING_URI"
"""The environment variable a reader's default store comes from (else :data:`DEFAULT_URI`)."""

_SQLITE = "sqlite:///"


def reader_uri(tracking_uri: str | None, base_dir: str | os.PathLike | None = None) -> str:
    """The store a reader reads: ``tracking_uri``, else ``$MLFLOW_TRACKING_URI``, else
    ``sqlite:///mlflow.db``; a relative SQLite path is resolved against ``base_dir`` (default:
    the current directory).

    Args:
        tracking_uri: the reader's ``--tracking-uri`` (None: the default).
        base_dir: where a relative SQLite path is (default: the current directory).

    Returns:
        The resolved URI (:func:`mpcil.tracking.resolve_uri`).

    Raises:
        TrackingError: a SQLite store whose file does not exist (nothing is created), or a URI
            :func:`mpcil.tracking.resolve_uri` rejects.
    """
    uri = (tracking_uri or os.environ.get(ENV_URI) or DEFAULT_URI).strip()
    if uri.startswith(_SQLITE) and uri[len(_SQLITE) :] not in ("", ":memory:"):
        path = Path(uri[len(_SQLITE) :]).expanduser()
        if not path.is_absolute():
            path = Path(base_dir if base_dir is not None else Path.cwd()) / path
        if not path.is_file():
            raise TrackingError(
                f"no MLflow store at {path.resolve()}; run python -m mpcil.run -m "
                "experiment=table1 first, or pass --tracking-uri"
            )
    return resolve_uri(uri, base_dir)


def open_store(
    tracking_uri: str | None, experiment: str, base_dir: str | os.PathLike | None = None
) -> Tracker:
    """A reader's :class:`Tracker` on an existing store and experiment (:func:`reader_uri`).

    Args:
        tracking_uri: the reader's ``--tracking-uri`` (None: the default).
        experiment: the MLflow experiment, which must exist.
        base_dir: where a relative SQLite path is (default: the current directory).

    Returns:
        The tracker.

    Raises:
        TrackingError: no such store, or no such experiment in it (one line each).
    """
    return Tracker(reader_uri(tracking_uri, base_dir), experiment, create=False)


def results_commands(
    uri: str, experiment: str = "mpcil", base_dir: str | os.PathLike | None = None
) -> list[str]:
    """The lines that say how to see the results in the store ``uri`` (resolved).

    The table command (``python -m mpcil.table``, with ``--tracking-uri`` unless ``uri`` is
    the default store of ``base_dir`` and ``--experiment`` unless it is ``mpcil``) and the
    MLflow UI: ``mlflow ui --backend-store-uri <uri>`` for a SQLite or database store, the
    server's own address for an http(s) store.

    Args:
        uri: the tracking URI the runs went to (:func:`mpcil.tracking.resolve_uri`'d).
        experiment: the MLflow experiment.
        base_dir: the launch directory (default: the current directory).

    Returns:
        Two lines, ``mpcil: the table: ...`` and ``mpcil: the runs: ...``.
    """
    default = resolve_uri(DEFAULT_URI, base_dir)
    table = ["python", "-m", "mpcil.table"]
    if uri != default:
        table += ["--tracking-uri", redact_uri(uri)]
    if experiment != "mpcil":
        table += ["--experiment", experiment]
    scheme = uri.split(":", 1)[0].lower()
    if scheme in ("http", "https"):
        ui = f"open {uri} (the tracking server's UI)"
    else:
        shown = DEFAULT_URI if uri == default else redact_uri(uri)
        ui = shlex.join(["mlflow", "ui", "--backend-store-uri", shown])
    return [f"mpcil: the table: {shlex.join(table)}", f"mpcil: the runs: {ui}"]
