"""Kinematic consistency of demonstration files: honest laps pass on every plant, with noise and
without the optional columns; each unit mistake and swapped pair is named with its factor."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from mpcil.demos import Demonstrations
from mpcil.demos.consistency import CHECKS, factors
from mpcil.demos.file import DemosFileError, read_demos_file, write_demos_file
from mpcil.human import HumanDriver
from mpcil.human.params import calibrated_params
from mpcil.plants import make_plant
from mpcil.track import Curve, Track

PLANTS = ("bicycle", "pacejka", "commonroad")
# per-sample sensor noise (1 sigma) of a careful recording: lane camera, IMU, steering encoder
NOISE = {
    "sigma": 0.05,
    "d": 0.02,
    "phi": 0.003,
    "delta": 0.0005,
    "beta": 0.002,
    "yaw_rate": 0.003,
    "a_y": 0.1,
}


@pytest.fixture(scope="module")
def track() -> Track:
    """A 190 m road with a left and a right curve (radii 300 m and 500 m)."""
    curves = [
        Curve(kappa=1 / 300, arc=30.0, entry=25.0, exit=25.0),
        Curve(kappa=-1 / 500, arc=20.0, entry=20.0, exit=20.0),
    ]
    return Track.from_curves(curves, [15.0, 20.0, 15.0], name="consistency")


@pytest.fixture(scope="module")
def laps(track: Track) -> dict[str, Demonstrations]:
    """Two laps of the calibrated synthetic human per plant."""
    out = {}
    for plant_name in PLANTS:
        plant = make_plant(plant_name, track)
        with warnings.catch_warnings():  # commonroad borrows the pacejka calibration (as export)
            warnings.simplefilter("ignore", UserWarning)
            params = calibrated_params(plant_name)
        drive = HumanDriver(plant, params).drive(n_laps=2, seed=1)
        out[plant_name] = Demonstrations(drive, track, source=f"test:{plant_name}")
    return out


@pytest.fixture(scope="module")
def frames(laps, tmp_path_factory) -> dict[str, pd.DataFrame]:
    tmp = tmp_path_factory.mktemp("frames")
    return {name: pd.read_csv(write_demos_file(d, tmp / f"{name}.csv")) for name, d in laps.items()}


def _write(frame: pd.DataFrame, path) -> str:
    frame.to_csv(path, index=False, float_format="%.17g")
    return str(path)


def _noisy(frame: pd.DataFrame, scale: float, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    out = frame.copy()
    for column, sd in NOISE.items():
        if column in out:
            out[column] = out[column] + scale * sd * rng.standard_normal(len(out))
    # keep sigma non-decreasing (a noisy odometer is smoothed before export)
    out["sigma"] = out.groupby("lap")["sigma"].cummax()
    return out


# ---------------------------------------------------------------------- honest files pass
@pytest.mark.parametrize("plant", PLANTS)
def test_honest_laps_pass_clean_noisy_and_minimal(plant, frames, track, tmp_path) -> None:
    frame = frames[plant]
    read_demos_file(_write(frame, tmp_path / "clean.csv"), track)
    for seed in range(3):  # twice the noise of a careful recording
        read_demos_file(_write(_noisy(frame, 2.0, seed), tmp_path / f"noisy{seed}.csv"), track)
    minimal = frame[["lap", "t", "sigma", "d", "phi", "delta"]]
    read_demos_file(_write(minimal, tmp_path / "minimal.csv"), track)
    read_demos_file(_write(_noisy(minimal, 2.0, 7), tmp_path / "minimal_noisy.csv"), track)


@pytest.mark.parametrize("plant", PLANTS)
def test_honest_factors_are_close_to_one(plant, laps, track) -> None:
    """The measured factors of clean laps, against the accepted ranges (docs/demos.md)."""
    for lap in laps[plant].laps:
        f = factors(
            {
                k: getattr(lap, k)
                for k in ("t", "sigma", "d", "phi", "delta", "beta", "yaw_rate", "a_y")
            },
            track,
        )
        assert set(f) == {c.column for c in CHECKS}
        for name in ("sigma", "phi", "yaw_rate", "a_y"):
            assert abs(f[name] - 1.0) < 0.01, (name, f[name])
        # delta: the plant's own car against the nominal car's steady-state steering gain (the
        # default pacejka car has 10 % less yaw-rate gain, plant.yaw_gain_mismatch: about 1.11)
        assert 0.65 < f["delta"] < 1.25, f["delta"]


# ---------------------------------------------------------------------- mistakes are named
def _deg(column):
    return lambda f: f.assign(**{column: np.degrees(f[column])})


MISTAKES = {
    "phi_degrees": (_deg("phi"), "phi", "degrees instead of radians (x57.3)", 57.3),
    "delta_degrees": (_deg("delta"), "delta", "degrees instead of radians (x57.3)", 57.3),
    "yaw_rate_degrees": (_deg("yaw_rate"), "yaw_rate", "deg/s instead of rad/s (x57.3)", 57.3),
    "a_y_in_g": (
        lambda f: f.assign(a_y=f.a_y / 9.81),
        "a_y",
        "an acceleration in g instead of m/s^2 (x1/9.81)",
        1 / 9.81,
    ),
    "steering_wheel": (
        lambda f: f.assign(delta=f.delta * f.steering_ratio),
        "delta",
        "a steering-wheel angle where the road-wheel angle belongs (x steering ratio 15.5)",
        15.5,
    ),
    "sigma_km": (
        lambda f: f.assign(sigma=f.sigma / 1000),
        "sigma",
        "arc length in km instead of m (x1/1000)",
        1e-3,
    ),
    "swap_phi_delta": (
        lambda f: f.assign(phi=f.delta, delta=f.phi),
        "phi",
        "columns 'phi' and 'delta' swapped",
        None,
    ),
    "swap_d_phi": (
        lambda f: f.assign(phi=f.d, d=f.phi),
        "d",
        "columns 'd' and 'phi' swapped",
        None,
    ),
    "swap_yaw_rate_a_y": (
        lambda f: f.assign(yaw_rate=f.a_y, a_y=f.yaw_rate),
        "yaw_rate",
        "columns 'yaw_rate' and 'a_y' swapped",
        None,
    ),
    "d_right_positive": (
        lambda f: f.assign(d=-f.d),
        "d",
        "the opposite sign convention (x-1",
        None,
    ),
}


def _expect_mistake(
    path: str, track: Track, column: str, mistake: str, factor: float | None, rows: str = "rows 1-"
) -> str:
    with pytest.raises(DemosFileError) as info:
        read_demos_file(path, track)
    msg = str(info.value)
    assert "\n" not in msg and path in msg and "accepted:" in msg
    assert f"column '{column}', {rows}" in msg and "(lines " in msg, msg
    assert "; likely " in msg and mistake in msg.split("; likely ")[1], msg
    if factor is not None:
        measured = float(msg.split(" is x")[1].split()[0])
        assert abs(np.log(measured / factor)) < np.log(1.15), (measured, factor, msg)
    return msg


@pytest.mark.parametrize("case", sorted(MISTAKES))
def test_unit_mistake_is_named(case, frames, track, tmp_path) -> None:
    change, column, mistake, factor = MISTAKES[case]
    frame = frames["pacejka"]  # steering ratio 15.5
    path = _write(change(frame.copy()), tmp_path / f"{case}.csv")
    msg = _expect_mistake(path, track, column, mistake, factor)
    assert "(in 2 of 2 laps)" in msg


@pytest.mark.parametrize("case", ["phi_degrees", "steering_wheel", "sigma_km"])
def test_unit_mistake_is_named_without_optional_columns(case, frames, track, tmp_path) -> None:
    change, column, mistake, factor = MISTAKES[case]
    frame = change(frames["pacejka"].copy())
    minimal = frame[["lap", "t", "sigma", "d", "phi", "delta"]]
    if case == "steering_wheel":  # without the column, the reader's default ratio 15 is named
        mistake = mistake.replace("15.5", "15")
    _expect_mistake(_write(minimal, tmp_path / f"{case}.csv"), track, column, mistake, factor)


@pytest.mark.parametrize("case", ["phi_degrees", "a_y_in_g", "steering_wheel"])
def test_unit_mistake_is_named_in_noisy_files(case, frames, track, tmp_path) -> None:
    change, column, mistake, factor = MISTAKES[case]
    noisy = change(_noisy(frames["commonroad"], 1.0, 3))  # commonroad: ratio 15
    mistake = mistake.replace("15.5", "15")
    factor = 15.0 * 0.73 if case == "steering_wheel" else factor  # its car steers less
    _expect_mistake(_write(noisy, tmp_path / f"{case}.csv"), track, column, mistake, factor)


def test_only_the_bad_lap_is_reported(frames, track, tmp_path) -> None:
    frame = frames["bicycle"].copy()
    second = frame.lap == 1
    frame.loc[second, "a_y"] = frame.loc[second, "a_y"] / 9.81
    first_row = int(np.flatnonzero(second)[0]) + 1
    msg = _expect_mistake(
        _write(frame, tmp_path / "lap1.csv"),
        track,
        "a_y",
        "an acceleration in g",
        1 / 9.81,
        f"rows {first_row}-{len(frame)}",
    )
    assert "lap 1:" in msg
    assert "(in 1 of 2 laps)" in msg


def test_kinematics_can_be_turned_off(frames, track, tmp_path) -> None:
    path = _write(MISTAKES["a_y_in_g"][0](frames["bicycle"].copy()), tmp_path / "g.csv")
    demos = read_demos_file(path, track, kinematics=False)
    assert demos.meta["kinematics_checked"] is False


def test_check_command_names_the_mistake(tmp_path, capsys) -> None:
    """``python -m mpcil.demos check`` on an export with phi in degrees (Track.paper())."""
    from mpcil.demos.__main__ import main

    path = tmp_path / "laps.csv"
    assert main(["export", str(path), "--plant", "bicycle", "--n-laps", "2"]) == 0
    capsys.readouterr()
    frame = pd.read_csv(path)
    frame["phi"] = np.degrees(frame["phi"])
    _write(frame, path)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "column 'phi'" in err and "degrees instead of radians" in err
