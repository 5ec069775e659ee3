"""On-disk cache of generated demonstrations (npz), keyed by the generator's full config.

Location: ``$MPCIL_CACHE/demos`` if ``MPCIL_CACHE`` is set, else ``~/.cache/mpcil/demos``.
One file per key, ``<key>.npz``, written atomically; a file whose stored digest does not match
its data is treated as a miss (and overwritten).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mpcil.core.track import Track
from mpcil.core.trajectory import SIGNALS, Trajectory
from mpcil.demos.base import Demonstrations

CACHE_ENV = "MPCIL_CACHE"
FORMAT_VERSION = 1


def cache_dir(root: str | Path | None = None) -> Path:
    """Directory of the demonstrations cache (``root`` overrides the environment).

    Args:
        root: the directory to use, or None for ``$MPCIL_CACHE/demos`` (default
            ``~/.cache/mpcil/demos``).

    Returns:
        The directory (not created here).
    """
    if root is not None:
        return Path(root)
    env = os.environ.get(CACHE_ENV)
    base = Path(env) if env else Path.home() / ".cache" / "mpcil"
    return base / "demos"


def cache_key(config: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of ``config`` (sorted keys, floats by ``repr``).

    Args:
        config: everything the generated laps depend on (plant, driver parameters, seed, ...);
            NumPy arrays and scalars are allowed.

    Returns:
        The hex digest that names the cache file.

    Raises:
        TypeError: a value cannot be put in JSON.
    """
    text = json.dumps(config, sort_keys=True, default=_json_default, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"cannot put {type(obj).__name__} in a cache key")


def save(demos: Demonstrations, path: Path, config: dict[str, Any]) -> None:
    """Write ``demos`` to ``path`` (npz) atomically.

    Args:
        demos: the laps to store, with their digest and provenance.
        path: the cache file (its directory is created).
        config: the generating config, stored in the header.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    # Any: np.savez's stub types **kwds like its keyword allow_pickle (bool)
    arrays: dict[str, Any] = {
        name: np.concatenate([getattr(lap, name) for lap in demos.laps]) for name in SIGNALS
    }
    arrays["action"] = np.concatenate(
        [lap.action if lap.action is not None else np.full(len(lap), np.nan) for lap in demos.laps]
    )
    arrays["lengths"] = np.array([len(lap) for lap in demos.laps], dtype=np.int64)
    header = {
        "format": FORMAT_VERSION,
        "digest": demos.digest,
        "source": demos.source,
        "meta": demos.meta,
        "config": config,
        "laps": [
            {
                "dt": lap.dt,
                "lane_width": lap.lane_width,
                "steering_ratio": lap.steering_ratio,
                "meta": lap.meta,
                "has_action": lap.action is not None,
            }
            for lap in demos.laps
        ],
    }
    arrays["header"] = np.array(json.dumps(header, default=_json_default))
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load(path: Path, track: Track) -> Demonstrations | None:
    """Read a cached file; ``None`` if it is absent, unreadable or fails its digest check.

    Args:
        path: the cache file written by :func:`save`.
        track: the road the laps were driven on (not stored in the file).

    Returns:
        The demonstrations, or None (a miss: absent, another format version, unreadable or
        a failed digest check, the last two with a warning).
    """
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("format") != FORMAT_VERSION:
                return None
            bounds = np.concatenate([[0], np.cumsum(data["lengths"])])
            cols = {name: data[name] for name in (*SIGNALS, "action")}
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file is a miss, not a crash
        warnings.warn(f"ignoring unreadable demonstrations cache {path}: {exc}", stacklevel=2)
        return None
    laps = []
    for i, info in enumerate(header["laps"]):
        sl = slice(int(bounds[i]), int(bounds[i + 1]))
        laps.append(
            Trajectory(
                **{name: cols[name][sl] for name in SIGNALS},
                action=cols["action"][sl] if info["has_action"] else None,
                dt=info["dt"],
                lane_width=info["lane_width"],
                steering_ratio=info["steering_ratio"],
                meta=info["meta"],
            )
        )
    demos = Demonstrations(laps, track, digest="", source=header["source"], meta=header["meta"])
    if demos.digest != header["digest"]:
        warnings.warn(
            f"demonstrations cache {path} failed its digest check; regenerating", stacklevel=2
        )
        return None
    return demos
