"""The example metric plugin plugins/mpcil-ttlc: TLC known answers, and entry-point discovery
after a user-style install (``pip install`` of a copy into a fresh venv, checked in a fresh
process; the test environment itself is left alone)."""

import json
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from _venv import Venv

PLUGIN = Path(__file__).resolve().parents[1] / "plugins" / "mpcil-ttlc"
sys.path.insert(0, str(PLUGIN))  # the pure function is testable without installing
from mpcil_ttlc import time_to_lane_crossing  # noqa: E402

sys.path.remove(str(PLUGIN))


def test_tlc_known_answers():
    dt, w = 0.1, 3.5
    # moving left at 0.5 m/s from the centre: left edge (0.9 m) reaches 1.75 m after 0.85 m
    tlc = time_to_lane_crossing(0.5 * dt * np.arange(5), dt, w)
    np.testing.assert_allclose(tlc, (1.75 - 0.9 - 0.05 * np.arange(5)) / 0.5)
    # moving right at 0.2 m/s from d = -0.5: right edge has 1.75 - 0.9 - 0.5 = 0.35 m to go
    d = -0.5 - 0.2 * dt * np.arange(3)
    np.testing.assert_allclose(time_to_lane_crossing(d, dt, w)[0], 0.35 / 0.2)
    # no lateral motion: capped at TLC_MAX; edge already over the line: 0
    assert np.all(time_to_lane_crossing(np.full(4, 0.3), dt, w) == 20.0)
    assert np.all(time_to_lane_crossing(np.full(4, -0.9), dt, w) == 0.0)
    with pytest.raises(ValueError, match="finite"):
        time_to_lane_crossing(np.array([0.0, np.nan, 0.0]), dt, w)


@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory) -> Venv:
    """A fresh venv (seeing mpcil and its dependencies) with a copy of the plugin pip-installed
    into it; the environment the tests run in is left alone."""
    root = tmp_path_factory.mktemp("ttlc")
    src = root / "mpcil-ttlc"
    shutil.copytree(PLUGIN, src)  # build artefacts stay out of the repository
    venv = Venv(root / "venv")
    venv.pip_install(src)
    return venv


CHECK = textwrap.dedent("""
    import json
    from types import SimpleNamespace
    import numpy as np
    from mpcil import metrics
    from mpcil.core.trajectory import Trajectory

    t = np.arange(0, 60, 0.1)
    z = np.zeros(t.size)
    d = -0.5 + 0.3 * np.sin(2 * np.pi * t / 10)  # d_dot peaks at 0.188 m/s
    lap = Trajectory(t=t, beta=z, yaw_rate=z, sigma=13.9 * t, d=d, phi=z, delta=z, a_y=z)
    ctx = metrics.MetricContext([lap], SimpleNamespace(laps=[lap], track=None))
    src = {n: s for n, s, _ in metrics.describe()}
    from mpcil.tracking.plugins import installed  # what a run's provenance.json records
    print(json.dumps({"names": metrics.names(), "source": src.get("ttlc"),
                      "values": metrics.compute(ctx, ["ttlc"]),
                      "listing": metrics.format_listing(), "plugins": installed()}))
""")


def test_installed_plugin_is_discovered_and_computed(plugin_venv, tmp_path):
    out = json.loads(plugin_venv.run_python(CHECK, cwd=tmp_path).stdout.strip().splitlines()[-1])
    assert "ttlc" in out["names"] and out["names"][:2] == ["ol_error", "cl_likelihood"]
    assert out["source"] == "mpcil-ttlc"
    vals = out["values"]
    assert set(vals) == {"ttlc_min", "ttlc_p5"}
    assert all(np.isfinite(v) for v in vals.values())
    # closest approach: right edge at d = -0.8 is 0.05 m from the line; TLC there is small
    assert 0.0 < vals["ttlc_min"] <= vals["ttlc_p5"] < 20.0
    d = -0.5 + 0.3 * np.sin(2 * np.pi * np.arange(0, 60, 0.1) / 10)
    ref = time_to_lane_crossing(d, 0.1, 3.5)
    assert vals["ttlc_min"] == pytest.approx(ref.min())
    assert vals["ttlc_p5"] == pytest.approx(np.percentile(ref, 5))
    assert "ttlc" in out["listing"] and "mpcil-ttlc" in out["listing"]
    # a metric-only package: its entry point, no config options
    assert out["plugins"] == {
        "mpcil-ttlc": {"version": "0.1.0", "entry_points": ["mpcil.metrics:ttlc"]}
    }
