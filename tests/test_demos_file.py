"""Users' own laps: the CSV/Parquet schema, round trips, kinematic completion and every rejection."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mpcil.core.track import Curve, Track
from mpcil.demos import Demonstrations, load_demos
from mpcil.demos.file import DemosFileError, read_demos_file, write_demos_file
from mpcil.human import DriverParams, HumanDriver
from mpcil.plants import make_plant


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.from_curves(
        [Curve(kappa=0.004, arc=40.0, entry=30.0, exit=30.0)], [20.0, 30.0], name="short"
    )


@pytest.fixture(scope="module")
def demos(track: Track) -> Demonstrations:
    plant = make_plant("bicycle", track)
    laps = HumanDriver(plant, DriverParams()).drive(n_laps=2, seed=3)
    return Demonstrations(laps, track, source="test")


@pytest.fixture()
def good_frame(demos: Demonstrations, tmp_path) -> pd.DataFrame:
    path = write_demos_file(demos, tmp_path / "laps.csv")
    return pd.read_csv(path)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_is_exact(demos: Demonstrations, track: Track, tmp_path, suffix: str) -> None:
    path = write_demos_file(demos, tmp_path / f"laps{suffix}")
    back = read_demos_file(path, track)
    assert len(back) == len(demos) == 2
    assert back.digest == demos.digest  # bit-identical arrays (CSV written with 17 digits)
    for a, b in zip(demos.laps, back.laps):
        np.testing.assert_array_equal(a.d, b.d)
        np.testing.assert_array_equal(a.delta, b.action)
    assert back.source == f"file:laps{suffix}"
    again = load_demos("file", track, path=path)
    assert again.digest == demos.digest


def test_missing_optional_columns_are_computed_from_kinematics(
    demos, track, good_frame, tmp_path
) -> None:
    path = tmp_path / "minimal.csv"
    good_frame.drop(columns=["beta", "yaw_rate", "a_y"]).to_csv(
        path, index=False, float_format="%.17g"
    )
    back = read_demos_file(path, track)
    assert back.meta["computed"] == ["beta", "yaw_rate", "a_y"]
    for true, est in zip(demos.laps, back.laps):
        inner = slice(2, -2)  # one-sided differences at the ends
        # yaw rate = phi_dot + kappa s_dot: central differences of a 10 Hz signal
        assert np.max(np.abs(est.yaw_rate - true.yaw_rate)[inner]) < 2e-3
        assert np.max(np.abs(est.beta - true.beta)[inner]) < 2e-3
        rms = np.sqrt(np.mean((est.a_y - true.a_y)[inner] ** 2))
        assert rms < 0.05 * np.sqrt(np.mean(true.a_y**2)) + 0.01


def test_resample_to_10_hz(demos, track, good_frame, tmp_path) -> None:
    lap0 = good_frame[good_frame.lap == 0]
    fine_t = np.arange(0.0, lap0.t.iloc[-1] + 1e-9, 0.05)
    fine = pd.DataFrame({c: np.interp(fine_t, lap0.t, lap0[c]) for c in lap0.columns})
    fine["t"], fine["lap"] = fine_t, 0
    path = tmp_path / "fine.csv"
    fine.to_csv(path, index=False, float_format="%.17g")
    with pytest.raises(DemosFileError, match=r"time step 0\.05 s"):
        read_demos_file(path, track)
    back = read_demos_file(path, track, resample=True)
    np.testing.assert_allclose(back.laps[0].d, demos.laps[0].d, atol=1e-12)


# ---------------------------------------------------------------------- rejections
def _expect(path, track, *fragments: str) -> str:
    with pytest.raises(DemosFileError) as info:
        read_demos_file(path, track)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert str(path) in msg and "accepted:" in msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_missing_file(track, tmp_path) -> None:
    _expect(tmp_path / "nope.csv", track, "does not exist")


def test_unsupported_suffix(track, tmp_path) -> None:
    path = tmp_path / "laps.xlsx"
    path.write_text("x")
    _expect(path, track, "unsupported file type '.xlsx'", ".parquet")


def test_empty_file(track, tmp_path) -> None:
    path = tmp_path / "empty.csv"
    path.write_text("")
    _expect(path, track, "empty")


def test_header_only(track, tmp_path) -> None:
    path = tmp_path / "header.csv"
    path.write_text("lap,t,sigma,d,phi,delta\n")
    _expect(path, track, "no rows")


def test_unparsable_csv(track, tmp_path) -> None:
    path = tmp_path / "broken.csv"
    path.write_text('lap,t,sigma,d,phi,delta\n0,0.0,"1.0,0,0,0\n')
    _expect(path, track, "cannot be parsed as CSV")


def test_unparsable_parquet(track, tmp_path) -> None:
    path = tmp_path / "broken.parquet"
    path.write_text("this is not parquet")
    _expect(path, track, "cannot be parsed as PARQUET")


def test_missing_column(track, good_frame, tmp_path) -> None:
    path = tmp_path / "nophi.csv"
    good_frame.drop(columns=["phi"]).to_csv(path, index=False)
    _expect(path, track, "column 'phi'", "missing column(s) phi", "required columns")


def test_semicolon_separated_reports_missing_columns(track, tmp_path) -> None:
    path = tmp_path / "semi.csv"
    path.write_text("lap;t;sigma;d;phi;delta\n0;0;0;0;0;0\n")
    _expect(path, track, "missing column(s) lap, t, sigma", "found: lap;t;sigma")


def test_nan_names_column_and_row(track, good_frame, tmp_path) -> None:
    frame = good_frame.copy()
    frame.loc[7, "d"] = np.nan
    path = tmp_path / "nan.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "column 'd'", "row 8 (line 9)", "empty or NaN")


def test_non_numeric_value(track, good_frame, tmp_path) -> None:
    frame = good_frame.astype({"delta": object})
    frame.loc[4, "delta"] = "left"
    path = tmp_path / "text.parquet"
    frame.astype({"delta": str}).to_parquet(path)
    _expect(path, track, "column 'delta'", "row 5", "'left' is not a number")


def test_non_monotonic_time(track, good_frame, tmp_path) -> None:
    frame = good_frame.copy()
    frame.loc[12, "t"] = frame.loc[10, "t"]
    path = tmp_path / "time.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "column 't'", "row 13 (line 14)", "does not increase")


def test_wrong_sample_time(track, good_frame, tmp_path) -> None:
    frame = good_frame.copy()
    frame["t"] = frame["t"] * 2.0
    path = tmp_path / "slow.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "column 't'", "row 2", "time step 0.2 s", "resample=True")


@pytest.mark.parametrize(
    "column,value,accepted",
    [
        ("d", 35.0, "|d| <= 20 m"),
        ("phi", 2.0, "|phi| <= 1.571 rad"),
        ("delta", 12.0, "|delta| <= 0.6 rad"),
        ("a_y", 80.0, "|a_y| <= 15"),
        ("sigma", 5000.0, "sigma <= "),
    ],
)
def test_out_of_range(track, good_frame, tmp_path, column, value, accepted) -> None:
    frame = good_frame.copy()
    frame.loc[20, column] = value
    path = tmp_path / f"range_{column}.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, f"column '{column}'", "row 21 (line 22)", accepted)


def test_fractional_lap_id_and_split_lap(track, good_frame, tmp_path) -> None:
    frame = good_frame.copy()
    frame["lap"] = frame["lap"].astype(float)
    frame.loc[3, "lap"] = 0.5
    path = tmp_path / "lapid.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "column 'lap'", "row 4", "not an integer")
    frame = pd.concat([good_frame, good_frame[good_frame.lap == 0]], ignore_index=True)
    path = tmp_path / "split.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "lap 0 appears again", "contiguous")


def test_too_short_lap(track, good_frame, tmp_path) -> None:
    path = tmp_path / "short.csv"
    good_frame.iloc[:5].to_csv(path, index=False)
    _expect(path, track, "lap 0 has 5 samples", "at least 20 samples")


def test_load_demos_rejects_bad_kind(track) -> None:
    with pytest.raises(ValueError, match="accepted: synthetic, file"):
        load_demos("recorded", track)
    with pytest.raises(ValueError, match="needs path="):
        load_demos("file", track)


def test_check_command(tmp_path, capsys) -> None:
    from mpcil.demos.__main__ import main
    from mpcil.demos.synthetic import generate

    # the command checks against Track.paper(), so the laps are driven on it
    laps = generate(Track.paper(), "bicycle", n_laps=2, seed=0, progress=False)
    good = write_demos_file(laps, tmp_path / "laps.csv")
    assert main(["check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "2 laps" in out and "srr" in out and "off_road" in out
    bad = tmp_path / "bad.csv"
    bad.write_text("lap,t\n0,0\n")
    assert main(["check", str(bad)]) == 2
    assert "missing column(s) sigma, d, phi, delta" in capsys.readouterr().err


def test_check_command_rejects_laps_of_another_track(demos, tmp_path, capsys) -> None:
    """The short test track's laps are kinematically inconsistent with Track.paper()'s
    curvature; --no-kinematics reads them anyway."""
    from mpcil.demos.__main__ import main

    path = write_demos_file(demos, tmp_path / "laps.csv")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "column 'yaw_rate'" in err and "on this track" in err
    assert main(["check", str(path), "--no-kinematics"]) == 0


# ---------------------------------------------------------------------- round trip of the Human row
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_human_row_metrics_survive_export_and_import(tmp_path, suffix) -> None:
    """``python -m mpcil.demos export`` then ``demos=file``: every registered metric of the
    Human row equals the synthetic one (the pacejka plant's steering ratio is 15.5, not the
    reader's default 15, so the ratio must travel in the file)."""
    from mpcil import metrics
    from mpcil.core.track import Track
    from mpcil.demos import FileDemos, SyntheticDemos
    from mpcil.demos.__main__ import main
    from mpcil.experiment.pipeline import Row, run_row
    from mpcil.plants import PacejkaPlant
    from mpcil.policies import HumanPolicy

    path = tmp_path / f"laps{suffix}"
    assert main(["export", str(path), "--plant", "pacejka", "--n-laps", "3"]) == 0
    track = Track.paper()
    plant = PacejkaPlant(track)
    synthetic = run_row(
        Row("human", HumanPolicy, plant, SyntheticDemos(n_laps=3), progress=False, track=track)
    )
    imported = run_row(
        Row("human", HumanPolicy, plant, FileDemos(path), progress=False, track=track)
    )
    assert set(synthetic.metrics) == set(imported.metrics)
    assert set(metrics.names()) <= {k.rsplit("_", 1)[0] for k in synthetic.metrics} | set(
        synthetic.metrics
    )
    for name, value in synthetic.metrics.items():
        np.testing.assert_allclose(
            imported.metrics[name], value, rtol=0, atol=1e-9, equal_nan=True, err_msg=name
        )
    assert imported.rollouts[0].steering_ratio == 15.5


def test_files_without_steering_ratio_still_read(demos, track, good_frame, tmp_path) -> None:
    path = tmp_path / "old.csv"
    good_frame.drop(columns=["steering_ratio"]).to_csv(path, index=False, float_format="%.17g")
    assert {lap.steering_ratio for lap in read_demos_file(path, track).laps} == {15.0}
    assert {
        lap.steering_ratio for lap in read_demos_file(path, track, steering_ratio=16.0).laps
    } == {16.0}


def test_steering_ratio_column_is_validated(track, good_frame, tmp_path) -> None:
    frame = good_frame.copy()
    frame.loc[5, "steering_ratio"] = 16.0
    path = tmp_path / "ratio.csv"
    frame.to_csv(path, index=False)
    _expect(path, track, "column 'steering_ratio'", "row 6 (line 7)", "changes within lap 0")
    frame["steering_ratio"] = 1.0
    frame.to_csv(path, index=False)
    _expect(path, track, "steering ratio 1 is not a road car's", "5 <= steering_ratio <= 30")
    frame["steering_ratio"] = 15.0
    frame.to_csv(path, index=False)
    with pytest.raises(DemosFileError, match="differs from the one asked for"):
        read_demos_file(path, track, steering_ratio=17.0)


# ---------------------------------------------------------------------- unreadable files: one line
def _one_line(path, track, *fragments: str) -> None:
    msg = _expect(path, track, *fragments)
    assert "\n" not in msg and "\r" not in msg and len(msg) < 600, msg


def test_directory_fifo_and_unreadable_file(track, tmp_path, monkeypatch) -> None:
    import os
    from pathlib import Path

    folder = tmp_path / "laps.csv"
    folder.mkdir()
    _one_line(folder, track, "is a directory")
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    _one_line(fifo, track, "is a FIFO (named pipe), not a regular file")  # and does not block
    device = tmp_path / "null.csv"
    device.symlink_to("/dev/null")
    _one_line(device, track, "is a device, not a regular file")
    loop = tmp_path / "loop.csv"
    loop.symlink_to(loop)
    _one_line(loop, track, "cannot be accessed (Too many levels of symbolic links)")
    _one_line(tmp_path / ("x" * 300 + ".csv"), track, "cannot be accessed (File name too long)")
    locked = tmp_path / "locked.csv"
    locked.write_text("lap,t,sigma,d,phi,delta\n")

    def denied(self, *args, **kwargs):  # root reads every file: simulate EACCES
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", denied)
    _one_line(locked, track, "cannot be read (Permission denied)", "the current user can read")


@pytest.mark.parametrize(
    "name,content,fragment",
    [
        (
            "latin1.csv",
            "lap,t,sigma,d,phi,delta\n0,0,0,0,0,\xe9\n".encode("latin-1"),
            "cannot be parsed as CSV ('utf-8' codec can't decode",
        ),
        ("random.csv", np.random.default_rng(0).bytes(4000), "cannot be parsed as CSV"),
        (
            "gzip.csv",
            __import__("gzip").compress(b"lap,t,sigma,d,phi,delta\n" * 50, mtime=0),
            "cannot be parsed as CSV",
        ),
        ("controls.csv", b"la\x01p\x0b,\x1bt\r\n1,2\n", "missing column(s)"),
    ],
)
def test_binary_or_undecodable_csv(track, tmp_path, name, content, fragment) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    _one_line(path, track, fragment)


def test_parquet_named_csv_and_truncated_parquet(demos, track, tmp_path) -> None:
    good = write_demos_file(demos, tmp_path / "laps.parquet")
    data = good.read_bytes()
    as_csv = tmp_path / "laps_really_parquet.csv"
    as_csv.write_bytes(data)
    _one_line(as_csv, track, "cannot be parsed as CSV")
    for n, cut in enumerate((len(data) // 2, len(data) - 10, 8)):
        truncated = tmp_path / f"truncated{n}.parquet"
        truncated.write_bytes(data[:cut])
        _one_line(truncated, track, "cannot be parsed as PARQUET")


def test_check_command_prints_one_line_for_unreadable_files(tmp_path, capsys) -> None:
    import os

    from mpcil.demos.__main__ import main

    fifo = tmp_path / "pipe.parquet"
    os.mkfifo(fifo)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(np.random.default_rng(1).bytes(3000))
    for path in (fifo, binary, tmp_path):
        target = path if path != tmp_path else tmp_path / "dir.csv"
        if path == tmp_path:
            target.mkdir()
        assert main(["check", str(target)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: demonstrations file") and err.count("\n") == 1, err


def test_file_replaced_while_a_run_starts_trains_what_was_fingerprinted(
    demos, track, tmp_path, monkeypatch
) -> None:
    """The resume key and the laps come from one read of the file: a file replaced between the
    fingerprint and the load still trains the fingerprinted bytes (before, the new file's laps
    trained under the old file's key, and restoring the old file reused that run)."""
    import hashlib

    import mpcil.demos.file as demos_file
    from mpcil.demos import FileDemos
    from mpcil.tracking import config_hash

    path = write_demos_file(demos, tmp_path / "laps.csv")
    old_bytes = path.read_bytes()
    other = Demonstrations(demos.laps[:1], track, source="test")
    new_bytes = write_demos_file(other, tmp_path / "other.csv").read_bytes()
    reads: list[str] = []
    real = getattr(demos_file, "read_bytes", None)

    def counted(*args, **kwargs):
        reads.append(str(args[0]))
        return real(*args, **kwargs)  # type: ignore[misc]

    monkeypatch.setattr(demos_file, "read_bytes", counted, raising=False)
    source = FileDemos(path)
    config = {"demos": {"_target_": "mpcil.demos.FileDemos", "path": str(path)}}
    key = config_hash(config, source.fingerprint())
    path.write_bytes(new_bytes)  # the file is replaced between the fingerprint and the load
    loaded = source.load(track)
    assert loaded.digest == demos.digest  # the old file's laps, as its key says
    assert len(reads) == 1  # one read per run: the fingerprint's bytes are the ones parsed
    assert loaded.meta["sha256"] == hashlib.sha256(old_bytes).hexdigest()
    assert source.fingerprint() == {"demos_file_sha256": loaded.meta["sha256"]}
    assert key == config_hash(config, {"demos_file_sha256": hashlib.sha256(old_bytes).hexdigest()})
    # the replaced file is a new run's: another key, its own laps
    fresh = FileDemos(path)
    assert config_hash(config, fresh.fingerprint()) != key
    assert fresh.load(track).digest == other.digest


def test_a_dead_channel_is_refused_before_training(tmp_path) -> None:
    """A file with ``delta`` zeroed trained to the end without a word; now the app's config
    check refuses it with one line, and ``demos.allow_constant`` accepts a constant beta."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from mpcil.config.build import build_row
    from mpcil.config.check import ConfigError
    from mpcil.demos import load_demos

    frame = pd.read_csv(
        write_demos_file(load_demos("synthetic", n_laps=1, progress=False), tmp_path / "laps.csv")
    )
    frame["delta"] = 0.0
    frame.to_csv(tmp_path / "dead.csv", index=False, float_format="%.17g")
    frame = pd.read_csv(tmp_path / "laps.csv")
    frame["beta"] = 0.0
    frame.to_csv(tmp_path / "no_beta.csv", index=False, float_format="%.17g")
    conf = Path(__file__).resolve().parent.parent / "conf"

    def row(*overrides: str):
        with initialize_config_dir(str(conf), version_base="1.3"):
            cfg = compose("config", overrides=["demos=file", *overrides])
        return build_row(cfg, base_dir=tmp_path)

    with pytest.raises(ConfigError) as info:
        row("demos.path=dead.csv")
    msg = str(info.value)
    assert "\n" not in msg and "dead.csv" in msg and "column 'delta'" in msg, msg
    assert "dead channel" in msg and "demos.allow_constant=[delta]" in msg, msg
    with pytest.raises(ConfigError, match="column 'beta'"):
        row("demos.path=no_beta.csv")
    assert row("demos.path=no_beta.csv", "demos.allow_constant=[beta]").demos.allow_constant == (
        "beta",
    )


def test_the_default_allow_constant_leaves_resume_keys_unchanged() -> None:
    """``demos.allow_constant`` is new: at its default (empty) a finished run recorded before
    it keeps its resume key; a non-empty value is another config."""
    from mpcil.tracking import config_hash

    before = {"demos": {"_target_": "mpcil.demos.FileDemos", "path": "/x/laps.csv"}, "seed": 0}
    default = {"demos": {**before["demos"], "allow_constant": []}, "seed": 0}
    beta = {"demos": {**before["demos"], "allow_constant": ["beta"]}, "seed": 0}
    extra = {"demos_file_sha256": "0" * 64}
    assert config_hash(default, extra) == config_hash(before, extra)
    assert config_hash(beta, extra) != config_hash(before, extra)
