"""Metrics of mpcil (paper sec. 4.4): signal functions, the human model, the registry.

    from mpcil import metrics
    metrics.names()                      # built-ins + installed plugins
    metrics.compute(MetricContext(rollouts, demos, ol))   # {"ol_error_mean": ..., ...}
    metrics.srr(wheel_angle_rad, dt)     # reversals per minute

See docs/metrics.md (definitions) and docs/plugins.md (adding a metric from another package).
"""

# registers the built-in metrics, then the diag/ ones (in this order: the listing's)
from mpcil.metrics import builtin, diag  # noqa: E402,F401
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
from mpcil.metrics.signals import lateral_jerk, srr, steering_reversals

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
    "lateral_jerk",
    "names",
    "register",
    "srr",
    "steering_reversals",
]
