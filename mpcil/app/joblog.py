"""A job's console in its log file: what it prints and its error's traceback (app side).

Hydra gives every job a log file (``<job dir>/run.log``) that only Python logging writes to;
mpcil's jobs print. :class:`JobLog` copies everything the job writes to ``sys.stdout`` and
``sys.stderr`` into that file while the job runs, one line at a time (a progress bar redrawn
with carriage returns leaves its last state), and :func:`log_traceback` adds a failure's full
traceback to the file only: the console keeps its one ``error:`` line. The file is what a user
opens first on a cluster; :func:`mpcil.app.callbacks.run_job` also logs it to the job's MLflow run.
"""

from __future__ import annotations

import sys
import threading
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

__all__ = ["JobLog", "active_log", "log_traceback"]

_ACTIVE: list["JobLog"] = []


def _last_state(line: str) -> str:
    """What a terminal shows of ``line``: the text after its last carriage return."""
    return line.rstrip("\r").rsplit("\r", 1)[-1]


class _Tee:
    """A text stream that writes to ``stream`` and, line by line, to the job's log file."""

    def __init__(self, stream: Any, log: "JobLog") -> None:
        self._stream, self._log = stream, log
        self._line = ""

    def write(self, text: str) -> int:
        n = self._stream.write(text)
        self._line += text
        if "\n" in self._line:
            *lines, self._line = self._line.split("\n")
            self._log.write_lines(_last_state(line) for line in lines)
        if "\r" in self._line.rstrip("\r"):  # a redrawn bar: only its latest state is kept
            self._line = _last_state(self._line) + "\r" * self._line.endswith("\r")
        return len(text) if n is None else n

    def flush(self) -> None:
        self._stream.flush()

    def close_line(self) -> None:
        """Write what is left of an unterminated line (a bar's last state)."""
        rest = _last_state(self._line)
        self._line = ""
        if rest.strip():
            self._log.write_lines([rest])

    def __getattr__(self, name: str) -> Any:  # isatty, fileno, encoding, ...: the stream's
        return getattr(self._stream, name)


class JobLog:
    """Copy the job's console into ``path`` (appended) while the ``with`` block runs.

    Args:
        path: the job's log file (Hydra's ``run.log``); its directory is created.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: IO[str] | None = None
        self._lock = threading.Lock()
        self._streams: tuple[Any, Any] | None = None
        self._logged: set[int] = set()

    def __enter__(self) -> "JobLog":
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")
        except OSError:  # an unwritable job directory: the console alone
            return self
        self._streams = (sys.stdout, sys.stderr)
        sys.stdout = _Tee(sys.stdout, self)
        sys.stderr = _Tee(sys.stderr, self)
        _ACTIVE.append(self)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._streams is None:
            return
        for tee in (sys.stdout, sys.stderr):
            if isinstance(tee, _Tee):
                tee.close_line()
        sys.stdout, sys.stderr = self._streams
        self._streams = None
        if self in _ACTIVE:
            _ACTIVE.remove(self)
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    def write_lines(self, lines: Iterable[str]) -> None:
        """Append ``lines`` (without their newlines) to the file; nothing once it is closed.

        Args:
            lines: an iterable of strings.
        """
        with self._lock:
            if self._file is None:
                return
            for line in lines:
                self._file.write(line + "\n")
            self._file.flush()

    def traceback(self, exc: BaseException) -> None:
        """Append ``exc``'s traceback to the file (once per exception; not to the console).

        Args:
            exc: the exception.
        """
        if id(exc) in self._logged:
            return
        self._logged.add(id(exc))
        text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        self.write_lines(text.rstrip("\n").split("\n"))

    def flush(self) -> None:
        """Flush the console streams and the file (before the file is read or uploaded)."""
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        with self._lock:
            if self._file is not None:
                self._file.flush()


def active_log() -> JobLog | None:
    """The innermost :class:`JobLog` in use in this process.

    Returns:
        The log, or None outside a job.
    """
    return _ACTIVE[-1] if _ACTIVE else None


def log_traceback(exc: BaseException) -> None:
    """Add ``exc``'s traceback to the running job's log file, if there is one (once).

    Args:
        exc: the exception.
    """
    log = active_log()
    if log is not None:
        log.traceback(exc)
