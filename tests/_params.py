"""What a run's MLflow params must not hold: class paths and the same value under two keys."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def targets(params: Mapping[str, Any]) -> list[str]:
    """The keys holding a ``_target_`` (a class path, not a value a user chose)."""
    return [k for k in params if "_target_" in k]


def duplicates(params: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Pairs (axis, dotted key) holding one config value twice.

    An axis (a key without a dot: ``action``, ``d_la``, ``demos_laps``) and a dotted key
    (``action.name``, ``lookahead.d_la``, ``demos.n_laps``, ``data.action``) with the same
    value name the same thing when the dotted key is the axis plus ``.name``, ends with
    ``.<axis>``, or sits in the axis's group and ends with the rest of its name.
    """
    out = []
    for axis, value in params.items():
        if "." in axis:
            continue
        group, _, rest = axis.partition("_")
        for key, other in params.items():
            if "." not in key or str(other) != str(value):
                continue
            head, _, last = key.rpartition(".")
            if (
                key == f"{axis}.name"
                or key.endswith(f".{axis}")
                or (rest and head.split(".")[0] == group and last.endswith(rest))
            ):
                out.append((axis, key))
    return out
