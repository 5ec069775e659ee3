"""The second driver family: the two-point visual control driver (docs/human.md, "Two-point")."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from _app import run_main
from _fixtures import small_track
from hydra import compose, initialize_config_dir
from test_config import CONF
from test_e2e import METRICS

from mpcil import metrics
from mpcil.algos.dagger import DAgger, labelled_rollout
from mpcil.config.build import validate
from mpcil.config.check import ConfigError
from mpcil.config.factories import make_policy
from mpcil.core.track import Track
from mpcil.demos import Demonstrations, SyntheticDemos
from mpcil.demos.file import read_demos_file, write_demos_file
from mpcil.demos.synthetic import generate
from mpcil.human import calibrate as cal
from mpcil.human.families import FAMILIES, family
from mpcil.human.params import (
    calibrated_params,
    calibration_key,
    default_plant_config,
    load_calibration,
)
from mpcil.human.two_point import TwoPointDriver, visual_angles
from mpcil.human.two_point_params import TwoPointParams
from mpcil.metrics.context import MetricContext
from mpcil.plants import make_plant
from mpcil.tracking import Tracker
from mpcil.tracking.keys import config_hash

QUIET = dict(motor_noise=0.0, steer_noise=0.0, update_cv=0.0, offset_std=0.0, wander_std=0.0)


@pytest.fixture(scope="module")
def paper_laps(tmp_path_factory):
    """The default two-point demonstrations: default plant, seed 0, 10 laps."""
    return generate(
        Track.paper(),
        "pacejka",
        n_laps=10,
        seed=0,
        progress=False,
        cache_dir=tmp_path_factory.mktemp("demos"),
        driver="two_point",
    )


@pytest.fixture(scope="module")
def road():
    track = small_track()
    return track, make_plant("bicycle", track)


def test_visual_angles_of_points_ahead_on_a_straight() -> None:
    """On a straight, 1 m right of a point on the centreline 10 m ahead, heading along the
    road: the point lies atan(1/10) to the left; turned towards it, straight ahead."""
    track = Track.from_curves([], [200.0], name="straight")
    obs = np.array([[0.0, 0.0, 50.0, -1.0, 0.0, 0.0], [0.0, 0.0, 50.0, -1.0, np.arctan(0.1), 0.0]])
    near, far = visual_angles(track, obs, np.zeros(2), 10.0, 40.0)
    np.testing.assert_allclose(near, [np.arctan(0.1), 0.0], atol=1e-9)
    np.testing.assert_allclose(far, [np.arctan(1 / 40), np.arctan(1 / 40) - np.arctan(0.1)])


def test_calibrated_driver_stays_on_the_paper_road_and_reproduces_its_calibration(paper_laps):
    """The shipped two-point demonstrations: on the road, exactly the statistics the
    calibration recorded for seed 0, and the entry's means within the tolerances the donges
    driver is held to; the noise-free driver comes to rest on the guard's road."""
    key = calibration_key("pacejka", default_plant_config(), family="two_point")
    rec = load_calibration()["calibrations"][key]
    assert rec["family"] == "two_point" and rec["seeds"] == [0, 1, 2, 3, 4]
    stats = metrics.compute(MetricContext(paper_laps.laps, paper_laps), cal.METRIC_NAMES)
    assert stats["off_road"] == 0.0
    for lap in paper_laps.laps:
        assert np.abs(lap.d).max() < lap.lane_width / 2
        assert lap.meta["driver"] == "two_point" and lap.meta["n_updates"] > 100
    for t in cal.targets():
        assert stats[t.key] == pytest.approx(rec["per_seed"]["0"][t.key], rel=1e-9, abs=1e-12)
    mean = cal.mean_statistics({int(s): v for s, v in rec["per_seed"].items()})
    for t in cal.targets():
        assert rec["achieved"][t.key] == pytest.approx(mean[t.key], rel=1e-12, abs=1e-15)
        assert abs(mean[t.key] - t.paper) <= t.tolerance + 1e-12, t.key
    assert rec["achieved"]["late_corrections"] <= cal.REST_ALLOWED and rec["comes_to_rest"]


def test_its_demonstrations_pass_the_file_checks(paper_laps, tmp_path):
    """Same channels and file format as the donges driver's: written and read back by
    ``python -m mpcil.demos check``'s reader (schema, ranges, kinematic consistency)."""
    path = tmp_path / "two_point.csv"
    write_demos_file(Demonstrations(paper_laps.laps[:3], Track.paper(), source="two_point"), path)
    back = read_demos_file(path, Track.paper())
    assert len(back.laps) == 3
    for lap, ref in zip(back.laps, paper_laps.laps):
        np.testing.assert_allclose(lap.d, ref.d, atol=1e-6)
        np.testing.assert_allclose(lap.delta, ref.delta, atol=1e-9)


def test_population_differs_across_seeds_and_repeats_for_a_seed(road):
    track, plant = road
    driver = TwoPointDriver(plant, calibrated_params("bicycle", family="two_point"))
    a, b, c = (driver.drive(2, seed=s) for s in (0, 0, 1))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.d, y.d)
        np.testing.assert_array_equal(x.delta, y.delta)
    assert not np.allclose(a[0].delta[:20], c[0].delta[:20])
    assert a[0].meta["lap_offset"] != c[0].meta["lap_offset"]


def test_noise_free_driver_keeps_its_position_on_a_straight() -> None:
    track = Track.from_curves([], [300.0], name="straight")
    plant = make_plant("bicycle", track)
    p = TwoPointParams().with_values(**QUIET, offset_mean=-0.5)
    lap = TwoPointDriver(plant, p).drive(1, seed=0)[0]
    np.testing.assert_allclose(lap.d, -0.5, atol=1e-9)
    np.testing.assert_allclose(lap.delta, 0.0, atol=1e-12)


def test_shadow_labels_are_the_drivers_own_actions_on_its_own_laps(road):
    """Known answer of DAgger's labeller: the noise-free driver's laps, driven by the labeller
    itself (beta = 1), give back their states and actions bit for bit."""
    track, plant = road
    driver = TwoPointDriver(
        plant, calibrated_params("bicycle", family="two_point").with_values(**QUIET)
    )
    laps = driver.drive(2, seed=3)
    obs0 = np.zeros((2, 6))
    obs0[:, 3] = [lap.d[0] for lap in laps]
    n = min(len(lap) for lap in laps) - 1
    policy = make_policy("nn", track, "delta", d_la=9.72)
    out = labelled_rollout(policy, plant, driver, obs0, n, beta=1.0)
    assert out.expert.all() and out.valid.all()
    for i, lap in enumerate(laps):
        np.testing.assert_array_equal(out.states[i], lap.states("delta")[:n])
        np.testing.assert_array_equal(out.labels[i], lap.actions("delta")[:n])
    demos = Demonstrations(laps, track, source="synthetic")
    for lap in demos.laps:
        lap.meta["driver_params"] = driver.params.as_dict()
    labeller = DAgger(driver="two_point").labeller(plant, demos.laps)
    assert isinstance(labeller, TwoPointDriver) and labeller.params == driver.params


def test_unknown_driver_names_are_refused_with_the_accepted_names() -> None:
    with pytest.raises(ValueError, match="demos.driver='salvucci'.*accepted: donges, two_point"):
        SyntheticDemos(driver="salvucci")
    with pytest.raises(ValueError, match="accepted: donges, two_point"):
        family("two-point")
    with pytest.raises(ValueError, match=r"demos.two_point.k_far is set .* demos.driver=two_point"):
        SyntheticDemos(two_point={"k_far": 0.3})
    with pytest.raises(ValueError, match="k_near must be > 0"):
        SyntheticDemos(driver="two_point", two_point={"k_near": -1.0})
    with pytest.raises(ValueError, match="unknown two_point driver parameters"):
        SyntheticDemos(driver="two_point", two_point={"k_mid": 1.0})
    assert set(FAMILIES) == {"donges", "two_point"}


@pytest.mark.parametrize(
    ("overrides", "needles"),
    [
        (["demos.driver=salvucci"], ["demos.driver='salvucci'", "accepted: donges, two_point"]),
        (["+demos.two_point.reaction=0.2"], ["unknown two_point driver parameters", "reaction"]),
        (["demos.driver=two_point", "demos.two_point.far_time=0"], ["far_time must be > 0"]),
    ],
)
def test_bad_driver_config_is_one_line_before_launch(overrides, needles) -> None:
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides, return_hydra_config=True)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert "\n" not in str(err.value)
    for needle in needles:
        assert needle in str(err.value), (needle, str(err.value))


def test_the_new_keys_are_hash_neutral_at_their_defaults() -> None:
    """``demos.two_point`` at its defaults leaves every run's config hash as it was; the
    family or a parameter set makes another hash."""
    from omegaconf import OmegaConf

    def resolved(*overrides: str) -> dict:
        with initialize_config_dir(str(CONF), version_base="1.3"):
            return OmegaConf.to_container(
                compose("config", overrides=list(overrides)), resolve=True
            )

    now = resolved()
    before = copy.deepcopy(now)
    del before["demos"]["two_point"]  # the config as it was before the second family
    assert config_hash(now) == config_hash(before)
    two_point = resolved("demos.driver=two_point")
    assert config_hash(two_point) != config_hash(now)
    changed = copy.deepcopy(two_point)
    changed["demos"]["two_point"]["k_far"] = 0.3
    assert config_hash(changed) != config_hash(two_point)


def test_calibrate_fits_the_two_point_family(tmp_path) -> None:
    """The calibration command's search on the two-point family (a short road, 2 laps)."""
    short = small_track()
    lines: list[str] = []
    record = cal.calibrate(
        "bicycle", seeds=0, budget=4, n_laps=2, track=short, log=lines.append, driver="two_point"
    )
    assert record["family"] == "two_point" and record["free"] == [
        p.name for p in FAMILIES["two_point"].free
    ]
    assert "--driver two_point" in record["command"]
    assert lines[0].startswith("-- stage 'explore': k_far, k_near")
    path = cal.write(record, tmp_path / "params.json", key="bicycle@two_point")
    assert calibrated_params("bicycle", path, family="two_point") == TwoPointParams.from_dict(
        record["params"]
    )
    with pytest.raises(ValueError, match="no such human calibration of the donges driver"):
        calibration_key("bicycle", entry="bicycle@two_point", path=path)
    with pytest.raises(SystemExit):
        cal.main(["--driver", "salvucci", "--check"])


def test_smoke_row_trains_on_the_two_point_driver(workdir, mlflow_uri, capsys):
    """In this process (``run_main``): the command line of a training run is launched as a
    user does in test_e2e.py; what differs here is the driver family only."""
    import mpcil.run

    code = run_main(
        mpcil.run.main,
        "mpcil.run",
        [
            "experiment=row1_nn_bc",
            "budget=smoke",
            "demos.n_laps=4",
            "demos.driver=two_point",
            "progress=false",
            f"tracking.uri={mlflow_uri}",
            "tracking.experiment=e2e_two_point",
            f"hydra.run.dir={workdir / 'out'}",
        ],
    )
    out = capsys.readouterr()
    assert code == 0, out.out[-3000:] + out.err[-3000:]
    (run,) = Tracker(mlflow_uri, "e2e_two_point").search()
    assert run.data.params["row"] == "row1_nn_bc"
    assert run.data.params["demos.driver"] == "two_point"
    for key in METRICS:
        assert math.isfinite(run.data.metrics[key]), key
