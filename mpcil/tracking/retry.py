"""Calls retried with back-off while SQLite says ``database is locked`` (two jobs writing at once)."""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["with_retry"]

T = TypeVar("T")

_LOCKED = ("database is locked", "database table is locked", "locked")


def _is_locked(exc: BaseException) -> bool:
    text = str(exc).lower()
    return any(s in text for s in _LOCKED)


def with_retry(
    fn: Callable[..., T], *args: Any, attempts: int = 12, delay: float = 0.1, **kwargs: Any
) -> T:
    """Call ``fn``, retrying with jittered exponential back-off while SQLite says it is locked.

    Args:
        fn: the call.
        *args: its positional arguments.
        attempts: calls at most.
        delay: first back-off (s), doubled per attempt up to 5 s, times a jitter in [0.5, 1.5).
        **kwargs: its keyword arguments.

    Returns:
        What ``fn`` returned.

    Raises:
        Exception: what ``fn`` raised, at once unless it is a locked database, else after the
            last attempt.
    """
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # MlflowException, sqlalchemy OperationalError: re-raised
            if not _is_locked(exc) or i == attempts - 1:
                raise
            time.sleep(min(5.0, delay * 2**i) * (0.5 + random.random()))
    raise AssertionError("unreachable")
