"""Resume keys: the config hash (with the keys left out of it) and the sweep key."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["HASH_DEFAULTS", "HASH_EXCLUDE", "config_hash", "sweep_key", "sweep_overrides"]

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
    ("demos", "two_point"): {
        k: None
        for k in (
            "k_far",
            "k_near",
            "k_int",
            "far_time",
            "near_distance",
            "update_interval",
            "update_cv",
            "motor_noise",
            "steer_noise",
            "delay",
            "tau_nm",
            "offset_mean",
            "offset_std",
            "wander_std",
            "wander_tau",
            "edge_margin",
        )
    },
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
other value enters the hash. ``track``: the paper's road (docs/track.md). ``demos.two_point``:
the second driver family's parameters, all calibrated (null) unless set (docs/human.md)."""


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

    Two jobs with the same hash compute the same result, so a FINISHED run with it is reused. Keys
    of :data:`HASH_DEFAULTS` at their default are left out, so a key added with a neutral default
    keeps the hashes of older runs.

    Args:
        config: the resolved config.
        extra: what the result depends on beyond the config (a demonstrations file's sha256).
        exclude: top-level keys that change no result.

    Returns:
        The hex digest.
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
    """The overrides that define what a sweep computes (no launcher, tracking, resources).

    Args:
        overrides: the command line's overrides.

    Returns:
        Those that count, in order.
    """
    skip = ("hydra.", "hydra/", "tracking.", "threads=", "progress=", "findings.")
    return [o for o in overrides if not o.lstrip("+~").startswith(skip)]


def sweep_key(overrides: Iterable[str], params: Mapping[str, Any] | None = None) -> str:
    """Key of a sweep: its command-line overrides and sweeper params, minus launcher/tracking.

    The same command run again (after an interruption, or when finished) finds its parent run.

    Args:
        overrides: the command line's overrides.
        params: the sweeper's params.

    Returns:
        The hex digest.
    """
    kept = sorted(sweep_overrides(overrides))
    body = {
        "overrides": kept,
        "params": {str(k): str(v) for k, v in sorted((params or {}).items())},
    }
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
