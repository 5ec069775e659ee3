"""Q2-Q4 (do the findings generalise?) on synthetic run records with known answers: a ranking
that the held-out road keeps holds, a reversed one fails, too few runs are undetermined with
their count; each driver family's verdicts, agreeing or not; DAgger against the label-matched
BC row; and every question without its runs is "no runs", the F-report intact
(docs/findings.md, "Do the findings generalise?")."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats as sps
from test_findings_rules import STATS, _rec, table

from mpcil.findings import build_report, format_report
from mpcil.report.findings_questions import NO_RUNS, kendall_tau_b, rank_agreement
from mpcil.report.findings_rules import FAILS, HOLDS, ROW, UNDETERMINED
from mpcil.report.table_rows import DRIVER_PARAM
from mpcil.table import RunRecord

ROWS = [ROW[k] for k in ("1", "2", "4", "7", "9")]
CL_OF = {r: 0.2 + 0.25 * i for i, r in enumerate(ROWS)}  # the training road's order


def _runs(heldout, n=6, driver=None, extra=None, start=0):
    """``n`` runs of each row of ROWS, CL on the training road from CL_OF (plus a little
    per-run noise) and ``heldout(row, i)`` on the held-out road; W1 the mirror image of CL."""
    out = []
    noise = np.random.default_rng(3).normal(0.0, 0.02, (len(ROWS), n))
    for j, row in enumerate(ROWS):
        for i in range(n):
            cl, held = CL_OF[row] + noise[j, i], heldout(row, i)
            metrics = {
                "cl_likelihood": cl,
                "heldout/cl_likelihood": held,
                "cl_w1": 1.0 - cl,
                "heldout/cl_w1": 1.0 - held,
                **(extra or {}).get(row, {}),
            }
            rec = _rec(row, str(i), metrics, start=start)
            rec.params.update({"track": "paper", "eval_track": "generated", "eval_track_seed": "1"})
            if driver is not None:
                rec.params[DRIVER_PARAM] = driver
            out.append(RunRecord(f"{rec.run_id}-{driver}", row, rec.params, metrics, start))
    return out


def _q(report, key, condition=0):
    return next(q for q in report.conditions[condition].questions if q.key == key)


def test_kendall_tau_b_is_scipys_with_ties_and_in_batches():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 4, (40, 7)).astype(float)  # many ties
    y = rng.integers(0, 4, (40, 7)).astype(float)
    want = [sps.kendalltau(a, b).statistic for a, b in zip(x, y)]
    assert np.allclose(kendall_tau_b(x, y), want, equal_nan=True)
    assert kendall_tau_b(np.arange(5.0), np.arange(5.0)[::-1]) == -1.0
    assert np.isnan(kendall_tau_b(np.ones(4), np.arange(4.0)))  # every x tied: undefined


def test_q2_holds_when_the_heldout_road_keeps_the_ranking_and_fails_when_it_reverses_it():
    kept = build_report(_runs(lambda r, i: 0.8 * CL_OF[r] + 0.01 * i), stats=STATS)
    q2 = _q(kept, "Q2")
    assert q2.verdict == HOLDS and [r.verdict for r in q2.ranks] == [HOLDS, HOLDS]
    cl, w1 = q2.ranks
    assert cl.clause == "kendall_tau(cl_likelihood, heldout/cl_likelihood) > 0"
    assert w1.clause == "kendall_tau(cl_w1, heldout/cl_w1) > 0"  # the second column
    assert cl.evidence.effect == 1.0 and cl.evidence.low > 0 and cl.evidence.n == 30
    assert (cl.concordant, cl.discordant) == (10, 0) and [t.row for t in cl.rows] == ROWS
    assert q2.road == "track=paper, eval_track=generated, eval_track_seed=1"
    assert all(q.verdict == NO_RUNS for q in kept.conditions[0].questions if q.key != "Q2")
    reversed_ = build_report(_runs(lambda r, i: 1.5 - CL_OF[r] + 0.01 * i), stats=STATS)
    q2 = _q(reversed_, "Q2")
    assert q2.verdict == FAILS and q2.ranks[0].evidence.effect == -1.0
    assert q2.ranks[0].evidence.high <= 0 and "on the other side of 0" in q2.why
    # the same runs give the same interval (the bootstrap is seeded)
    again = _q(build_report(_runs(lambda r, i: 1.5 - CL_OF[r] + 0.01 * i), stats=STATS), "Q2")
    assert again.ranks[0].evidence == q2.ranks[0].evidence


def test_q2_is_undetermined_with_too_few_runs_or_rows_and_with_an_unrelated_ranking():
    few = _q(build_report(_runs(lambda r, i: CL_OF[r], n=5), stats=STATS), "Q2")
    assert few.verdict == UNDETERMINED and "row1_nn_bc: 5 run(s)" in few.why
    assert "at least 6 needed per row" in few.why and few.ranks[0].evidence.low is None
    two = {r: [(1.0 + i, 2.0 + i)] * 6 for i, r in enumerate(ROWS[:2])}
    res = rank_agreement(two, "cl_likelihood", "heldout/cl_likelihood", STATS)
    assert res.verdict == UNDETERMINED and res.why == "2 row(s), at least 3 needed for a ranking"
    rng = np.random.default_rng(5)
    shuffled = {
        r: [(CL_OF[r] + rng.normal(0, 0.3), rng.normal(0, 1.0)) for _ in range(6)] for r in ROWS
    }
    res = rank_agreement(shuffled, "cl_likelihood", "heldout/cl_likelihood", STATS)
    assert res.verdict == UNDETERMINED and res.evidence.low <= 0 < res.evidence.high
    assert rank_agreement({}, "cl_likelihood", "h", STATS).verdict == NO_RUNS


def test_q3_compares_each_verdict_under_each_driver_family():
    def records(obs, driver, start=0):
        out = []
        for row, runs in obs.values.items():
            for (s, d), metrics in runs.items():
                rec = _rec(row, s, metrics, start=start, demos=d)
                rec.params[DRIVER_PARAM] = driver
                out.append(RunRecord(f"{rec.run_id}-{driver}", row, rec.params, metrics, start))
        return out

    donges = [r for r in records(table(), "donges")]
    for r in donges:  # runs made before the param existed are the default family
        del r.params[DRIVER_PARAM]
    same = build_report(donges + records(table(), "second", 5), stats=STATS)
    q3 = _q(same, "Q3")
    assert q3.verdict == HOLDS and q3.families == [("donges", 66), ("second", 66)]
    assert all(a.verdict == HOLDS for a in q3.agreements)
    assert (
        "the findings read demos.driver=donges; demos.driver=second (66 runs)" in same.messages[0]
    )
    assert [r.verdict for r in same.conditions[0].results] == [HOLDS] * 8  # donges alone
    # under the second family NN + BC never leaves the road: F1 fails there, holds here
    other = records(table({("1", "off_road"): [0] * 6}), "second", 5)
    report = build_report(donges + other, stats=STATS)
    q3 = _q(report, "Q3")
    f1 = q3.agreements[0]
    data = json.loads(format_report(report, "json"))["conditions"][0]["questions"][1]
    off = data["agreements"][0]["clauses"][0]  # off_road[row1_nn_bc] > 0
    assert data["verdict"] == FAILS and data["agreements"][0]["verdicts"]["second"] == FAILS
    assert off["by_driver"]["donges"]["effect"] == 600 and off["by_driver"]["second"]["effect"] == 0
    assert q3.verdict == FAILS and f1.finding.key == "F1" and f1.verdict == FAILS
    assert {f: r.verdict for f, r in f1.results.items()} == {"donges": HOLDS, "second": FAILS}
    assert f1.why == "holds under demos.driver=donges, fails under demos.driver=second"
    assert [a.verdict for a in q3.agreements[1:]] == [HOLDS] * 7
    # five runs of the second family: its verdicts, and so the agreement, are undetermined
    fewer = [r for r in records(table(), "second", 5) if r.params["seed"] != "5"]
    q3 = _q(build_report(donges + fewer, stats=STATS), "Q3")
    assert q3.verdict == UNDETERMINED and "undetermined under demos.driver=second" in q3.why
    alone = _q(build_report(donges, stats=STATS), "Q3")
    assert alone.verdict == NO_RUNS and "only demos.driver=donges runs" in alone.why


def test_q4_reads_dagger_against_bc_at_equal_labels():
    rows = {ROW["9"]: 1.5, ROW["11"]: 1.1}

    def runs(cl9, n=6):
        out = []
        for i in range(n):
            for row, cl in ((ROW["9"], cl9), (ROW["11"], rows[ROW["11"]])):
                out.append(_rec(row, str(i), {"cl_likelihood": cl + 0.01 * i, "cl_w1": 2.0 - cl}))
        return out

    q4 = _q(build_report(runs(1.5), stats=STATS), "Q4")
    assert q4.verdict == HOLDS and q4.finding is not None and q4.score is not None
    clause = q4.finding.clauses[0]
    assert clause.clause == "cl_likelihood[row9_nn_dagger] > cl_likelihood[row11_nn_bc_labels]"
    assert clause.evidence.n == 6 and clause.evidence.effect == pytest.approx(0.4)
    assert q4.score.verdict == HOLDS  # W1 lower for row 9
    assert _q(build_report(runs(0.9), stats=STATS), "Q4").verdict == FAILS
    few = _q(build_report(runs(1.5, n=5), stats=STATS), "Q4")
    assert few.verdict == UNDETERMINED and "5 run(s), at least 6 needed" in few.why
    no11 = [r for r in runs(1.5) if r.row == ROW["9"]]
    q4 = _q(build_report(no11, stats=STATS), "Q4")
    assert q4.verdict == NO_RUNS and "no FINISHED runs of row11_nn_bc_labels" in q4.why


def test_questions_print_in_every_format_and_absent_ones_leave_the_findings_intact():
    recs = _runs(lambda r, i: 0.8 * CL_OF[r] + 0.01 * i)
    recs += [_rec(ROW["11"], str(i), {"cl_likelihood": 0.5}) for i in range(6)]
    report = build_report(recs, stats=STATS)
    text = format_report(report, "text")
    assert "Q2 [holds] The rows' CL ranking on the held-out road matches the training road" in text
    assert "  - kendall_tau(cl_likelihood, heldout/cl_likelihood) > 0: holds (0.95 interval" in text
    assert "tau 1 [" in text and "n=30 runs in 5 rows, 10 concordant / 0 discordant" in text
    assert (
        "row1_nn_bc 0.196 -> 0.185 (6), row2_mpc_bc 0.45 -> 0.385 (6)" in text
    )  # the rows' means, training -> held-out
    assert "Q3 [no runs] Each verdict is the same" in text and "Q4 [holds] DAgger beats BC" in text
    assert "F1 [undetermined]" in text  # the findings are reported as before
    md = format_report(report, "markdown")
    assert (
        "### Q2: The rows' CL ranking on the held-out road matches the training road — **holds**"
        in md
    )
    assert "| `kendall_tau(cl_likelihood, heldout/cl_likelihood) > 0` | holds | 1 | [" in md
    assert "### Q3: Each verdict is the same under the second driver family — **no runs**" in md
    data = json.loads(format_report(report, "json"))
    qs = {q["key"]: q for q in data["conditions"][0]["questions"]}
    assert [qs[k]["verdict"] for k in ("Q2", "Q3", "Q4")] == [HOLDS, NO_RUNS, HOLDS]
    rank = qs["Q2"]["ranks"][0]
    assert rank["effect"] == 1.0 and rank["n"] == 30 and rank["low"] > 0 and len(rank["rows"]) == 5
    assert qs["Q4"]["finding"]["clauses"][0]["n"] == 6
    # a store without held-out runs, row 11 or a second family: three "no runs", no error
    bare = build_report(
        [_rec(ROW["1"], str(i), {"cl_likelihood": 0.1}) for i in range(6)], stats=STATS
    )
    assert [q.verdict for q in bare.conditions[0].questions] == [NO_RUNS] * 3
    assert (
        "no run has heldout/ metrics; make them: python -m mpcil.run -m experiment=generalisation"
        in format_report(bare, "text")
    )
    base = [
        RunRecord(r.run_id, r.row, {**r.params, "condition": "baseline"}, r.metrics, 0)
        for r in recs
    ]
    later = [
        RunRecord(r.run_id + "-x", r.row, {**r.params, "condition": "x"}, r.metrics, 9)
        for r in recs
    ]
    matrix = format_report(build_report(base + later, by_condition=True, stats=STATS), "markdown")
    q2 = next(ln for ln in matrix.splitlines() if ln.startswith("| Q2 "))
    assert q2.count("holds") == 2 and "| Q3 Each verdict" in matrix


def test_the_generalisation_study_has_every_row_at_six_runs_and_a_heldout_road():
    from mpcil.config.preflight import compose_job, job_overrides

    jobs = job_overrides(["experiment=generalisation"], multirun=True)
    swept = compose_job(["experiment=generalisation"]).hydra.sweeper.params
    families = str(swept["demos.driver"]).split(",")
    assert families == ["donges", "two_point"] and len(jobs) == 72 * 2
    rows = [o.split("=", 1)[1] for j in jobs for o in j if o.startswith("+experiment@_global_=")]
    assert {r: rows.count(r) for r in set(rows)} == {r: 6 * 2 for r in [*ROW.values()]}
    cells = {tuple(o for o in j if o.startswith(("seed=", "demos.seed="))) for j in jobs}
    assert len(cells) == 6  # 2 training seeds x 3 demonstration seeds, crossed
    cfg, generated = compose_job(jobs[0]), compose_job(["track@eval_track=generated"])
    assert cfg.eval_track == generated.eval_track and cfg.eval_track.seed == 1  # held-out road
    assert cfg.track == generated.track  # trained on the paper road


def test_q2_and_q4_have_plots_where_their_runs_are(tmp_path):
    from mpcil.report.findings_plot import write_forest_plots

    recs = _runs(lambda r, i: 1.5 - CL_OF[r] + 0.01 * i)
    recs += [_rec(ROW["11"], str(i), {"cl_likelihood": 0.5, "cl_w1": 0.9}) for i in range(6)]
    report = build_report(recs, stats=STATS, findings=())  # the questions' plots alone
    names = [p.name for p in write_forest_plots(report, tmp_path)]
    assert names == ["forest_Q4.png", "rank_Q2.png"]
    assert (tmp_path / "rank_Q2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bare = [_rec(ROW["1"], str(i), {"cl_likelihood": 0.1}) for i in range(6)]
    assert write_forest_plots(build_report(bare, stats=STATS, findings=()), tmp_path / "b") == []
