"""Before a sweep is submitted to a cluster: does its scheduler exist, and can its jobs run?

What the launching machine can know is checked before any job exists, with one line naming
the key and what is accepted (the rest, a node that cannot reach the store, a job over its
time limit, ends as that job's FAILED run):

- ``hydra/launcher=submitit_slurm``: SLURM's commands are on ``PATH``; the partition exists
  (``sinfo``); ``hydra.launcher.timeout_min`` is within the partition's time limit (over it,
  SLURM keeps the jobs pending for ever) and above ``signal_delay_s`` (else submitit's
  time-limit signal comes at the job's start); a tracking server on this machine's loopback
  (``127.0.0.1``, ``localhost``) is refused when the partition has nodes other than this one.
- ``hydra/launcher=ray``: a ``host:port`` address answers (a TCP connection to Ray's GCS);
  joining a running cluster needs ``object_store_memory`` unset, which hydra-ray-launcher
  otherwise sets and Ray refuses.
- any launcher: an ``http(s)://`` tracking server answers
  (:func:`mpcil.tracking.probe_server`); a database store is probed by
  :class:`mpcil.tracking.Tracker` itself.

Plain Python on a composed config (no Hydra globals); ``sinfo`` is the only program run.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from mpcil.config.check import ConfigError, did_you_mean

__all__ = [
    "Partition",
    "check_launch",
    "check_ray",
    "check_slurm",
    "launcher_kind",
    "slurm_partitions",
]

PROBE_TIMEOUT = 5.0
"""Seconds a check waits for a scheduler or a server before calling it unreachable."""
LOOPBACK = ("127.0.0.1", "localhost", "::1", "0.0.0.0")


@dataclass(frozen=True)
class Partition:
    """One SLURM partition as ``sinfo`` lists it.

    Attributes:
        name: the partition's name.
        default: the cluster's default partition.
        time_limit_min: its time limit in minutes (None: unlimited).
        nodes: the host names of its nodes.
    """

    name: str
    default: bool
    time_limit_min: float | None
    nodes: tuple[str, ...]


def launcher_kind(launcher: Mapping[str, Any] | None) -> str | None:
    """What kind of launcher a ``hydra.launcher`` node is.

    Args:
        launcher: the node (its ``_target_``), or None.

    Returns:
        ``"slurm"``, ``"ray"``, ``"local"`` (this machine's processes) or None (unknown).
    """
    target = str((launcher or {}).get("_target_") or "")
    if target.endswith("SlurmLauncher"):
        return "slurm"
    if target.endswith("RayLauncher"):
        return "ray"
    if target.endswith(("BasicLauncher", "JoblibLauncher", "LocalLauncher")):
        return "local"
    return None


def _minutes(text: str) -> float | None:
    """A SLURM time (``infinite``, ``MM``, ``HH:MM:SS``, ``D-HH:MM:SS``) in minutes."""
    text = text.strip()
    if text in ("infinite", "UNLIMITED", "n/a", ""):
        return None
    days = 0
    if "-" in text:
        d, text = text.split("-", 1)
        days = int(d)
    parts = [int(p) for p in text.split(":")]
    if len(parts) == 1:
        h, m, s = 0, parts[0], 0
    elif len(parts) == 2:
        h, m, s = 0, parts[0], parts[1]
    else:
        h, m, s = parts[-3], parts[-2], parts[-1]
    return days * 1440 + h * 60 + m + s / 60


def slurm_partitions(run: Callable[[list[str]], str] | None = None) -> list[Partition]:
    """The partitions ``sinfo`` lists (one line per partition and node).

    Args:
        run: runs a command and returns its stdout (default: the real ``sinfo``).

    Returns:
        One :class:`Partition` per partition: its time limit, whether it is the default, its
        nodes.

    Raises:
        ConfigError: ``sinfo`` is missing or fails (the controller does not answer).
    """
    if run is None:
        run = _run_sinfo
    out = run(["sinfo", "-h", "-N", "-o", "%P|%l|%N"])
    found: dict[str, dict[str, Any]] = {}
    for line in out.splitlines():
        if line.count("|") != 2:
            continue
        name, limit, node = line.split("|")
        default = name.endswith("*")
        entry = found.setdefault(
            name.rstrip("*"), {"default": default, "limit": _minutes(limit), "nodes": []}
        )
        entry["nodes"].append(node.strip())
    return [
        Partition(n, e["default"], e["limit"], tuple(dict.fromkeys(e["nodes"])))
        for n, e in found.items()
    ]


def _run_sinfo(cmd: list[str]) -> str:
    if shutil.which(cmd[0]) is None:
        raise ConfigError(
            "hydra/launcher=submitit_slurm: SLURM's sinfo is not on PATH; accepted: a launch "
            "from a machine of the cluster (a login node), or a local launcher (hydra/launcher="
            "submitit_local or joblib)"
        )
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        raise ConfigError(
            "hydra/launcher=submitit_slurm: sinfo did not answer in 30 s: the SLURM "
            "controller is unreachable"
        ) from None
    if proc.returncode != 0:
        reason = " ".join(proc.stderr.split())[:300] or f"exit code {proc.returncode}"
        raise ConfigError(f"hydra/launcher=submitit_slurm: sinfo failed: {reason}")
    return proc.stdout


def _this_host(name: str) -> bool:
    return name in ("localhost", socket.gethostname(), socket.getfqdn())


def check_slurm(
    launcher: Mapping[str, Any],
    tracking_uri: str,
    partitions: list[Partition] | None = None,
) -> None:
    """Check a submitit_slurm launcher config against the cluster (:func:`slurm_partitions`).

    Args:
        launcher: the resolved ``hydra.launcher`` node.
        tracking_uri: the resolved tracking URI the jobs will use.
        partitions: the cluster's partitions (default: ask ``sinfo``).

    Raises:
        ConfigError: one line naming the key, the value and what is accepted.
    """
    parts = slurm_partitions() if partitions is None else partitions
    names = [p.name for p in parts]
    wanted = launcher.get("partition")
    if wanted:
        chosen = next((p for p in parts if p.name == str(wanted)), None)
        if chosen is None:
            raise ConfigError(
                f"hydra.launcher.partition={wanted}: no such SLURM partition"
                f"{did_you_mean(str(wanted), names)}; accepted: {', '.join(names) or 'none'}"
            )
    else:
        chosen = next((p for p in parts if p.default), None)
        if chosen is None:
            raise ConfigError(
                "hydra.launcher.partition is not set and the cluster has no default "
                f"partition; accepted: {', '.join(names) or 'none'}"
            )
    timeout = launcher.get("timeout_min")
    if timeout is not None:
        if chosen.time_limit_min is not None and float(timeout) > chosen.time_limit_min:
            raise ConfigError(
                f"hydra.launcher.timeout_min={timeout} is over the time limit of partition "
                f"{chosen.name} ({chosen.time_limit_min:g} min): SLURM would keep the jobs "
                f"pending; accepted: at most {chosen.time_limit_min:g}"
            )
        delay = launcher.get("signal_delay_s")
        if delay is not None and float(delay) >= 60 * float(timeout):
            raise ConfigError(
                f"hydra.launcher.signal_delay_s={delay} is not below hydra.launcher.timeout_min="
                f"{timeout} ({60 * float(timeout):g} s): submitit's time-limit signal would come "
                f"at each job's start; accepted: signal_delay_s < 60 * timeout_min"
            )
    host = urlsplit(tracking_uri).hostname or ""
    others = [n for n in chosen.nodes if not _this_host(n)]
    if tracking_uri.startswith(("http:", "https:")) and host in LOOPBACK and others:
        raise ConfigError(
            f"tracking.uri={tracking_uri} is this machine's loopback: the nodes of partition "
            f"{chosen.name} ({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}) would "
            "not reach it; accepted: the server's address every node reaches (mlflow server "
            "--host 0.0.0.0, then tracking.uri=http://<this host>:<port>)"
        )


def _reachable(host: str, port: int, timeout: float = PROBE_TIMEOUT) -> str | None:
    """None if a TCP connection to ``host:port`` opens, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as exc:
        return " ".join(str(exc).split()) or type(exc).__name__


def check_ray(launcher: Mapping[str, Any]) -> None:
    """Check a ray launcher config: its cluster answers, and it can be joined.

    Args:
        launcher: the resolved ``hydra.launcher`` node.

    Raises:
        ConfigError: one line naming the key, the value and what is accepted.
    """
    init = dict((launcher.get("ray") or {}).get("init") or {})
    address = init.get("address")
    if address in (None, "", "local"):
        return  # Ray starts a cluster of this machine
    if "object_store_memory" not in init:
        raise ConfigError(
            f"hydra.launcher.ray.init.address={address}: joining a running Ray cluster needs "
            "object_store_memory unset, which hydra-ray-launcher otherwise sets (and Ray then "
            "refuses); accepted: add +hydra.launcher.ray.init.object_store_memory=null, or use "
            "hydra/launcher=ray_cluster"
        )
    if address == "auto":
        return  # Ray finds the cluster of this node itself, or says so
    text = str(address).removeprefix("ray://")
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(
            f"hydra.launcher.ray.init.address={address}: not an address; accepted: host:port "
            "(the head's GCS port, ray start --head --port=...), auto (on a node of the "
            "cluster) or null (a cluster of this machine)"
        )
    why = _reachable(host.strip("[]"), int(port))
    if why is not None:
        raise ConfigError(
            f"hydra.launcher.ray.init.address={address}: no Ray cluster answers there ({why}); "
            "accepted: the address of a running head (ray start --head --port=...), auto, or null"
        )


def check_launch(config: Mapping[str, Any], tracking_uri: str) -> None:
    """The checks of this module for a sweep's resolved config (its ``hydra`` node included).

    Args:
        config: a job's resolved config as plain containers, with ``hydra.launcher``.
        tracking_uri: the resolved tracking URI (:func:`mpcil.tracking.resolve_uri`).

    Raises:
        ConfigError: one line naming what is wrong and what is accepted.
    """
    from mpcil.tracking import TrackingError, probe_server

    launcher = (config.get("hydra") or {}).get("launcher") or {}
    kind = launcher_kind(launcher)
    if kind == "slurm":
        check_slurm(launcher, tracking_uri)
    elif kind == "ray":
        check_ray(launcher)
    if tracking_uri.startswith(("http:", "https:")):
        try:
            probe_server(tracking_uri, timeout=PROBE_TIMEOUT)
        except TrackingError as exc:
            raise ConfigError(f"tracking.uri={tracking_uri}: {exc}") from None
