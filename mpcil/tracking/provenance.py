"""What a run was made with: the git commit of mpcil's checkout and the libraries' versions."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["LIBRARIES", "git_info", "library_versions"]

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


def git_info(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Commit and dirty flag of the git checkout holding ``path`` (mpcil's source by default).

    Args:
        path: a file or directory in the checkout.

    Returns:
        ``{"commit": sha, "dirty": bool}``; both None outside a checkout or without git.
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
    """Installed versions of the libraries a result depends on.

    Args:
        names: distribution names (default :data:`LIBRARIES`).

    Returns:
        ``{name: version}``, None for an absent one.
    """
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
