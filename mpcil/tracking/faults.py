"""A store checked before any run (a directory, a damaged, truncated or read-only SQLite file, a full disk), and a store fault during a run as one line."""

from __future__ import annotations

import os
import re
from pathlib import Path

from mpcil.tracking.uri import _sqlite_path, redact_uri

__all__ = ["SQLITE_HEADER", "store_fault", "store_problem"]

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
