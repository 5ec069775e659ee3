"""The metric registry: decorator, entry points, compute() flattening and error policy."""

import subprocess
import sys
from importlib import metadata
from types import SimpleNamespace

import numpy as np
import pytest

from mpcil.core.trajectory import Trajectory
from mpcil.metrics import MetricContext, registry

BUILTINS = ["ol_error", "cl_likelihood", "off_road", "lateral_jerk", "lateral_deviation", "srr"]


def _traj(n=30):
    z = np.zeros(n)
    t = np.arange(n) * 0.1
    return Trajectory(
        t=t, beta=z, yaw_rate=z, sigma=13.9 * t, d=0.1 * np.sin(t), phi=z, delta=z, a_y=z
    )


@pytest.fixture
def ctx():
    lap = _traj()
    return MetricContext([lap], SimpleNamespace(laps=[lap], track=None))


@pytest.fixture
def clean_registry(monkeypatch):
    """A private copy of the registry, with the entry points re-read from a fake list."""
    import mpcil.metrics.builtin  # noqa: F401

    reg = {k: v for k, v in registry._REGISTRY.items() if v.source == "mpcil"}
    monkeypatch.setattr(registry, "_REGISTRY", reg)
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    fake: list = []
    monkeypatch.setattr(registry, "_entry_points", lambda: fake)
    return fake


# module-level callables the fake entry points below point at
def constant_metric(ctx):
    """A test metric returning 2."""
    return 2


def _ep(name, value):
    return metadata.EntryPoint(name=name, value=value, group=registry.ENTRY_POINT_GROUP)


def test_names_lists_builtins_first():
    assert registry.names()[: len(BUILTINS)] == BUILTINS


def test_a_metric_name_means_one_thing():
    """A name exported by mpcil.metrics that is also a registered metric's name is that metric
    (bug: ``metrics.srr`` and ``metrics.lateral_jerk`` were signal functions while
    ``metrics.get("srr")`` and ``metrics.get("lateral_jerk")`` were the registered metrics)."""
    from mpcil import metrics

    for name in BUILTINS:
        if name in metrics.__all__:
            assert getattr(metrics, name) is metrics.get(name), name
    assert not hasattr(metrics, "lateral_jerk")
    assert metrics.get("lateral_jerk") is metrics.builtin.lateral_jerk
    assert metrics.get("srr") is metrics.builtin.srr


def test_the_old_srr_name_is_a_deprecated_alias_of_the_signal_function():
    """The stable public API (docs/architecture.md) lists ``mpcil.metrics.srr(wheel_angle_rad, dt, ...)``."""
    from mpcil import metrics

    with pytest.deprecated_call(match="srr_per_minute"):
        old = metrics.srr
    assert old is metrics.srr_per_minute
    wheel = np.radians([0, 6, 2, 8, 7, 1, 3, 0])
    assert old(wheel, 1.0, cutoff_hz=None) == pytest.approx(25.714, abs=1e-3)


def test_get_unknown_lists_known_names():
    with pytest.raises(ValueError, match=r"unknown metric 'nope'; available: ol_error, "):
        registry.get("nope")


def test_register_validates_names_and_duplicates(clean_registry):
    with pytest.raises(ValueError, match="invalid"):
        registry.register("Bad-Name")
    with pytest.raises(ValueError, match="already registered by mpcil"):
        registry.register("srr")(lambda ctx: 0.0)


def test_compute_flattens_dicts_and_validates_results(clean_registry, ctx):
    registry.register("pair")(lambda c: {"lo": 1, "hi": np.float32(2.5)})
    registry.register("single")(lambda c: np.int64(7))
    out = registry.compute(ctx, ["pair", "single"])
    assert out == {"pair_lo": 1.0, "pair_hi": 2.5, "single": 7.0}
    assert all(type(v) is float for v in out.values())

    registry.register("inf")(lambda c: float("inf"))
    with pytest.raises(registry.MetricError, match="metric 'inf': value 'inf' is infinite"):
        registry.compute(ctx, ["inf"])
    registry.register("text")(lambda c: "high")
    with pytest.raises(registry.MetricError, match="not a number"):
        registry.compute(ctx, ["text"])
    registry.register("badkey")(lambda c: {"Mean Value": 1.0})
    with pytest.raises(registry.MetricError, match="identifier"):
        registry.compute(ctx, ["badkey"])


def test_compute_raises_metric_error_naming_the_metric(clean_registry, ctx):
    def broken(c):
        raise ZeroDivisionError("division by zero")

    registry.register("broken")(broken)
    with pytest.raises(registry.MetricError) as info:
        registry.compute(ctx, ["lateral_deviation", "broken"])
    assert info.value.metric == "broken"
    assert "metric 'broken': ZeroDivisionError: division by zero" in str(info.value)
    assert isinstance(info.value.__cause__, ZeroDivisionError)


def test_entry_points_load_lazily(clean_registry, ctx):
    clean_registry.append(_ep("constant", f"{__name__}:constant_metric"))
    assert not registry._entry_points_loaded
    assert "constant" in registry.names()
    assert registry.get("constant") is constant_metric
    assert registry.compute(ctx, ["constant"]) == {"constant": 2.0}
    rows = {n: (src, doc) for n, src, doc in registry.describe()}
    assert rows["constant"] == ("unknown distribution", "A test metric returning 2.")
    assert rows["srr"][0] == "mpcil"


def test_broken_or_clashing_entry_points_are_skipped_with_a_warning(clean_registry):
    clean_registry.extend(
        [
            _ep("missing", "no_such_module_xyz:metric"),
            _ep("srr", f"{__name__}:constant_metric"),
            _ep("notcallable", f"{__name__}:BUILTINS"),
            _ep("ok", f"{__name__}:constant_metric"),
        ]
    )
    with pytest.warns(RuntimeWarning) as record:
        available = registry.names()
    messages = " | ".join(str(w.message) for w in record)
    assert "'missing'" in messages and "No module named 'no_such_module_xyz'" in messages
    assert "'srr'" in messages and "already registered by mpcil" in messages
    assert "'notcallable'" in messages and "not a callable" in messages
    assert "ok" in available and "missing" not in available and "notcallable" not in available
    assert registry.get("srr") is not constant_metric


def test_format_listing_and_module_entry_point():
    listing = registry.format_listing()
    for name in BUILTINS:
        assert f"\n{name} " in listing
    proc = subprocess.run(
        [sys.executable, "-m", "mpcil.metrics"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].split() == ["metric", "source", "description"]
    for name in BUILTINS:
        assert any(
            line.split()[:2] == [name, "mpcil"] for line in proc.stdout.splitlines() if line.strip()
        )
