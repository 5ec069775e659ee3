"""The installed mpcil plugin packages, with their versions (a run's ``provenance.json``).

    installed()   # {"mpcil-kinematic-plant": {"version": "0.1.0", "entry_points": [...], ...}}

mpcil finds a plugin package in two ways (docs/plugins.md), and so does this listing:

- **entry points** in a group of mpcil's (``mpcil.metrics``, or any ``mpcil.*`` group), found
  with :mod:`importlib.metadata` as the metric registry finds them;
- **config options**: a Hydra search-path plugin (the ``hydra_plugins`` namespace package) that
  puts on the config search path a directory holding options of mpcil's groups (``plant/``,
  ``policy/``, ...), found with Hydra's own plugin discovery. Its distribution is the one whose
  installed files hold the plugin's module (or, installed in editable mode, whose source
  directory does), else the one named as the plugin's provider.

A run's results can depend on any of them (a plant, a metric), so every one is recorded. No
Hydra app state is read: the discovery is the one Hydra makes for every app.
"""

from __future__ import annotations

import functools
import importlib.resources
import json
import re
import sys
from collections.abc import Iterator, MutableSequence
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["ENTRY_POINT_GROUP", "installed", "config_plugins", "entry_point_plugins"]

ENTRY_POINT_GROUP = "mpcil"
"""Entry-point groups of mpcil: ``mpcil`` and ``mpcil.<kind>`` (``mpcil.metrics``)."""

_OWN = "mpcil"
_NOT_GROUPS = {"hydra", "__pycache__"}


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _is_mpcil_group(group: str) -> bool:
    return group == ENTRY_POINT_GROUP or group.startswith(f"{ENTRY_POINT_GROUP}.")


def entry_point_plugins() -> dict[str, dict[str, Any]]:
    """The distributions with entry points in mpcil's groups.

    Returns:
        Name -> ``{"version", "entry_points"}`` (``group:name`` labels).
    """
    out: dict[str, dict[str, Any]] = {}
    for dist in metadata.distributions():
        labels = [f"{ep.group}:{ep.name}" for ep in dist.entry_points if _is_mpcil_group(ep.group)]
        name = dist.metadata["Name"] or dist.name
        if not labels or _normal(name) == _OWN:
            continue
        entry = out.setdefault(name, {"version": dist.version, "entry_points": []})
        for label in labels:
            if label not in entry["entry_points"]:  # a distribution seen twice on sys.path
                entry["entry_points"].append(label)
    return out


def _mpcil_groups() -> set[str]:
    config_dir = Path(__file__).resolve().parents[1] / "conf"  # mpcil/conf, the config root
    return {p.name for p in config_dir.iterdir() if p.is_dir() and p.name not in _NOT_GROUPS}


def _groups_of(path: str) -> set[str]:
    """The group directories of a search-path entry (``pkg://a.b`` or ``file://dir``)."""
    try:
        if path.startswith("pkg://"):
            root: Any = importlib.resources.files(path[len("pkg://") :].replace("/", "."))
        else:
            root = Path(path[len("file://") :] if path.startswith("file://") else path)
        return {p.name for p in root.iterdir() if p.is_dir()}
    except (ImportError, OSError, TypeError, ValueError):
        return set()


def _search_path_entries(plugin: Any) -> list[tuple[str, str]]:
    """(provider, path) of every entry the search-path plugin class ``plugin`` adds."""
    from hydra.core.config_search_path import ConfigSearchPath, SearchPathElement

    class _Recorder(ConfigSearchPath):
        def __init__(self) -> None:
            self.elements: list[SearchPathElement] = []

        def get_path(self) -> MutableSequence[SearchPathElement]:
            return self.elements

        def append(self, provider: str, path: str, anchor: Any = None) -> None:
            self.elements.append(SearchPathElement(provider, path))

        def prepend(self, provider: str, path: str, anchor: Any = None) -> None:
            self.elements.insert(0, SearchPathElement(provider, path))

    recorder = _Recorder()
    try:
        plugin().manipulate_search_path(recorder)
    except Exception:  # noqa: BLE001 - a broken plugin: Hydra reports it when it composes
        return []
    return [(str(e.provider), str(e.path)) for e in recorder.elements]


def _editable_dir(dist: metadata.Distribution) -> Path | None:
    try:
        info = json.loads(dist.read_text("direct_url.json") or "{}")
    except (OSError, ValueError):
        return None
    url = str(info.get("url", ""))
    if info.get("dir_info", {}).get("editable") and url.startswith("file://"):
        return Path(url[len("file://") :]).resolve()
    return None


@functools.lru_cache(maxsize=None)
def _owner(module_file: str, provider: str) -> tuple[str, str | None]:
    """(name, version) of the distribution of a plugin's module file (``provider`` if none)."""
    target = Path(module_file).resolve()
    dists = list(metadata.distributions())
    for dist in dists:  # installed: the distribution's RECORD lists the file
        for f in dist.files or ():
            if (
                f.parts[:1] == ("hydra_plugins",)
                and Path(str(dist.locate_file(f))).resolve() == target
            ):
                return dist.metadata["Name"] or dist.name, dist.version
    editable = [(d, _editable_dir(d)) for d in dists]
    under = [(len(p.parts), d) for d, p in editable if p is not None and target.is_relative_to(p)]
    if under:  # installed in editable mode: the deepest source directory that holds it
        dist = max(under, key=lambda t: t[0])[1]
        return dist.metadata["Name"] or dist.name, dist.version
    for dist in dists:  # the convention of docs/plugins.md: the provider is the package's name
        if _normal(dist.metadata["Name"] or dist.name) == _normal(provider):
            return dist.metadata["Name"] or dist.name, dist.version
    return provider, None


def _search_path_plugins() -> Iterator[Any]:
    from hydra.core.plugins import Plugins
    from hydra.plugins.search_path_plugin import SearchPathPlugin

    yield from Plugins.instance().discover(SearchPathPlugin)


def config_plugins() -> dict[str, dict[str, Any]]:
    """The distributions whose search-path plugin adds options to mpcil's config groups.

    Returns:
        Name -> ``{"version", "config", "groups"}``: the version (None if no distribution owns
        the plugin), the search-path entries and the groups they add options to.
    """
    groups = _mpcil_groups()
    out: dict[str, dict[str, Any]] = {}
    for plugin in _search_path_plugins():
        for provider, path in _search_path_entries(plugin):
            extends = sorted(_groups_of(path) & groups)
            if not extends:
                continue
            module = sys.modules.get(plugin.__module__)
            source = str(getattr(module, "__file__", "") or "")
            name, version = _owner(source, provider) if source else (provider, None)
            if _normal(name) == _OWN:
                continue
            entry = out.setdefault(name, {"version": version, "config": [], "groups": []})
            if path not in entry["config"]:
                entry["config"].append(path)
            entry["groups"] = sorted(set(entry["groups"]) | set(extends))
    return out


def installed() -> dict[str, dict[str, Any]]:
    """Every installed mpcil plugin package.

    Returns:
        Distribution name -> ``version`` (None if it cannot be told), its ``entry_points``
        (``group:name``) and its ``config`` search-path entries with the ``groups`` they add
        options to (each key only when the package has any), sorted by name.
    """
    out = entry_point_plugins()
    for name, entry in config_plugins().items():
        have = out.setdefault(name, {"version": entry["version"]})
        have["version"] = have["version"] or entry["version"]
        have["config"], have["groups"] = entry["config"], entry["groups"]
    return dict(sorted(out.items()))
