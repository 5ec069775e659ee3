"""MLflow experiment names: a name, never a path."""

from __future__ import annotations

import re

from mpcil.tracking.uri import TrackingError

__all__ = ["EXPERIMENT_NAME_BYTES", "check_experiment_name", "experiment_name_problem"]

EXPERIMENT_NAME_BYTES = 255
"""Longest experiment name (UTF-8 bytes): one directory name on common file systems."""


def experiment_name_problem(name: object) -> str | None:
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


def check_experiment_name(name: object, key: str = "tracking.experiment") -> str:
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
    assert isinstance(name, str)  # experiment_name_problem refuses anything else
    return name
