"""Store URIs: resolved against the launch directory, told apart (SQLite file or server), probed, redacted."""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = [
    "DEFAULT_URI",
    "TrackingError",
    "is_database_uri",
    "probe_database",
    "probe_server",
    "redact_uri",
    "resolve_uri",
]

DEFAULT_URI = "sqlite:///mlflow.db"

_SERVER_SCHEMES = ("http", "https", "databricks", "postgresql", "mysql", "mssql")


class TrackingError(ValueError):
    """Bad tracking configuration (unsupported URI, unknown run)."""


def resolve_uri(
    uri: str | None, base_dir: str | os.PathLike | None = None, make_dirs: bool = True
) -> str:
    """Return an MLflow tracking URI with a relative SQLite path made absolute.

    ``sqlite:///mlflow.db`` is relative to ``base_dir`` (default: the current directory): the
    directory the command was launched from, never a job's output directory. Server and database
    URIs pass through. A bare path or ``file:`` URI is rejected (MLflow 3 refuses file stores).

    Args:
        uri: the URI (None: :data:`DEFAULT_URI`).
        base_dir: the directory a relative SQLite path is taken from.
        make_dirs: create a SQLite file's missing directories.

    Returns:
        The resolved URI.

    Raises:
        TrackingError: a malformed or in-memory SQLite URI, or an unsupported scheme (one line
            naming the accepted ones).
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
    """Whether ``uri`` is a database store (``postgresql://``, ``mysql://``, ``mssql://``), not a
    server.

    Args:
        uri: a tracking URI.

    Returns:
        True for a database URI.
    """
    scheme = uri.split(":", 1)[0].split("+", 1)[0].lower() if ":" in uri else ""
    return scheme in ("postgresql", "mysql", "mssql")


def probe_database(uri: str, timeout: float = 10.0) -> None:
    """Connect once to a database store; a TrackingError at once if it cannot be reached.

    MLflow itself retries a failing database for about 100 s, logging a traceback each time. A
    missing driver raises ModuleNotFoundError (the ``postgres`` extra installs psycopg).

    Args:
        uri: a database URI.
        timeout: seconds to wait for the connection (PostgreSQL).

    Raises:
        TrackingError: one line with the reason (the password redacted).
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
    """A URI without its password, for messages and logs.

    Args:
        uri: a tracking URI.

    Returns:
        The URI with the password replaced by ``***`` (``postgresql://user:***@host/db``).
    """

    return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", uri)


def _sqlite_path(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None
