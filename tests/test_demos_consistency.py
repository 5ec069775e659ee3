"""Kinematic consistency of demonstration files: honest laps pass on every plant, with noise and
without the optional columns; each unit mistake and swapped pair is named with its factor."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from mpcil.core.track import Curve, Track
from mpcil.demos import Demonstrations
from mpcil.demos.consistency import CHECKS, factors
from mpcil.demos.file import DemosFileError, read_demos_file, write_demos_file
from mpcil.human import HumanDriver
from mpcil.human.params import calibrated_params
from mpcil.plants import make_plant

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


# ------------------------------------------------------- dead, constant and lagged channels
@pytest.fixture(scope="module")
def paper_frame(tmp_path_factory) -> pd.DataFrame:
    """Two laps of the calibrated human on the pacejka plant on the paper's road (cached)."""
    from mpcil.demos import load_demos

    demos = load_demos("synthetic", n_laps=2, progress=False)
    return pd.read_csv(write_demos_file(demos, tmp_path_factory.mktemp("paper") / "laps.csv"))


def _lagged(frame: pd.DataFrame, column: str, seconds: float) -> pd.DataFrame:
    """``column`` recorded ``seconds`` late (each lap's first value held at its start)."""
    out = frame.copy()
    steps = int(round(seconds / 0.1))
    first = out.groupby("lap")[column].transform("first")
    out[column] = out.groupby("lap")[column].shift(steps).fillna(first)
    return out


def _refused(path: str, track: Track, column: str, *fragments: str, **kwargs) -> str:
    with pytest.raises(DemosFileError) as info:
        read_demos_file(path, track, **kwargs)
    msg = str(info.value)
    assert "\n" not in msg and path in msg and f"column '{column}', rows " in msg, msg
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)
    return msg


@pytest.mark.parametrize(
    ("column", "value", "what"),
    [
        ("delta", 0.0, "0 (a dead channel)"),
        ("phi", 0.0, "0 (a dead channel)"),
        ("a_y", 0.0, "0 (a dead channel)"),
        ("beta", 0.0, "0 (a dead channel)"),
        ("yaw_rate", 0.0, "0 (a dead channel)"),
        ("beta", 0.01, "0.01 (a constant channel)"),
    ],
)
def test_dead_or_constant_channel_is_refused(column, value, what, frames, track, tmp_path) -> None:
    """Before, the zeroed column's check was left out and the file trained without a word."""
    frame = frames["pacejka"].copy()
    frame[column] = value
    path = _write(frame, tmp_path / f"{column}.csv")
    _refused(
        path,
        track,
        column,
        f"{column} is {what} in every row of all 2 laps",
        f"demos.allow_constant=[{column}]",
        f"rows 1-{len(frame)}",
    )
    _refused(path, track, column, what, kinematics=False)  # not a kinematic matter
    if column == "beta":  # the documented override, for a channel that may truly be constant
        read_demos_file(path, track, allow_constant=[column])


def test_channel_scaled_far_below_si_units_is_refused(frames, track, tmp_path) -> None:
    """delta x 1e-9 carried too little signal to be measured, so its check was left out."""
    frame = frames["pacejka"].copy()
    frame["delta"] *= 1e-9
    msg = _refused(
        _write(frame, tmp_path / "tiny.csv"),
        track,
        "delta",
        "carries almost no signal",
        "the factor of 'delta' within 0.5-2",
        "(in 2 of 2 laps)",
    )
    measured = float(msg.split("delta is x")[1].split()[0])
    assert 0.5e-9 < measured < 2e-9, msg


@pytest.mark.parametrize(
    ("column", "against", "accepted"),
    [
        ("d", "phi", "-0.3 to 0.3 s"),
        ("phi", "yaw_rate", "-0.3 to 0.3 s"),
        ("a_y", "yaw_rate", "-0.3 to 0.3 s"),
        ("delta", "yaw_rate", "-0.5 to 0.3 s"),
        ("yaw_rate", "phi", "-0.3 to 0.3 s"),
    ],
)
def test_lagged_channel_is_named_with_its_lag(
    column, against, accepted, paper_frame, tmp_path
) -> None:
    """A channel recorded 1 s late passed every check (the factors are lag-blind); on the
    paper's road (laps of 86 s: on laps of 14 s a lag of 1 s already fails a factor check)."""
    path = _write(_lagged(paper_frame, column, 1.0), tmp_path / f"lag_{column}.csv")
    msg = _refused(path, Track.paper(), column, f"s behind {against}", "a lagged channel", accepted)
    lag = float(msg.split(f"{column} is ")[1].split(" s behind")[0])
    assert 0.7 <= lag <= 1.2, msg  # delta leads the yaw rate by 0.1-0.2 s in honest laps


def test_honest_lags_are_within_their_ranges(laps, track) -> None:
    from mpcil.demos.consistency import LAG_CHECKS_BY_COLUMN, lags

    for plant in PLANTS:
        for lap in laps[plant].laps:
            cols = {
                k: getattr(lap, k)
                for k in ("t", "sigma", "d", "phi", "delta", "beta", "yaw_rate", "a_y")
            }
            measured = lags(cols, track)
            assert set(measured) == set(LAG_CHECKS_BY_COLUMN), measured
            for name, lag in measured.items():
                assert abs(lag) <= 0.2 + 1e-9, (plant, name, lag)


def test_allow_constant_is_checked_and_reaches_the_source(frames, track, tmp_path) -> None:
    from mpcil.demos import FileDemos

    frame = frames["bicycle"].copy()
    frame["beta"] = 0.0
    path = _write(frame, tmp_path / "no_beta.csv")
    demos = FileDemos(path, allow_constant=["beta"]).load(track)
    assert demos.meta["allow_constant"] == ["beta"]
    with pytest.raises(DemosFileError, match="dead channel"):
        FileDemos(path).load(track)
    with pytest.raises(ValueError, match="'sigma' is not a channel; accepted: a list of d, phi"):
        FileDemos(path, allow_constant=["sigma"])


def test_check_command_reports_dead_channels(frames, tmp_path, capsys) -> None:
    from mpcil.demos.__main__ import main

    frame = frames["pacejka"].copy()
    frame["beta"] = 0.0
    path = _write(frame, tmp_path / "zero_beta.csv")
    assert main(["check", str(path), "--no-kinematics"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "column 'beta'" in err and "dead channel" in err, err
    assert main(["check", str(path), "--no-kinematics", "--allow-constant", "beta"]) == 0
