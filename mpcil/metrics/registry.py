"""The metric registry: mpcil's own metrics by decorator, other packages' by entry point.

A metric is a callable ``metric(ctx: MetricContext) -> float | dict[str, float]`` registered
under a name. mpcil registers its built-ins with :func:`register`; an installed distribution
adds metrics through the entry-point group ``mpcil.metrics`` (``name = "module:callable"``),
loaded lazily on the first call of :func:`names`, :func:`get`, :func:`compute` or
:func:`describe` (docs/plugins.md).

Policy on failures (documented in docs/metrics.md):

* :func:`compute` raises :class:`MetricError` naming the metric that raised or returned a bad
  value; a run never logs a silently incomplete set of metrics.
* An entry point that cannot be imported, or whose name is already taken, is skipped with a
  ``RuntimeWarning`` naming the distribution, so one broken plugin does not disable mpcil.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mpcil.metrics.context import MetricContext

__all__ = [
    "ENTRY_POINT_GROUP",
    "MetricError",
    "register",
    "names",
    "get",
    "compute",
    "describe",
    "format_listing",
]

ENTRY_POINT_GROUP = "mpcil.metrics"
_NAME = re.compile(r"^([a-z][a-z0-9_]*/)?[a-z][a-z0-9_]*$")
"""A metric name: lower-case identifier, optionally under one namespace (``diag/cl_gap``)."""

Metric = Callable[["MetricContext"], "float | dict[str, float]"]


class MetricError(RuntimeError):
    """A metric failed or returned something that is not a float or a dict of floats."""

    def __init__(self, name: str, message: str) -> None:
        """A failure of metric ``name``.

        Args:
            name: the metric.
            message: what went wrong.
        """
        super().__init__(f"metric {name!r}: {message}")
        self.metric = name


@dataclass(frozen=True)
class _Entry:
    name: str
    func: Metric
    source: str  # distribution that provides it ("mpcil" for the built-ins)


_REGISTRY: dict[str, _Entry] = {}
_entry_points_loaded = False


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"metric name {name!r} is invalid: use lower-case letters, digits and '_', starting "
            "with a letter, optionally after one 'namespace/' (it becomes an MLflow metric key)"
        )
    return name


def register(name: str, source: str = "mpcil") -> Callable[[Metric], Metric]:
    """Decorator registering ``func(ctx) -> float | dict[str, float]`` as metric ``name``.

    Args:
        name: the metric's name: lower case, digits and underscores, not yet registered.
        source: the distribution that provides it (``mpcil`` for the built-ins).

    Returns:
        The decorator; it registers ``func`` and returns it unchanged.

    Raises:
        ValueError: an invalid or already registered name.
    """
    _check_name(name)

    def deco(func: Metric) -> Metric:
        if not callable(func):
            raise TypeError(f"metric {name!r} must be callable, got {type(func).__name__}")
        if name in _REGISTRY and _REGISTRY[name].func is not func:
            raise ValueError(f"metric {name!r} is already registered by {_REGISTRY[name].source}")
        _REGISTRY[name] = _Entry(name, func, source)
        return func

    return deco


def _entry_points() -> Iterable[metadata.EntryPoint]:
    return metadata.entry_points(group=ENTRY_POINT_GROUP)


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    # The built-ins and mpcil's diagnostics are registered already: importing this module
    # imports the package mpcil.metrics first, which imports them (so they win name clashes).

    for ep in sorted(_entry_points(), key=lambda e: e.name):
        owner = getattr(ep, "dist", None)
        dist = owner.name if owner is not None else "unknown distribution"
        try:
            _check_name(ep.name)
            if ep.name in _REGISTRY:
                raise ValueError(f"the name is already registered by {_REGISTRY[ep.name].source}")
            func = ep.load()
            if not callable(func):
                raise TypeError(f"{ep.value} is a {type(func).__name__}, not a callable")
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not disable mpcil
            warnings.warn(
                f"skipping metric entry point {ep.name!r} = {ep.value!r} from {dist}: {exc}",
                RuntimeWarning,
                stacklevel=3,
            )
            continue
        _REGISTRY[ep.name] = _Entry(ep.name, func, dist)


def names() -> list[str]:
    """Names of all available metrics: mpcil's built-ins in definition order, then plugins.

    Returns:
        The metric names.
    """
    _load_entry_points()
    return list(_REGISTRY)


def get(name: str) -> Metric:
    """The metric callable registered as ``name``.

    Args:
        name: a name from :func:`names`.

    Returns:
        ``func(ctx) -> float | dict[str, float]``.

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    _load_entry_points()
    try:
        return _REGISTRY[name].func
    except KeyError:
        raise ValueError(f"unknown metric {name!r}; available: {', '.join(_REGISTRY)}") from None


def _as_float(name: str, key: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise MetricError(name, f"value {key!r} is {type(value).__name__}, not a number") from None
    if math.isinf(out):
        raise MetricError(name, f"value {key!r} is infinite")
    return out


def compute(ctx: MetricContext, names: Iterable[str] | None = None) -> dict[str, float]:
    """Evaluate metrics on ``ctx`` into a flat ``{key: float}`` dict.

    A float result is logged under the metric's name, a dict result as ``<name>_<key>`` per
    entry. NaN is allowed ("not applicable", e.g. ``ol_error`` without an open-loop batch);
    infinities are not.

    Args:
        ctx: a :class:`MetricContext`.
        names: the metrics to evaluate; None for every registered metric.

    Returns:
        Metric key to value.

    Raises:
        ValueError: an unknown name.
        MetricError: a metric failed or returned something else than floats (the original
            exception chained).
    """
    selected = list(_names_all() if names is None else names)
    out: dict[str, float] = {}
    for name in selected:
        func = get(name)
        try:
            result = func(ctx)
        except MetricError:
            raise
        except Exception as exc:
            raise MetricError(name, f"{type(exc).__name__}: {exc}") from exc
        if isinstance(result, dict):
            if not result:
                raise MetricError(name, "returned an empty dict")
            for key, value in result.items():
                if not isinstance(key, str) or not re.match(r"^[a-z0-9_]+$", key):
                    raise MetricError(name, f"result key {key!r} is not a lower-case identifier")
                out[f"{name}_{key}"] = _as_float(name, key, value)
        else:
            out[name] = _as_float(name, name, result)
    return out


def _names_all() -> list[str]:
    return names()


def describe() -> list[tuple[str, str, str]]:
    """``(name, source distribution, first line of the docstring)`` for every metric.

    Returns:
        One tuple per metric, in :func:`names` order.
    """
    _load_entry_points()
    rows = []
    for entry in _REGISTRY.values():
        doc = (entry.func.__doc__ or "").strip().splitlines()
        rows.append((entry.name, entry.source, doc[0].strip() if doc else ""))
    return rows


def format_listing() -> str:
    """The installed metrics as a plain-text table (``python -m mpcil.metrics``).

    Returns:
        The table's text.
    """
    rows = describe()
    header = ("metric", "source", "description")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(2)]
    lines = [
        f"{header[0]:<{widths[0]}}  {header[1]:<{widths[1]}}  {header[2]}",
        f"{'-' * widths[0]}  {'-' * widths[1]}  {'-' * len(header[2])}",
    ]
    lines += [f"{n:<{widths[0]}}  {s:<{widths[1]}}  {d}" for n, s, d in rows]
    lines.append(
        f"\n{len(rows)} metrics; plugins register through the entry-point group "
        f"{ENTRY_POINT_GROUP!r} (docs/plugins.md)"
    )
    return "\n".join(lines)
