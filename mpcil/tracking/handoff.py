"""The sweep hand-off: the files through which a launcher gives its parent run to jobs and jobs report back."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mpcil.tracking.tags import PARENT_FILE

__all__ = ["read_parent_file", "write_parent_file"]


def write_parent_file(
    sweep_dir: str | os.PathLike, run_id: str, uri: str, experiment: str, **extra: Any
) -> Path:
    """Write the parent run's id where the sweep's jobs (local or on a cluster) find it.

    Args:
        sweep_dir: the sweep's directory.
        run_id: the parent run.
        uri: the store's tracking URI.
        experiment: the experiment's name.
        **extra: plain values, e.g. the launcher's pid and host and the artifact location.

    Returns:
        The file's path.
    """
    path = Path(sweep_dir) / PARENT_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"run_id": run_id, "uri": uri, "experiment": experiment, **extra}))
    return path


def read_parent_file(sweep_dir: str | os.PathLike) -> dict[str, Any] | None:
    """What :func:`write_parent_file` wrote for a sweep directory.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        The record (``run_id``, ``uri``, ``experiment``, extras), or None without the file.
    """
    path = Path(sweep_dir) / PARENT_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())
