"""The human calibration over several driver seeds, its plant parameters and the entry choice."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from mpcil.core.track import Curve, Track
from mpcil.demos import SyntheticDemos
from mpcil.demos.synthetic import generate
from mpcil.human import DriverParams
from mpcil.human import calibrate as cal
from mpcil.human.driver import steady_state_gain
from mpcil.human.params import (
    PlantMismatchWarning,
    calibrated_params,
    calibration_key,
    default_plant_config,
    differing_plant_fields,
)
from mpcil.plants import make_plant


@pytest.fixture(scope="module")
def short() -> Track:
    return Track.from_curves(
        [Curve(kappa=0.004, arc=40.0, entry=30.0, exit=30.0)], [20.0, 30.0], name="short"
    )


# ---------------------------------------------------------------------- several seeds
def test_mean_statistics_and_spread_known_answer() -> None:
    per_seed = {
        0: {"srr": 10.0, "lateral_jerk_mean": 0.1, "off_road": 1.0},
        1: {"srr": 20.0, "lateral_jerk_mean": 0.3, "off_road": 2.0},
    }
    mean = cal.mean_statistics(per_seed)
    assert mean == pytest.approx({"srr": 15.0, "lateral_jerk_mean": 0.2, "off_road": 3.0})
    sp = cal.spread(per_seed)
    assert sp["srr"] == {"std": 5.0, "min": 10.0, "max": 20.0}
    assert sp["off_road"] == {"std": 0.5, "min": 1.0, "max": 2.0}


def test_two_seed_loss_is_the_loss_of_the_single_seed_means(short: Track) -> None:
    """2 seeds, 1 lap each: the evaluation's statistics are the mean of what each seed gives
    alone (off-road steps summed), its loss the loss of those means."""
    plant = make_plant("bicycle", short)
    rest = make_plant("bicycle", cal.rest_track())
    gain = steady_state_gain(plant)
    p = DriverParams()
    both = cal.evaluate(p, plant, gain, 1, (3, 7), rest)
    alone = {s: cal.evaluate(p, plant, gain, 1, s, rest) for s in (3, 7)}
    assert set(both.per_seed) == {3, 7}
    for key in alone[3].stats:
        a, b = alone[3].stats[key], alone[7].stats[key]
        expected = a + b if key == "off_road" else (a if key == "late_corrections" else (a + b) / 2)
        assert both.stats[key] == pytest.approx(expected, rel=1e-12, abs=1e-15), key
        if key != "late_corrections":
            assert both.per_seed[3][key] == a and both.per_seed[7][key] == b
    assert alone[3].stats["srr"] != alone[7].stats["srr"]  # the seeds do differ
    assert both.loss == pytest.approx(cal.loss(both.stats), rel=1e-12)
    by_hand = (
        sum(
            t.weight * ((both.stats[t.key] - t.paper) / t.tolerance) ** 2
            for t in cal.targets()
            if t.tolerance > 0
        )
        + cal.OFF_ROAD_COST * both.stats["off_road"]
    )
    assert both.loss == pytest.approx(by_hand, rel=1e-12)


def test_seeds_must_be_distinct_non_negative_integers() -> None:
    assert cal.as_seeds(4) == (4,) and cal.parse_seeds("0,1, 2") == (0, 1, 2)
    for bad in ("0,0", "a,b", "", "-1"):
        with pytest.raises(ValueError, match="accepted: distinct integers >= 0"):
            cal.parse_seeds(bad)


# ---------------------------------------------------------------------- --plant-param
def test_plant_param_parsing() -> None:
    got = cal.parse_plant_params(
        "pacejka", ["steer_rate_limit=null", "yaw_gain_mismatch=0.1", "mu=1e0"]
    )
    assert got == {"steer_rate_limit": None, "yaw_gain_mismatch": 0.1, "mu": 1.0}
    with pytest.raises(ValueError, match="steer_lag cannot be null; accepted: null only for"):
        cal.parse_plant_params("pacejka", ["steer_lag=None"])
    assert cal.parse_plant_params("pacejka", []) == {}
    with pytest.raises(ValueError) as err:
        cal.parse_plant_params("pacejka", ["yaw_gain=0.1"])
    msg = str(err.value)
    assert "\n" not in msg and "'yaw_gain'" in msg
    assert "accepted: mass," in msg and "steer_rate_limit" in msg and "yaw_gain_mismatch" in msg
    with pytest.raises(ValueError, match="must be a number or null"):
        cal.parse_plant_params("pacejka", ["mu=high"])
    with pytest.raises(ValueError, match="accepted: key=value"):
        cal.parse_plant_params("pacejka", ["mu"])
    with pytest.raises(ValueError, match=r"yaw_gain_mismatch must be in \(-0.5, 0.5\)"):
        cal.parse_plant_params("pacejka", ["yaw_gain_mismatch=0.7"])


def test_cli_rejects_an_unknown_plant_param_in_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as code:
        cal.main(["--plant", "pacejka", "--plant-param", "nope=1", "--output", "/nonexistent"])
    assert code.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "unknown PacejkaParams field(s) ['nope']; accepted: mass" in err
    with pytest.raises(SystemExit):
        cal.main(["--seed", "1", "--seeds", "0,1"])  # one or the other


def test_cli_takes_the_plant_options_of_the_app(capsys) -> None:
    """--plant is resolved as the app's plant=<option> (plugin packages' options included, see
    tests/test_plugin_plant.py): an unknown one is the app's line, naming the options."""
    with pytest.raises(SystemExit) as code:
        cal.main(["--plant", "pacejak", "--check"])
    assert code.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "python -m mpcil.human.calibrate: error: --plant pacejak: plant=pacejak: no such option "
        "(did you mean pacejka?); accepted: bicycle, commonroad, pacejka"
    )


def test_calibration_records_seeds_spread_and_plant(short: Track, tmp_path) -> None:
    lines: list[str] = []
    record = cal.calibrate(
        "pacejka",
        seeds=(0, 1),
        budget=6,
        n_laps=2,
        track=short,
        log=lines.append,
        start=DriverParams(),
        plant_kwargs={"steer_rate_limit": None, "yaw_gain_mismatch": 0.1},
    )
    assert record["seeds"] == [0, 1] and set(record["per_seed"]) == {"0", "1"}
    assert record["plant_config"]["steer_rate_limit"] is None
    assert record["plant_config"]["yaw_gain_mismatch"] == 0.1
    assert (
        "--plant-param steer_rate_limit=null --plant-param yaw_gain_mismatch=0.1"
        in (record["command"])
    )
    for key, sp in record["spread"].items():
        values = [record["per_seed"][s][key] for s in ("0", "1")]
        assert sp["min"] == min(values) and sp["max"] == max(values)
        assert sp["std"] == pytest.approx(abs(values[0] - values[1]) / 2, rel=1e-12)
        mean = sum(values) if key == "off_road" else np.mean(values)
        assert record["achieved"][key] == pytest.approx(mean, rel=1e-12)
    text = cal.table(record)
    assert "mean (n=2 seeds) | std | min | max" in text and "| SRR (1/min) | 19.5 |" in text
    assert cal.per_seed_table(record).count("\n") == 3  # header, rule, two seeds
    path = cal.write(record, tmp_path / "p.json", key="pacejka@test")
    data = json.loads(path.read_text())["calibrations"]
    assert list(data) == ["pacejka@test"] and data["pacejka@test"]["plant"] == "pacejka"


# ---------------------------------------------------------------------- entry choice and warning
def _calibrations(tmp_path, **entries) -> str:
    path = tmp_path / "cal.json"
    path.write_text(json.dumps({"calibrations": entries}))
    return str(path)


def _entry(plant_config: dict, offset: float, plant: str = "pacejka") -> dict:
    return {
        "plant": plant,
        "plant_config": plant_config,
        "params": DriverParams(offset_mean=offset).as_dict(),
    }


def test_the_entry_made_on_the_plant_parameters_is_chosen_else_a_warning(tmp_path) -> None:
    default = default_plant_config()
    base = {**default, "steer_rate_limit": 0.8, "yaw_gain_mismatch": 0.0}
    new = {**default, "steer_rate_limit": None, "yaw_gain_mismatch": 0.1}
    path = _calibrations(
        tmp_path, pacejka=_entry(new, -0.1), **{"pacejka@rate-limited": _entry(base, -0.2)}
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an exact match warns about nothing
        assert calibration_key("pacejka", new, path=path) == "pacejka"
        assert calibration_key("pacejka", base, path=path) == "pacejka@rate-limited"
        assert calibrated_params("pacejka", path, plant_config=base).offset_mean == -0.2
        assert calibrated_params("pacejka", path, plant_config=new).offset_mean == -0.1
        assert calibrated_params("pacejka", path).offset_mean == -0.1  # no config: the plant's key
    other = {**new, "yaw_gain_mismatch": 0.2}
    with pytest.warns(PlantMismatchWarning) as rec:
        assert calibrated_params("pacejka", path, plant_config=other).offset_mean == -0.1
    (w,) = rec
    msg = str(w.message)
    assert "\n" not in msg and "'pacejka' was made on other pacejka parameters" in msg
    assert "yaw_gain_mismatch: 0.1 (calibration) vs 0.2 (plant)" in msg
    assert "steer_rate_limit" not in msg and "using it anyway" in msg
    # an explicit entry is used as it is, with the warning when the plant differs
    with pytest.warns(PlantMismatchWarning, match="yaw_gain_mismatch: 0.0 .calibration. vs 0.1"):
        p = calibrated_params("pacejka", path, plant_config=new, entry="pacejka@rate-limited")
    assert p.offset_mean == -0.2
    with pytest.raises(
        ValueError, match=r"accepted: null .* \['pacejka', 'pacejka@rate-limited'\]"
    ):
        calibrated_params("pacejka", path, entry="pacejka@nope")
    # another plant borrows the entry made on the default plant as configured by default
    borrowed = -0.1 if not differing_plant_fields(new, default) else -0.2
    assert not differing_plant_fields(new if borrowed == -0.1 else base, default)
    with pytest.warns(UserWarning, match="no human calibration for plant 'commonroad'"):
        assert calibrated_params("commonroad", path).offset_mean == borrowed


def test_differing_plant_fields_names_each_field() -> None:
    a = {"name": "pacejka", "mu": 0.9, "steer_rate_limit": 0.8}
    assert differing_plant_fields(a, dict(a)) == []
    assert differing_plant_fields(a, {**a, "mu": 0.9 * (1 + 1e-14)}) == []  # JSON round trip
    assert differing_plant_fields(a, {**a, "steer_rate_limit": None, "x": 1.0}) == [
        "steer_rate_limit: 0.8 (calibration) vs None (plant)",
        "x: absent (calibration) vs 1.0 (plant)",
    ]


def test_synthetic_demos_warn_on_a_differing_plant_and_check_the_entry(short, tmp_path) -> None:
    plant = make_plant("pacejka", short, yaw_gain_mismatch=0.23)
    with pytest.warns(
        PlantMismatchWarning, match=r"yaw_gain_mismatch: \S+ \(calibration\) vs 0.23"
    ):
        demos = generate(short, plant, n_laps=1, seed=0, progress=False, cache_dir=tmp_path)
    assert len(demos) == 1 and demos.meta["config"]["plant"]["yaw_gain_mismatch"] == 0.23
    with pytest.raises(ValueError, match="demos.calibration='nope': no such human calibration"):
        SyntheticDemos(calibration="nope")
    chosen = SyntheticDemos(calibration="pacejka@rate-limited")
    assert chosen.calibration == "pacejka@rate-limited"
