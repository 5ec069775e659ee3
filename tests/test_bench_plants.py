"""``python -m mpcil.bench --plants`` runs and reports every plant and batch (no timing asserted)."""

from __future__ import annotations

import json

import pytest

from mpcil import bench, bench_plants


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
