"""``python -m mpcil.bench --plants`` runs and reports every plant and batch (no timing asserted)."""

from __future__ import annotations

import json

import pytest

from mpcil.bench import cli as bench
from mpcil.bench import plants as bench_plants


def test_plants_bench_reports_each_plant_and_batch(tmp_path, capsys):
    out = tmp_path / "plants.json"
    argv = [
        "--plants",
        "--quick",
        "--batches",
        "1,2",
        "--repeats",
        "1",
        "--steps",
        "1",
        "--json",
        str(out),
    ]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bench_plants, "PLANT_CASES", ("bicycle",))
        assert bench.main(argv) == 0
    table = capsys.readouterr().out
    assert "| bicycle |" in table and "B=2 / B=1" in table
    report = json.loads(out.read_text())
    (row,) = report["rows"]
    assert row["plant"] == "bicycle" and set(row["us_per_step"]) == {"1", "2"}
    assert row["ratio_to_batch_1"]["1"] == 1.0
    assert report["human_lap_cpu_seconds"] == {}  # --quick: no human laps


def test_human_lap_timing_covers_the_package_stepped_plant_once():
    pytest.importorskip("vehiclemodels")
    t = bench_plants.human_laps(("bicycle", "commonroad/package"), laps=(1,), repeats=1)
    assert set(t) == {"bicycle", "commonroad/package"} and t["bicycle"][1] > 0.0


def test_plants_bench_rejects_bad_batches(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--plants", "--batches", "0"])
    assert "batch sizes must be positive integers" in capsys.readouterr().err


def test_plants_bench_adds_a_row_per_plant_thread_count(tmp_path, capsys):
    pytest.importorskip("vehiclemodels")
    out = tmp_path / "plants.json"
    argv = ["--plants", "--quick", "--batches", "1,2", "--repeats", "1", "--steps", "1"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bench_plants, "PLANT_CASES", ("commonroad",))
        assert bench.main([*argv, "--plant-threads", "1,3", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "| commonroad | 2 |" in table and "| commonroad threads=3 | 3 |" in table
    rows = json.loads(out.read_text())["rows"]
    assert [(r["plant"], r["threads"]) for r in rows] == [
        ("commonroad", 2),
        ("commonroad threads=1", 1),
        ("commonroad threads=3", 3),
    ]
    assert all(r["wall_ratio_to_batch_1"]["1"] == 1.0 for r in rows)


@pytest.mark.parametrize("bad", ["0", "two", "1,-2"])
def test_plants_bench_rejects_bad_plant_threads(capsys, bad):
    with pytest.raises(SystemExit):
        bench.main(["--plants", "--plant-threads", bad])
    err = capsys.readouterr().err
    assert "--plant-threads must be a comma list of integers >= 1" in err
