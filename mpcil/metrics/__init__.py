"""Metrics of mpcil (paper sec. 4.4): signal functions, the human model, the registry.

    from mpcil import metrics
    metrics.names()                      # built-ins + installed plugins
    metrics.get("srr")                   # a registered metric: MetricContext -> value
    metrics.compute(MetricContext(rollouts, demos, ol))   # {"ol_error_mean": ..., ...}
    metrics.srr_per_minute(wheel_angle_rad, dt)   # the signal function: reversals per minute

A name means one thing: ``get(name)`` is the registered metric (it takes a
:class:`MetricContext`); the signal functions it is built from carry their own names
(:func:`srr_per_minute`, :func:`lateral_jerk_signal`, :func:`steering_reversals`).
``metrics.srr`` is a deprecated alias of :func:`srr_per_minute`, kept because mpcil's
stable public API names it (docs/architecture.md). See docs/metrics.md (definitions) and docs/plugins.md (adding a metric from
another package).
"""

from __future__ import annotations

import warnings
from typing import Any

# registers the built-in metrics, cl_w1, then the diag/ ones (in this order: the listing's)
# isort: off
from mpcil.metrics import builtin, wasserstein, diag  # noqa: F401

# isort: on
from mpcil.metrics.context import MetricContext
from mpcil.metrics.likelihood import HumanLateralModel, gaussian_density
from mpcil.metrics.registry import (
    ENTRY_POINT_GROUP,
    MetricError,
    compute,
    describe,
    format_listing,
    get,
    names,
    register,
)
from mpcil.metrics.signals import lateral_jerk_signal, srr_per_minute, steering_reversals

__all__ = [
    "ENTRY_POINT_GROUP",
    "HumanLateralModel",
    "MetricContext",
    "MetricError",
    "compute",
    "describe",
    "format_listing",
    "gaussian_density",
    "get",
    "lateral_jerk_signal",
    "names",
    "register",
    "srr_per_minute",
    "steering_reversals",
]

_DEPRECATED = {"srr": srr_per_minute}
"""Old names of the signal functions that mpcil's stable public API still lists (docs/architecture.md)."""


def __getattr__(name: str) -> Any:
    """``metrics.srr``: the signal function under its old name, with a DeprecationWarning."""
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warnings.warn(
            f"mpcil.metrics.{name} is deprecated: it is the signal function "
            f"mpcil.metrics.{new.__name__} (the registered metric is metrics.get({name!r}))",
            DeprecationWarning,
            stacklevel=2,
        )
        return new
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
