"""The synthetic human driver, its calibration and the synthetic demonstrations (with cache)."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
from scipy.special import ndtr

from mpcil import metrics
from mpcil.core.track import Curve, Track
from mpcil.core.vehicle import V_X, VehicleParams
from mpcil.demos import Demonstrations, load_demos
from mpcil.demos import cache as demo_cache
from mpcil.demos.synthetic import generate
from mpcil.human import DriverParams, HumanDriver, calibrated_params, steady_state_gain
from mpcil.human import calibrate as cal
from mpcil.human.driver import CarResponse, RoadPreview, heading_pulse, lateral_pulse
from mpcil.human.params import (
    FREE_PARAMETERS,
    calibration_key,
    default_plant_config,
    differing_plant_fields,
    load_calibration,
    params_path,
)
from mpcil.metrics.context import MetricContext
from mpcil.plants import make_plant

QUIET = dict(acc_noise=0.0, motor_noise=0.0, offset_std=0.0, wander_std=0.0)


@pytest.fixture(scope="module")
def short() -> Track:
    return Track.from_curves(
        [Curve(kappa=0.004, arc=40.0, entry=30.0, exit=30.0)], [20.0, 30.0], name="short"
    )


# ---------------------------------------------------------------------- building blocks
def test_pulses_have_the_documented_shapes() -> None:
    w = heading_pulse(1.0, 0.02)  # sin^2 bell: symmetric, peak 1 mid-way, area T/2
    assert w.size == 50 and w.max() == pytest.approx(1.0, abs=1e-3)
    np.testing.assert_allclose(w, w[::-1], atol=1e-15)
    assert np.argmax(w) in (24, 25) and w[0] < 0.01
    assert w.sum() * 0.02 == pytest.approx(0.5, rel=1e-12)
    x = lateral_pulse(2.0, 0.02)  # doublet: zero area, antisymmetric, peak |.| 1
    assert x.size == 100 and abs(x.sum()) < 1e-12 and np.abs(x).max() == pytest.approx(1.0)
    np.testing.assert_allclose(x, -x[::-1], atol=1e-12)
    assert x[:50].sum() > 0  # out to the left first
    with pytest.raises(ValueError, match="at least 2 steps"):
        heading_pulse(0.01, 0.02)


def test_road_preview_mean_kappa_on_an_arc() -> None:
    kappa = 1 / 300.0
    track = Track.from_curves([Curve(kappa=kappa, arc=200.0, entry=50.0, exit=50.0)], [50.0, 50.0])
    prev = RoadPreview.of(track)
    s = np.array([120.0, 160.0])  # on the arc, 10 and 50 m past its start at 100 m
    np.testing.assert_allclose(prev.mean_kappa(s, 20.0), kappa, rtol=1e-9)
    np.testing.assert_allclose(prev.kappa_at(s), kappa, rtol=1e-12)
    # over the clothoid (50-100 m) the mean of a linear ramp is its mid value
    np.testing.assert_allclose(prev.mean_kappa(np.array([60.0]), 20.0), kappa * 20 / 50, rtol=1e-6)


def test_car_response_settles_to_the_steady_state_gain(short: Track) -> None:
    """A unit-area steering impulse turns the course by v / G rad and then d grows at v chi."""
    plant = make_plant("bicycle", short)
    resp = CarResponse.measure(plant, tau_nm=0.1)
    g = steady_state_gain(plant)
    assert resp.chi(np.array([3.9]))[0] == pytest.approx(V_X / g, rel=3e-3)
    assert resp.chi(np.array([-0.1]))[0] == 0.0 and resp.d(np.array([0.0]))[0] == 0.0
    slope = (resp.d(np.array([6.0])) - resp.d(np.array([5.0])))[0]
    assert slope == pytest.approx(V_X * resp.g_chi[-1], rel=1e-12)
    # prediction weights: a command long past has settled into the seen course (no effect)
    w_chi, w_d = resp.prediction_weights(1.0, n_past=100, n_future=50, dt=0.02)
    assert abs(w_chi[0]) < 1e-4 * np.abs(w_chi).max() and abs(w_d[0]) < 1e-3 * np.abs(w_d).max()


def test_steady_state_gain_equals_bicycle_theory(short: Track) -> None:
    p = VehicleParams()
    wheelbase = p.lf + p.lr
    understeer = p.mass / wheelbase * (p.lr / p.cf - p.lf / p.cr)  # rad per m/s^2
    expected = wheelbase + understeer * V_X**2
    assert steady_state_gain(make_plant("bicycle", short)) == pytest.approx(expected, rel=2e-3)


def test_params_validation() -> None:
    with pytest.raises(ValueError, match="unknown driver parameters.*accepted"):
        DriverParams.from_dict({"offset_mean": -0.5, "speed": 3.0})
    with pytest.raises(ValueError, match="tau_nm must be > 0"):
        DriverParams(tau_nm=0.0).validate()
    with pytest.raises(ValueError, match="correction_gain must be in"):
        DriverParams(correction_gain=1.5).validate()
    with pytest.raises(ValueError, match="acc_leak must be >= 0"):
        DriverParams(acc_leak=-1.0).validate()
    assert DriverParams.from_dict(DriverParams().as_dict()) == DriverParams()


# ---------------------------------------------------------------------- driving
def test_noise_free_driver_on_a_straight_holds_its_offset_exactly() -> None:
    straight = Track(np.array([0.0, 200.0]), np.array([0.0, 0.0]), name="straight")
    driver = HumanDriver(make_plant("bicycle", straight), DriverParams(offset_mean=-0.5, **QUIET))
    lap = driver.drive(n_laps=1, seed=0)[0]
    np.testing.assert_allclose(lap.d, -0.5, atol=1e-12)
    np.testing.assert_allclose(lap.delta, 0.0, atol=1e-15)
    assert lap.meta["n_corrections"] == 0


def test_noise_free_driver_takes_a_curve_smoothly(short: Track) -> None:
    driver = HumanDriver(
        make_plant("bicycle", short), DriverParams(offset_mean=0.0, cut_gain=0, **QUIET)
    )
    lap = driver.drive(n_laps=1, seed=0)[0]
    g = driver.gain
    assert np.max(np.abs(lap.d)) < 0.4  # stays near its line (0 m) through a tight (R 250 m) curve
    # the arc is 50-90 m: anticipatory steering ~G kappa, reached before the arc ends
    assert np.mean(lap.delta[(lap.sigma > 60) & (lap.sigma < 85)]) == pytest.approx(
        g * 0.004, rel=0.25
    )
    assert np.all(np.abs(lap.delta) < 2.0 * g * 0.004)
    assert lap.meta["n_corrections"] == len(lap.meta["correction_sigma"]) <= 6


def test_preferred_position_keeps_a_margin_to_the_lane_line(short: Track) -> None:
    driver = HumanDriver(make_plant("bicycle", short), DriverParams(edge_margin=0.4))
    limit = short.lane_width / 2 - 0.4
    x = np.linspace(-4.0, 4.0, 801)
    y, slope = driver._edge_limit(x)
    assert np.all(np.abs(y) < limit) and np.all(np.diff(y) > 0)  # bounded, monotone
    inside = np.abs(x) <= limit - 0.4
    np.testing.assert_array_equal(y[inside], x[inside])  # the identity well inside the lane
    np.testing.assert_allclose(slope[1:-1], (y[2:] - y[:-2]) / (x[2:] - x[:-2]), atol=2e-3)
    with pytest.raises(ValueError, match="edge_margin"):
        HumanDriver(make_plant("bicycle", short), DriverParams(edge_margin=1.75))


def test_noise_free_driver_comes_to_rest(monkeypatch) -> None:
    """The calibration's guard: after a curve the calibrated driver without noise stops
    correcting; a driver whose internal model thinks the car responds half as much
    over-corrects (effective gain ~1.7) and oscillates, which the guard counts."""
    plant = make_plant("pacejka", cal.rest_track())
    g = steady_state_gain(plant)
    params = calibrated_params("pacejka", plant_config=plant.describe())
    assert cal.late_corrections(params, plant, g) <= cal.REST_ALLOWED
    measure = CarResponse.measure

    def underestimated(plant, tau_nm, dt=0.02):
        r = measure(plant, tau_nm, dt)
        return dataclasses.replace(r, g_chi=0.5 * r.g_chi, g_d=0.5 * r.g_d)

    monkeypatch.setattr(CarResponse, "measure", staticmethod(underestimated))
    assert cal.late_corrections(params, plant, g) > 5


def test_recording_layout(short: Track) -> None:
    laps = HumanDriver(make_plant("bicycle", short), DriverParams()).drive(n_laps=2, seed=1)
    for lap in laps:
        np.testing.assert_allclose(np.diff(lap.t), 0.1, atol=1e-12)
        assert lap.dt == 0.1 and lap.sigma[0] == 0.0
        assert short.length - V_X * 0.1 < lap.sigma[-1] <= short.length
        np.testing.assert_array_equal(lap.action, lap.delta)
        assert lap.lane_width == short.lane_width and lap.steering_ratio == 15.0


def test_same_seed_same_laps_other_seed_other_laps(short: Track) -> None:
    plant = make_plant("bicycle", short)
    a = HumanDriver(plant, DriverParams()).drive(n_laps=3, seed=5)
    b = HumanDriver(plant, DriverParams()).drive(n_laps=3, seed=5)
    c = HumanDriver(plant, DriverParams()).drive(n_laps=3, seed=6)
    for x, y in zip(a, b):
        for name in ("d", "delta", "a_y", "yaw_rate"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
    n = min(len(a[0]), len(c[0]))
    assert np.max(np.abs(a[0].d[:n] - c[0].d[:n])) > 1e-3


def test_lap_offsets_are_stratified(short: Track) -> None:
    p = DriverParams(offset_mean=-0.5, offset_std=0.2)
    laps = HumanDriver(make_plant("bicycle", short), p).drive(n_laps=10, seed=2)
    u = np.sort(ndtr((np.array([lap.meta["lap_offset"] for lap in laps]) + 0.5) / 0.2))
    assert np.all((u >= np.arange(10) / 10) & (u < np.arange(1, 11) / 10))  # one per decile


# ---------------------------------------------------------------------- calibration
def test_loss_and_parameter_mapping() -> None:
    exact = {t.key: t.paper for t in cal.targets()}
    assert cal.loss(exact) == 0.0
    assert cal.loss({**exact, "srr": exact["srr"] + 3.0}) == pytest.approx(1.0)
    assert cal.loss({**exact, "off_road": 2.0}) == pytest.approx(2 * cal.OFF_ROAD_COST)
    assert cal.loss({**exact, "late_corrections": 3.0}) == pytest.approx(2 * cal.REST_COST)
    for p in FREE_PARAMETERS:
        for x in (p.low, 0.5 * (p.low + p.high), p.high):
            assert cal.from_unit(cal.to_unit(x, p), p) == pytest.approx(x, rel=1e-12)
    # the targets are the paper's human row
    assert exact["lateral_deviation_mean"] == -0.54 and exact["srr"] == 19.5
    assert exact["cl_likelihood"] == 1.22 and exact["lateral_jerk_std"] == 0.13


def test_calibrate_smoke_writes_a_record(short: Track, tmp_path) -> None:
    lines: list[str] = []
    record = cal.calibrate("bicycle", seeds=0, budget=8, n_laps=2, track=short, log=lines.append)
    evals = [line for line in lines if line.startswith("eval")]
    assert 7 <= record["evaluations"] <= 8 + 6 and len(evals) == record["evaluations"]
    assert lines[0].startswith("-- stage 'explore'") and evals[0].startswith("eval    1/8")
    assert "late_corrections" in record["achieved"] and isinstance(record["comes_to_rest"], bool)
    best = min(float(line.split()[3]) for line in evals)
    assert record["loss"] == pytest.approx(best, rel=1e-3)  # the record is the best evaluation
    assert set(record["achieved"]) >= {t.key for t in cal.targets()}
    path = cal.write(record, tmp_path / "params.json")
    cal.write({**record, "plant": "other"}, path)
    data = load_calibration(path)
    assert set(data["calibrations"]) == {"bicycle", "other"}
    assert calibrated_params("bicycle", path) == DriverParams.from_dict(record["params"])
    assert "| SRR (1/min) | 19.5 |" in cal.table(record)


def test_shipped_calibration_is_the_default() -> None:
    """The default plant uses the entry made on its parameters; both pacejka entries ship:
    ``pacejka`` (no rate limit, yaw_gain_mismatch 0.1; seeds 0-4) and ``pacejka@rate-limited``
    (the first Table 1's plant: rate limit 0.8 rad/s, no mismatch; seed 0)."""
    data = json.loads(params_path().read_text())["calibrations"]
    config = default_plant_config()
    rec = data[calibration_key("pacejka", config)]
    assert not differing_plant_fields(rec["plant_config"], config)
    assert calibrated_params("pacejka", plant_config=config) == DriverParams.from_dict(
        rec["params"]
    )
    for key, rate_limit, mismatch, seeds in (
        ("pacejka", None, 0.1, [0, 1, 2, 3, 4]),
        ("pacejka@rate-limited", 0.8, 0.0, [0]),
    ):
        entry = data[key]
        assert entry["plant"] == "pacejka" and entry["seeds"] == seeds, key
        assert entry["plant_config"]["steer_rate_limit"] == rate_limit
        assert entry["plant_config"]["yaw_gain_mismatch"] == mismatch
        assert entry["n_laps"] == 10 and entry["targets"]["srr"] == 19.5
        assert entry["comes_to_rest"] is True and set(entry["per_seed"]) == set(map(str, seeds))


def test_default_demonstrations_reproduce_the_calibration(tmp_path) -> None:
    """The shipped demos (default plant, seed 0, 10 laps): on the road, and exactly the
    statistics the calibration recorded for seed 0; its mean and spread are those of its
    per-seed statistics; the recorded pass/fail agrees with the tolerances."""
    rec = load_calibration()["calibrations"][calibration_key("pacejka", default_plant_config())]
    demos = generate(
        Track.paper(), "pacejka", n_laps=10, seed=0, progress=False, cache_dir=tmp_path
    )
    stats = metrics.compute(MetricContext(demos.laps, demos), cal.METRIC_NAMES)
    assert stats["off_road"] == 0.0
    for key in (t.key for t in cal.targets()):
        assert stats[key] == pytest.approx(rec["per_seed"]["0"][key], rel=1e-9, abs=1e-12), key
    per_seed = {int(s): v for s, v in rec["per_seed"].items()}
    mean = cal.mean_statistics(per_seed)
    for t in cal.targets():
        assert rec["achieved"][t.key] == pytest.approx(mean[t.key], rel=1e-12, abs=1e-15)
        assert rec["spread"][t.key] == pytest.approx(cal.spread(per_seed)[t.key], rel=1e-12)
        assert rec["pass"][t.key] == (abs(mean[t.key] - t.paper) <= t.tolerance + 1e-12)
    assert rec["achieved"]["late_corrections"] <= cal.REST_ALLOWED
    # the mean over the seeds within the calibration tolerance of the paper's human row (docs/human.md)
    for t in cal.targets():
        assert abs(mean[t.key] - t.paper) <= t.tolerance + 1e-12, t.key


# ---------------------------------------------------------------------- demonstrations cache
def test_cache_hit_returns_identical_data_without_simulating(short, tmp_path, monkeypatch):
    first = generate(
        short,
        "bicycle",
        n_laps=2,
        seed=4,
        params=DriverParams(),
        progress=False,
        cache_dir=tmp_path,
    )
    assert isinstance(first, Demonstrations) and first.meta["cache"]["hit"] is False
    assert first.verify() and len(list(tmp_path.glob("*.npz"))) == 1

    def no_simulation(*args, **kwargs):
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(HumanDriver, "drive", no_simulation)
    again = generate(
        short,
        "bicycle",
        n_laps=2,
        seed=4,
        params=DriverParams(),
        progress=False,
        cache_dir=tmp_path,
    )
    assert again.meta["cache"]["hit"] is True
    assert again.digest == first.digest and again.source == first.source
    for a, b in zip(first.laps, again.laps):
        for name in ("t", "sigma", "d", "phi", "delta", "a_y", "beta", "yaw_rate", "action"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.meta == b.meta
    # anything in the key changes it: seed, laps, driver parameters, plant
    for kwargs in ({"seed": 5}, {"n_laps": 3}, {"params": DriverParams(delay=0.15)}):
        args = {"n_laps": 2, "seed": 4, "params": DriverParams(), **kwargs}
        with pytest.raises(AssertionError, match="cache should have been used"):
            generate(short, "bicycle", progress=False, cache_dir=tmp_path, **args)


def test_corrupt_cache_file_is_regenerated(short, tmp_path) -> None:
    first = generate(
        short,
        "bicycle",
        n_laps=1,
        seed=0,
        params=DriverParams(),
        progress=False,
        cache_dir=tmp_path,
    )
    (path,) = tmp_path.glob("*.npz")
    path.write_bytes(b"not an npz")
    with pytest.warns(UserWarning, match="unreadable demonstrations cache"):
        again = generate(
            short,
            "bicycle",
            n_laps=1,
            seed=0,
            params=DriverParams(),
            progress=False,
            cache_dir=tmp_path,
        )
    assert again.digest == first.digest and again.meta["cache"]["hit"] is False


def test_cache_location_follows_mpcil_cache(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("MPCIL_CACHE", str(tmp_path))
    assert demo_cache.cache_dir() == tmp_path / "demos"
    monkeypatch.delenv("MPCIL_CACHE")
    assert demo_cache.cache_dir() == demo_cache.Path.home() / ".cache" / "mpcil" / "demos"


@pytest.mark.filterwarnings("ignore:no human calibration")
def test_load_demos_synthetic_uses_the_cache(short, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("MPCIL_CACHE", str(tmp_path))
    demos = load_demos(
        "synthetic",
        short,
        plant="bicycle",
        n_laps=1,
        seed=0,
        params={"offset_std": 0.1},
        progress=False,
    )
    assert demos.source == "synthetic:bicycle:seed0" and len(demos) == 1
    assert demos.meta["config"]["driver"]["offset_std"] == 0.1
    assert len(os.listdir(tmp_path / "demos")) == 1
