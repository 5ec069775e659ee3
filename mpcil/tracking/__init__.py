"""The MLflow record of mpcil: store URIs, runs, params, metrics, curves, artifacts, resume keys.

Plain Python (no Hydra): the apps pass plain dicts. The embedded default store is SQLite
(``sqlite:///mlflow.db``, resolved against the launch directory); MLflow 3 no longer accepts the
old ``./mlruns`` file store, so every client here is built with an explicit tracking URI.
SQLite serialises writers, so calls that hit ``database is locked`` (two joblib jobs writing at
once) are retried with back-off. See docs/tracking.md.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import random
import re
import subprocess
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "DEFAULT_URI",
    "HASH_EXCLUDE",
    "HASH_DEFAULTS",
    "KIND_ROW",
    "KIND_SWEEP",
    "KIND_REPORT",
    "PARENT_FILE",
    "TAG_HASH",
    "TAG_KIND",
    "TAG_PARENT",
    "TAG_ROW",
    "TAG_SWEEP_KEY",
    "TAG_HEARTBEAT",
    "TAG_OWNER",
    "TAG_EXPERIMENT_KIND",
    "EXPERIMENT_KIND_TRAINING",
    "HEARTBEAT_INTERVAL",
    "HEARTBEAT_TIMEOUT",
    "TrackingError",
    "Heartbeat",
    "claim_row",
    "is_stale",
    "latest_attempts",
    "write_job_file",
    "read_job_files",
    "Tracker",
    "TrackedRun",
    "resolve_uri",
    "config_hash",
    "sweep_key",
    "sweep_overrides",
    "git_info",
    "library_versions",
    "with_retry",
    "quiet_run_urls",
    "is_database_uri",
    "probe_server",
    "redact_uri",
    "store_fault",
    "store_problem",
    "write_parent_file",
    "read_parent_file",
]

DEFAULT_URI = "sqlite:///mlflow.db"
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

HASH_EXCLUDE = (
    "hydra",
    "tracking",
    "threads",
    "progress",
    "info",
    "objective",
    "limits",
    "findings",
)
"""Top-level config keys that do not change a run's result (launcher, output paths, tracking,
resources, display), hence left out of the resume hash."""

HASH_DEFAULTS: dict[tuple[str, ...], Any] = {
    ("demos", "allow_constant"): [],
    ("track",): {
        "_target_": "mpcil.core.track.Track.paper",
        "seed": 0,
        "length": 1200.0,
        "lane_width": 3.5,
    },
    ("budget", "ceiling_laps"): 10,
    ("budget", "ceiling_drivers"): 4,
    ("budget", "stop_patience"): None,
    ("budget", "stop_min_change"): 0.0,
    ("budget", "val_share"): None,
}
"""Keys added after runs were recorded, by their path in the config (``(group, key)``, or
``(key,)`` for a top-level key), left out of the resume hash while they hold their default
(which computes what the runs before them did, or what ``mpcil.recompute`` adds to them), so those finished runs are still reused; any
other value enters the hash. ``track``: the paper's road (docs/track.md)."""

_LOCKED = ("database is locked", "database table is locked", "locked")
_SERVER_SCHEMES = ("http", "https", "databricks", "postgresql", "mysql", "mssql")

LIBRARIES = (
    "mpcil",
    "numpy",
    "scipy",
    "torch",
    "lightning",
    "casadi",
    "cvxpy",
    "cvxpylayers",
    "mlflow",
    "hydra-core",
    "omegaconf",
    "pandas",
    "scikit-learn",
    "matplotlib",
)

T = TypeVar("T")
log = logging.getLogger(__name__)


class TrackingError(ValueError):
    """Bad tracking configuration (unsupported URI, unknown run)."""


# --------------------------------------------------------------------------- store URIs
def resolve_uri(
    uri: str | None, base_dir: str | os.PathLike | None = None, make_dirs: bool = True
) -> str:
    """Return an MLflow tracking URI with a relative SQLite path made absolute.

    ``sqlite:///mlflow.db`` is relative to ``base_dir`` (default: the current directory): the
    directory the command was launched from, never a job's output directory. Server and
    database URIs pass through. A bare path or ``file:`` URI is rejected (MLflow 3 refuses file
    stores). With ``make_dirs`` a SQLite file's missing directories are created.
    """
    uri = (uri or DEFAULT_URI).strip()
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    if uri.startswith("sqlite:"):
        prefix = "sqlite:///"
        if not uri.startswith(prefix):
            raise TrackingError(
                f"tracking.uri {uri!r}: expected sqlite:///relative.db or "
                "sqlite:////absolute/path.db"
            )
        path = uri[len(prefix) :]
        if path in ("", ":memory:"):
            raise TrackingError(
                f"tracking.uri {uri!r}: an in-memory SQLite store keeps nothing; "
                "give a file, e.g. sqlite:///mlflow.db"
            )
        p = Path(path)
        if not p.is_absolute():
            p = (base / p).resolve()
        if make_dirs:
            p.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{p}"
    scheme = uri.split(":", 1)[0].split("+", 1)[0].lower() if ":" in uri else ""
    if scheme in _SERVER_SCHEMES:
        return uri
    raise TrackingError(
        f"tracking.uri {uri!r} is not supported: MLflow 3 refuses file stores. Accepted: "
        "sqlite:///path.db (embedded), http(s)://host:port (a tracking server), or a database "
        "URI (postgresql://, mysql://, mssql://)"
    )


def is_database_uri(uri: str) -> bool:
    """True for a database store (``postgresql://``, ``mysql://``, ``mssql://``), not a server."""
    scheme = uri.split(":", 1)[0].split("+", 1)[0].lower() if ":" in uri else ""
    return scheme in ("postgresql", "mysql", "mssql")


def probe_database(uri: str, timeout: float = 10.0) -> None:
    """Connect once to a database store; a TrackingError at once if it cannot be reached.

    MLflow itself retries a failing database for about 100 s, logging a traceback each time.
    A missing driver raises ModuleNotFoundError (the ``postgres`` extra installs psycopg).
    """
    import sqlalchemy

    args = {"connect_timeout": int(timeout)} if uri.startswith("postgresql") else {}
    engine = sqlalchemy.create_engine(uri, connect_args=args)
    try:
        with engine.connect():
            pass
    except sqlalchemy.exc.SQLAlchemyError as exc:
        reason = " ".join(str(getattr(exc, "orig", None) or exc).split())
        raise TrackingError(
            f"cannot reach the database {redact_uri(uri)}: {reason[:300]}"
        ) from None
    finally:
        engine.dispose()


def probe_server(uri: str, timeout: float = 10.0) -> None:
    """Ask a tracking server once (``GET <uri>/health``); a TrackingError if nothing answers.

    MLflow's client retries a server that does not answer for minutes (7 tries with back-off)
    before its first error. Any HTTP answer, even an error status (a proxy asking for
    credentials), counts as reachable: only a refused or timed-out connection fails here.

    Args:
        uri: an ``http(s)://`` tracking URI.
        timeout: seconds to wait for the answer.

    Raises:
        TrackingError: one line with the reason.
    """
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout):
            return
    except urllib.error.HTTPError:
        return  # it answered
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "reason", None) or exc
        raise TrackingError(
            f"cannot reach the tracking server {redact_uri(uri)}: "
            f"{' '.join(str(reason).split())[:300]}"
        ) from None


def redact_uri(uri: str) -> str:
    """A URI without its password (``postgresql://user:***@host/db``)."""
    import re

    return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", uri)


EXPERIMENT_NAME_BYTES = 255
"""Longest experiment name (UTF-8 bytes): one directory name on common file systems."""


def experiment_name_problem(name: Any) -> str | None:
    """Why ``name`` cannot be an experiment's name, or ``None``.

    A new experiment's artifacts go to ``<artifact root>/<name>`` (``mlartifacts/`` beside a
    SQLite store), so a name must be one directory name: a path (``/abs/path``, ``../x``,
    ``a/b``) would put them outside the store's artifact root.

    Args:
        name: the proposed name (``tracking.experiment``).

    Returns:
        What is wrong with it, or ``None`` for a usable name.
    """
    if not isinstance(name, str) or not name.strip():
        return "is empty"
    if "/" in name or "\\" in name:
        return "is a path (it contains '/' or '\\')"
    if name.strip() in (".", ".."):
        return f"is the directory {name.strip()!r}"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "contains control characters"
    if len(name.encode("utf-8", "surrogatepass")) > EXPERIMENT_NAME_BYTES:
        return f"is longer than {EXPERIMENT_NAME_BYTES} bytes"
    return None


def check_experiment_name(name: Any, key: str = "tracking.experiment") -> str:
    """``name`` if it is a usable experiment name (:func:`experiment_name_problem`).

    Args:
        name: the proposed name.
        key: how the caller calls it, for the message.

    Returns:
        ``name``.

    Raises:
        TrackingError: one line naming the value and what is accepted.
    """
    problem = experiment_name_problem(name)
    if problem is not None:
        shown = name if isinstance(name, str) else repr(name)
        shown = re.sub(r"[\x00-\x1f\x7f]", lambda m: repr(m.group())[1:-1], shown)
        shown = shown if len(shown) <= 120 else shown[:120] + "..."
        raise TrackingError(
            f"{key}={shown} {problem}; accepted: a name, not a path (no '/' or '\\', not '.' "
            f"or '..', no control characters, at most {EXPERIMENT_NAME_BYTES} bytes), e.g. "
            f"{key}=mpcil or {key}=my-study_2"
        )
    return name


def _sqlite_path(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


SQLITE_HEADER = b"SQLite format 3\x00"
"""The first 16 bytes of every SQLite database file."""
_STORE_ACCEPTED = (
    "accepted: a SQLite file (an MLflow store, or a new one) in a directory this user can "
    "write, on a file system with free space, e.g. tracking.uri=sqlite:///mlflow.db"
)


def _declared_size(head: bytes) -> int | None:
    """The size (bytes) a SQLite header says its file has, or None if it does not say."""
    if len(head) < 100:
        return None
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    if pages == 0 or head[24:28] != head[92:96]:  # the in-header size is not valid
        return None
    return page * pages


def _truncated(db: Path) -> tuple[int, int] | None:
    """``(size, declared)`` if the SQLite file ``db`` is shorter than its header says.

    A suspicion from the raw bytes is confirmed under a read transaction (a writer of another
    process may be between writing the header and extending the file)."""
    import sqlite3

    with open(db, "rb") as f:
        declared = _declared_size(f.read(100))
    if declared is None or db.stat().st_size >= declared:
        return None
    try:
        con = sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True, timeout=10)
    except sqlite3.Error:
        return db.stat().st_size, declared
    try:
        con.execute("BEGIN")
        con.execute("SELECT count(*) FROM sqlite_master").fetchone()  # takes the shared lock
        with open(db, "rb") as f:
            declared = _declared_size(f.read(100))
        size = db.stat().st_size
        return (size, declared) if declared is not None and size < declared else None
    except sqlite3.DatabaseError:
        return db.stat().st_size, declared or 0
    finally:
        con.close()


def _read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def store_problem(uri: str) -> str | None:
    """What keeps the SQLite store ``uri`` from recording runs, or None (nothing written).

    Checked before any run exists (the preflight): the path is a directory or not a regular
    file, the file is not a SQLite database or is shorter than its header says (truncated),
    the file or its directory is read-only or not writable by this user (SQLite writes its
    journal beside the file), or the file system has no free block. A missing file is fine if
    the nearest existing directory above it is writable (it is created). Server and database
    URIs are not checked here (:func:`probe_database`).

    Args:
        uri: a resolved tracking URI (:func:`resolve_uri`; other schemes return None).

    Returns:
        One line naming the store, what is wrong and what is accepted, or None.
    """
    db = _sqlite_path(uri)
    if db is None:
        return None
    where = f"tracking.uri={uri}"
    existing = db
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing != db:  # a new store: its nearest existing ancestor must be a writable dir
        if not existing.is_dir():
            return f"{where}: {existing} is not a directory, so the store cannot be made; " + (
                _STORE_ACCEPTED
            )
        problem = _dir_problem(existing)
        return None if problem is None else f"{where}: {existing} {problem}; {_STORE_ACCEPTED}"
    if db.is_dir():
        return f"{where}: {db} is a directory, not a SQLite file; {_STORE_ACCEPTED}"
    if not db.is_file():
        return f"{where}: {db} is not a regular file; {_STORE_ACCEPTED}"
    try:
        size = db.stat().st_size
        with open(db, "rb") as f:
            head = f.read(100)
        if size and not head.startswith(SQLITE_HEADER[: len(head)]) or 0 < size < 16:
            return (
                f"{where}: {db} is not a SQLite database (it does not start with the SQLite "
                f"header; {size} bytes); {_STORE_ACCEPTED}"
            )
        short = _truncated(db) if size else None
    except OSError as exc:
        return f"{where}: {db} cannot be read ({exc.strerror or exc}); {_STORE_ACCEPTED}"
    if short is not None:
        return (
            f"{where}: {db} is truncated ({short[0]} bytes of the {short[1]} its header "
            "records): restore it from a copy or point tracking.uri at another file; "
            f"{_STORE_ACCEPTED}"
        )
    if _read_only_fs(db) or not os.access(db, os.W_OK):
        why = "is on a read-only file system" if _read_only_fs(db) else "is not writable"
        return f"{where}: {db} {why} (runs cannot be recorded); {_STORE_ACCEPTED}"
    problem = _dir_problem(db.parent)
    if problem is not None:
        return f"{where}: the store's directory {db.parent} {problem}; {_STORE_ACCEPTED}"
    return None


def _dir_problem(path: Path) -> str | None:
    """Why files cannot be made in the directory ``path`` (read-only, no permission, full)."""
    if _read_only_fs(path):
        return "is on a read-only file system"
    if not os.access(path, os.W_OK | os.X_OK):
        return "is not writable by this user"
    try:
        st = os.statvfs(path)
    except OSError:
        return None
    if st.f_bavail == 0 and st.f_blocks > 0:
        return "is on a full file system (0 bytes free)"
    return None


_STORE_FAULTS = (
    ("database or disk is full", "the disk holding the store is full"),
    ("no space left on device", "the disk holding the store is full"),
    ("attempt to write a readonly database", "the store is read-only"),
    ("read-only file system", "the store is on a read-only file system"),
    ("database disk image is malformed", "the store is damaged (truncated or overwritten)"),
    ("file is not a database", "the store is not a SQLite database"),
    ("unable to open database file", "the store cannot be opened"),
    ("disk i/o error", "the disk holding the store failed to read or write"),
)


def store_fault(exc: BaseException, uri: str | None = None) -> str | None:
    """One line for a store or disk fault anywhere in ``exc``'s chain, or None.

    MLflow wraps SQLite's errors in multi-line messages (the SQL statement, its parameters,
    a link); a full disk, a read-only or damaged store is named in one line instead, with
    SQLite's or the OS's own first words.

    Args:
        exc: an exception raised while recording (MlflowException, SQLAlchemy, OSError).
        uri: the tracking URI, named in the line when given.

    Returns:
        ``tracking.uri=...: <what>: <reason>; accepted: ...``, or None for another error.
    """
    import errno

    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        if isinstance(cur, OSError) and cur.errno in (errno.ENOSPC, errno.EROFS, errno.EDQUOT):
            what = (
                "the store is on a read-only file system"
                if cur.errno == errno.EROFS
                else ("the disk holding the store is full")
            )
            reason = f"{cur.strerror}: {cur.filename}" if cur.filename else str(cur.strerror)
            return _fault_line(uri, what, reason)
        first = (str(cur).strip().splitlines() or [""])[0]
        text = first.lower()
        for needle, what in _STORE_FAULTS:
            if needle in text:
                reason = re.sub(r"^\([\w.]+\)\s*", "", first)  # "(sqlite3.OperationalError) "
                return _fault_line(uri, what, reason)
        cur = cur.__cause__ or cur.__context__
    return None


def _fault_line(uri: str | None, what: str, reason: str) -> str:
    where = f"tracking.uri={redact_uri(uri)}: " if uri else ""
    return f"{where}{what} ({reason[:200]}); {_STORE_ACCEPTED}"


# --------------------------------------------------------------------------- keys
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


def _canonical(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    return obj


def _without_default(node: Mapping[str, Any], path: tuple[str, ...], default: Any) -> Any:
    """``node`` without the key at ``path`` if that key holds ``default`` (copies, no edit)."""
    head, rest = path[0], path[1:]
    if head not in node:
        return node
    if not rest:
        return (
            node
            if _canonical(node[head]) != default
            else {k: v for k, v in node.items() if k != head}
        )
    child = node[head]
    if not isinstance(child, Mapping):
        return node
    return {**node, head: _without_default(child, rest, default)}


def config_hash(
    config: Mapping[str, Any],
    extra: Mapping[str, Any] | None = None,
    exclude: Iterable[str] = HASH_EXCLUDE,
) -> str:
    """sha256 of a resolved config without ``exclude`` keys, plus ``extra`` (e.g. a file digest).

    Two jobs with the same hash compute the same result, so a FINISHED run with it is reused.
    """
    excluded = set(exclude)
    body = {k: v for k, v in config.items() if k not in excluded}
    for path, default in HASH_DEFAULTS.items():
        body = _without_default(body, path, _canonical(default))
    if extra:
        body["__extra__"] = dict(extra)
    text = json.dumps(_canonical(body), sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def sweep_overrides(overrides: Iterable[str]) -> list[str]:
    """The overrides that define what a sweep computes (no launcher, tracking, resources)."""
    skip = ("hydra.", "hydra/", "tracking.", "threads=", "progress=", "findings.")
    return [o for o in overrides if not o.lstrip("+~").startswith(skip)]


def sweep_key(overrides: Iterable[str], params: Mapping[str, Any] | None = None) -> str:
    """Key of a sweep: its command-line overrides and sweeper params, minus launcher/tracking.

    The same command run again (after an interruption, or when finished) finds its parent run.
    """
    kept = sorted(sweep_overrides(overrides))
    body = {
        "overrides": kept,
        "params": {str(k): str(v) for k, v in sorted((params or {}).items())},
    }
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


# --------------------------------------------------------------------------- retries
def _is_locked(exc: BaseException) -> bool:
    text = str(exc).lower()
    return any(s in text for s in _LOCKED)


def with_retry(
    fn: Callable[..., T], *args: Any, attempts: int = 12, delay: float = 0.1, **kwargs: Any
) -> T:
    """Call ``fn``, retrying with jittered exponential back-off while SQLite says it is locked."""
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # MlflowException, sqlalchemy OperationalError: re-raised
            if not _is_locked(exc) or i == attempts - 1:
                raise
            time.sleep(min(5.0, delay * 2**i) * (0.5 + random.random()))
    raise AssertionError("unreachable")


# --------------------------------------------------------------------------- provenance
def git_info(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Commit and dirty flag of the git checkout holding ``path`` (mpcil's source by default).

    Outside a checkout, or without git, returns ``{"commit": None, "dirty": None}``.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if commit.returncode != 0:
            return {"commit": None, "dirty": None}
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def library_versions(names: Iterable[str] = LIBRARIES) -> dict[str, str | None]:
    """Installed versions of the libraries a result depends on (None if absent)."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


# --------------------------------------------------------------------------- runs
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

    def __init__(self, client: Any, run_id: str) -> None:
        self.client = client
        self.run_id = run_id

    # params / tags / metrics
    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(str(k), "none" if v is None else str(v)) for k, v in params.items()]
        for i in range(0, len(items), 100):
            with_retry(self.client.log_batch, self.run_id, params=items[i : i + 100])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(str(k), str(v)) for k, v in tags.items()]
        if items:
            with_retry(self.client.log_batch, self.run_id, tags=items)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(str(k), float(v), now, int(step or 0)) for k, v in metrics.items()]
        for i in range(0, len(items), 500):
            with_retry(self.client.log_batch, self.run_id, metrics=items[i : i + 500])

    def log_curve(self, name: str, values: Iterable[float], start_step: int = 0) -> None:
        """A training curve: ``values[i]`` at step ``start_step + i``."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(name, float(v), now, start_step + i) for i, v in enumerate(values)]
        for i in range(0, len(items), 500):
            with_retry(self.client.log_batch, self.run_id, metrics=items[i : i + 500])

    # artifacts
    def log_file(self, local_path: str | os.PathLike, artifact_path: str | None = None) -> None:
        with_retry(self.client.log_artifact, self.run_id, str(local_path), artifact_path)

    def log_text(self, text: str, artifact_file: str) -> None:
        with_retry(self.client.log_text, self.run_id, text, artifact_file)

    def log_dict(self, obj: Mapping[str, Any], artifact_file: str) -> None:
        """JSON, or YAML when ``artifact_file`` ends in .yaml/.yml."""
        with_retry(self.client.log_dict, self.run_id, dict(obj), artifact_file)

    def log_figure(self, figure: Any, artifact_file: str) -> None:
        with_retry(self.client.log_figure, self.run_id, figure, artifact_file)

    # lifecycle
    def finish(self, status: str = "FINISHED") -> None:
        """End the run as FINISHED, FAILED or KILLED."""
        with_retry(self.client.set_terminated, self.run_id, status)

    @property
    def info(self) -> Any:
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
    ) -> list[Any]:
        """Runs of the experiment matching an MLflow filter string (newest first)."""
        return with_retry(
            self.client.search_runs,
            [self.experiment_id],
            filter_string,
            max_results=max_results,
            order_by=order_by or ["attributes.start_time DESC"],
        )

    def find_finished(self, config_hash_value: str) -> Any | None:
        """The newest FINISHED row run with this config hash, or None."""
        runs = self.search(
            f"tags.`{TAG_HASH}` = '{config_hash_value}' and attributes.status = 'FINISHED'",
            max_results=1,
        )
        return runs[0] if runs else None

    def find_sweep(self, key: str) -> Any | None:
        runs = self.search(
            f"tags.`{TAG_SWEEP_KEY}` = '{key}' and tags.`{TAG_KIND}` = '{KIND_SWEEP}'",
            max_results=1,
        )
        return runs[0] if runs else None

    def children(self, parent_run_id: str) -> list[Any]:
        return self.search(f"tags.`{TAG_PARENT}` = '{parent_run_id}'")

    def run_count(self) -> int:
        return len(self.search())

    # ------------------------------------------------------------------ lifecycle
    def start_run(
        self, name: str, tags: Mapping[str, Any] | None = None, parent_run_id: str | None = None
    ) -> TrackedRun:
        """Create a RUNNING run (a child of ``parent_run_id`` if given)."""
        all_tags = {str(k): str(v) for k, v in (tags or {}).items()}
        if parent_run_id:
            all_tags[TAG_PARENT] = parent_run_id
        run = with_retry(self.client.create_run, self.experiment_id, tags=all_tags, run_name=name)
        return TrackedRun(self.client, run.info.run_id)

    def open_run(self, run_id: str) -> TrackedRun:
        return TrackedRun(self.client, run_id)

    def set_status(self, run_id: str, status: str) -> None:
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
        """Delete a run (it leaves the experiment's listings; MLflow keeps it restorable)."""
        with_retry(self.client.delete_run, run_id)

    def open_sweep(
        self, key: str, name: str, tags: Mapping[str, Any] | None = None
    ) -> tuple[TrackedRun, bool]:
        """The parent run of the sweep ``key``: reused (set RUNNING again) or created.

        Returns ``(run, reused)``. On reuse, children still RUNNING with a stale heartbeat (a
        sweep killed part-way) are marked KILLED; they do not count and their rows run again.
        Two launches of the same sweep at once end with one parent: a launch that sees another
        parent with this key after creating its own deletes its own and uses the other.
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

    def _sweeps(self, key: str) -> list[Any]:
        runs = self.search(
            f"tags.`{TAG_SWEEP_KEY}` = '{key}' and tags.`{TAG_KIND}` = '{KIND_SWEEP}'",
            order_by=["attributes.start_time ASC"],
        )
        return sorted(runs, key=_age_key)


# --------------------------------------------------------------------------- leases
def _age_key(run: Any) -> tuple[int, str]:
    return (int(run.info.start_time or 0), str(run.info.run_id))


def heartbeat_of(run: Any) -> float:
    """Unix time (s) of a run's last heartbeat: its ``mpcil.heartbeat`` tag, else its start."""
    value = run.data.tags.get(TAG_HEARTBEAT)
    try:
        return float(value)
    except (TypeError, ValueError):
        return (run.info.start_time or 0) / 1000.0


def owner_tag() -> str:
    """``host:pid`` of this process: the tag ``mpcil.owner`` of the runs it holds."""
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"


def _pid_dead(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:  # a zombie (exited, not yet reaped) is dead too
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def owner_gone(run: Any) -> bool:
    """True if the run's owner (tag ``mpcil.owner``) is a process of this host that has ended."""
    import socket

    host, _, pid = str(run.data.tags.get(TAG_OWNER, "")).rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    return int(pid) != os.getpid() and _pid_dead(int(pid))


def is_stale(run: Any, timeout: float = HEARTBEAT_TIMEOUT, now: float | None = None) -> bool:
    """True if a RUNNING run is no longer held by a live job.

    Either its heartbeat is older than ``timeout`` seconds (any machine), or its owner is a
    process of this machine that has ended (a SIGKILLed job is taken over at once).
    """
    if (time.time() if now is None else now) - heartbeat_of(run) > timeout:
        return True
    return owner_gone(run)


def claim_row(
    tracker: Tracker,
    key: str,
    name: str,
    tags: Mapping[str, Any] | None = None,
    parent_run_id: str | None = None,
    *,
    resume: bool = True,
    timeout: float = HEARTBEAT_TIMEOUT,
    poll: float = HEARTBEAT_INTERVAL,
    on_wait: Callable[[Any], None] | None = None,
) -> tuple[TrackedRun | None, Any]:
    """Claim the job with config hash ``key``: at most one live run per hash, anywhere.

    Returns ``(run, None)`` with a new RUNNING run (tag ``mpcil.heartbeat`` set; keep it alive
    with :class:`Heartbeat`), or ``(None, finished)`` when a FINISHED run with this hash exists
    (``resume``) or appears while waiting. The lease: create a run, then look at every live
    RUNNING run with this hash; if there is none, this run owns the job; otherwise it is deleted
    and its job waits for the oldest other (``on_wait(owner)`` is called once), polling every
    ``poll`` seconds until that run ends (FINISHED: reused; FAILED, KILLED, deleted because it
    yielded too, or a heartbeat older than ``timeout``: claim again after a jittered back-off). Runs with a stale heartbeat are marked KILLED first. This
    needs only a store that sees its own writes (SQLite, a server, a database), no lock service.
    """
    hash_filter = f"tags.`{TAG_HASH}` = '{key}'"
    waited_for: set[str] = set()
    attempt = 0
    while True:
        if resume:
            done = tracker.find_finished(key)
            if done is not None:
                return None, done
        tracker.kill_stale(hash_filter, timeout=timeout)
        all_tags = {
            **(tags or {}),
            TAG_HASH: key,
            TAG_HEARTBEAT: f"{time.time():.3f}",
            TAG_OWNER: owner_tag(),
        }
        run = tracker.start_run(name, all_tags, parent_run_id=parent_run_id)
        # Write, then read: of two jobs racing, at least the later reader sees the other's run
        # (the store serialises writes), so "no other live run seen" makes one owner at most.
        others = [
            r
            for r in tracker.search(f"{hash_filter} and attributes.status = 'RUNNING'")
            if r.info.run_id != run.run_id and not is_stale(r, timeout)
        ]
        if not others:
            return run, None
        tracker.delete(run.run_id)
        owner = min(others, key=_age_key)
        if on_wait is not None and owner.info.run_id not in waited_for:
            on_wait(owner)
        waited_for.add(owner.info.run_id)
        while True:
            time.sleep(poll)
            now = with_retry(tracker.client.get_run, owner.info.run_id)
            if now.info.lifecycle_stage == "deleted":  # it yielded too: try again, jittered
                break
            if now.info.status == "FINISHED" and resume:
                return None, now
            if now.info.status != "RUNNING" or is_stale(now, timeout):
                break
        attempt += 1
        time.sleep(random.uniform(0.0, min(5.0, 0.2 * 2**attempt)))


class Heartbeat:
    """A job's lease on its run: a daemon thread refreshes ``mpcil.heartbeat`` every few seconds.

    With ``watch_parent=True`` it is also the orphan watchdog of a worker process (joblib/loky,
    submitit_local): when the launcher dies (a worker it started is re-parented; another process
    of this machine sees its pid gone), the run is marked KILLED and the worker exits with code
    130, instead of running on unsupervised. The launcher is ``launcher_pid``, which the sweep
    hands to its jobs before the first starts, so a job that starts after the launcher died
    sees it gone at once; without it, the worker's parent at construction.

    :meth:`finish` ends the run once: the first of the job and the watchdog wins.

    Args:
        run: the RUNNING run (from :func:`claim_row`).
        interval: seconds between heartbeats.
        watch_parent: exit when the launcher dies.
        check: seconds between two launcher checks.
        label: the job's name in the watchdog's line.
        launcher_pid: the launcher's pid (default: this process's parent now).
    """

    def __init__(
        self,
        run: TrackedRun,
        interval: float = HEARTBEAT_INTERVAL,
        watch_parent: bool = False,
        check: float = 1.0,
        label: str = "",
        launcher_pid: int | None = None,
    ) -> None:
        import threading

        self.run, self.interval, self.check, self.label = run, interval, check, label
        self._ppid = (launcher_pid or os.getppid()) if watch_parent else None
        self._child = self._ppid is not None and os.getppid() == self._ppid
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.status: str | None = None
        self._thread = threading.Thread(target=self._loop, name="mpcil-heartbeat", daemon=True)

    def __enter__(self) -> "Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def finish(self, status: str) -> bool:
        """End the run as ``status`` unless it already ended; True if this call ended it."""
        with self._lock:
            if self.status is not None:
                return False
            self.run.finish(status)
            self.status = status
            return True

    def orphaned(self) -> bool:
        """True once the launcher is gone: this process was re-parented (a child of the
        launcher), or the launcher's pid is no process of this machine's (any other)."""
        if self._ppid is None:
            return False
        if self._child:
            return os.getppid() != self._ppid
        return _pid_dead(self._ppid)

    def _beat(self) -> None:
        with self._lock:
            if self.status is None:
                self.run.set_tags({TAG_HEARTBEAT: f"{time.time():.3f}"})

    def _loop(self) -> None:
        last = time.monotonic()
        if self.orphaned():  # the launcher died before this job started
            self._orphan_exit()
        while not self._stop.wait(self.check if self._ppid is not None else self.interval):
            if self.orphaned():
                self._orphan_exit()
            if time.monotonic() - last >= self.interval - 1e-3:
                last = time.monotonic()
                try:
                    self._beat()
                except Exception as exc:  # noqa: BLE001 - a missed beat is retried next time
                    log.warning("mpcil: heartbeat of run %s failed: %s", self.run.run_id, exc)

    def _orphan_exit(self) -> None:
        import sys

        try:
            ended = self.finish("KILLED")
        except Exception:  # noqa: BLE001 - exiting matters more; the next launch cleans up
            ended = False
        if ended:
            print(
                f"mpcil: {self.label or self.run.run_id}: the launcher (pid {self._ppid}) is "
                f"gone; run {self.run.run_id} marked KILLED, worker exits",
                file=sys.stderr,
                flush=True,
            )
        os._exit(130)


def latest_attempts(runs: Iterable[Any]) -> dict[str, Any]:
    """The newest run per config hash (``mpcil.config_hash``) among ``runs``."""
    out: dict[str, Any] = {}
    for r in sorted(runs, key=_age_key):
        out[r.data.tags.get(TAG_HASH, r.info.run_id)] = r
    return out


def write_job_file(output_dir: str | os.PathLike, **record: Any) -> Path:
    """Record what one sweep job did (row, run_id, status, error) in its output directory."""
    path = Path(output_dir) / JOB_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, default=str))
    return path


def read_job_files(sweep_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Every job record of a sweep directory, in job order (``<sweep>/<num>/mpcil_job.json``)."""
    out = []
    for path in Path(sweep_dir).rglob(JOB_FILE):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        rec.setdefault("job", str(path.parent.relative_to(sweep_dir)))
        out.append(rec)
    return sorted(out, key=lambda r: (len(str(r["job"])), str(r["job"])))


# --------------------------------------------------------------------------- sweep hand-off
def write_parent_file(
    sweep_dir: str | os.PathLike, run_id: str, uri: str, experiment: str, **extra: Any
) -> Path:
    """Write the parent run's id where the sweep's jobs (local or on a cluster) find it.

    ``extra`` adds plain values, e.g. the launcher's pid and host and the artifact location.
    """
    path = Path(sweep_dir) / PARENT_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"run_id": run_id, "uri": uri, "experiment": experiment, **extra}))
    return path


def read_parent_file(sweep_dir: str | os.PathLike) -> dict[str, Any] | None:
    path = Path(sweep_dir) / PARENT_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())
