"""``python -m mpcil.bench`` runs, reports every configuration and checks the gradients (the
timings themselves are never asserted: that is the benchmark's job, not a test's)."""

from __future__ import annotations

import json

from mpcil import bench


def test_bench_reports_each_backend_batch_and_a_small_gradient_error(tmp_path, capsys) -> None:
    out = tmp_path / "bench.json"
    rc = bench.main(["--backends", "qp,qp-torch", "--batches", "1,3", "--configs",
                     "delta_rate/setpoint/9.72", "--repeats", "1", "--threads", "1",
                     "--json", str(out)])
    assert rc == 0
    report = json.loads(out.read_text())
    rows = report["results"]
    assert {(r["backend"], r["batch"]) for r in rows} == {(b, n) for b in ("qp", "qp-torch")
                                                           for n in (1, 3)}
    for r in rows:
        assert r["horizon"] == 7 and r["failures"] == 0 and r["u0_finite"]
        assert r["grad_rel_err"] < 1e-6  # against central differences
        assert min(r["fwd_nograd_us"], r["fwd_us"], r["fwd_bwd_us"]) > 0
    table = capsys.readouterr().out
    assert "| delta_rate | setpoint | 9.72 (7) | qp | 3 |" in table
