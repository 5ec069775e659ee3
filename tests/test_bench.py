"""``python -m mpcil.bench`` runs, reports every configuration and checks the gradients (the
timings themselves are never asserted: that is the benchmark's job, not a test's)."""

from __future__ import annotations

import json

from mpcil.bench import cli as bench
from mpcil.policies import mlp_c


def test_bench_reports_each_backend_batch_and_a_small_gradient_error(tmp_path, capsys) -> None:
    out = tmp_path / "bench.json"
    rc = bench.main(
        [
            "--backends",
            "qp,qp-torch",
            "--batches",
            "1,3",
            "--configs",
            "delta_rate/setpoint/9.72",
            "--repeats",
            "1",
            "--threads",
            "1",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads(out.read_text())
    rows = report["results"]
    assert {(r["backend"], r["batch"]) for r in rows} == {
        (b, n) for b in ("qp", "qp-torch") for n in (1, 3)
    }
    for r in rows:
        assert r["horizon"] == 7 and r["failures"] == 0 and r["u0_finite"]
        assert r["grad_rel_err"] < 1e-6  # against central differences
        assert min(r["fwd_nograd_us"], r["fwd_us"], r["fwd_bwd_us"]) > 0
    table = capsys.readouterr().out
    assert "| delta_rate | setpoint | 9.72 (7) | qp | 3 |" in table


def test_rollout_bench_reports_each_policy_and_batch_split_into_solve_and_the_rest(
    tmp_path, capsys
):
    out = tmp_path / "rollout.json"
    rc = bench.main(
        [
            "--rollout",
            "--batches",
            "1,2",
            "--steps",
            "3",
            "--repeats",
            "1",
            "--cases",
            "nn/delta/30,nnmpc/delta_rate/9.72",
            "--plant-threads",
            "1,2",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    rows = json.loads(out.read_text())["results"]
    compiled = mlp_c.available()
    assert sorted((r["policy"], r["action"], r["batch"], r["plant_threads"]) for r in rows) == [
        (p, a, b, t)
        for p, a in (("nn", "delta"), ("nnmpc", "delta_rate"))
        for b in (1, 2)
        for t in (1, 2)
    ]
    for r in rows:
        assert r["steps"] == 3 and r["failures"] == 0
        # the compiled step on every CPU with a C compiler, whatever the BLAS rounds
        if compiled:
            assert r["path"] == "C features, C network"
        else:
            assert r["path"] == (
                "torch" if r["policy"] == "nn" else "numpy features, torch network"
            )
        assert r["fwd_us"] > 0 and r["fwd_bwd_us"] > 0
        # the split adds up: solve + other = the step (per repeat, medians over 1 repeat)
        assert abs(r["fwd_bwd_solve_us"] + r["fwd_bwd_other_us"] - r["fwd_bwd_us"]) < 1e-6
        if r["policy"] == "nn":  # no MPC: nothing is solve time
            assert r["fwd_solve_us"] == 0 and r["fwd_bwd_solve_us"] == 0
        else:
            assert 0 < r["fwd_bwd_solve_us"] < r["fwd_bwd_us"] and r["horizon"] == 7
    table = capsys.readouterr().out
    assert "| nnmpc | delta_rate | 9.72 (7) | 5, 6, 8 | 2 | 2 |" in table


def test_rollout_bench_rejects_bad_plant_threads():
    import pytest

    with pytest.raises(SystemExit):
        bench.main(["--rollout", "--plant-threads", "0"])


def test_rollout_bench_rejects_an_unknown_case():
    import pytest

    with pytest.raises(SystemExit):
        bench.main(["--rollout", "--cases", "nn/delta_rate/30"])
