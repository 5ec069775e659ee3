"""The findings' predicates on synthetic run records with known verdicts.

Every finding is shown to hold, to fail and to be undetermined (a missing row, too few runs,
an interval containing its threshold), from per-run values written here by hand; six runs,
the fewest a clause needs at the default level (tests/test_findings_stats.py tests the
statistics themselves).
"""

from __future__ import annotations

import json

import pytest

from mpcil.findings import build_report, format_report, observations
from mpcil.report.findings_rules import (
    FAILS,
    FINDINGS,
    HOLDS,
    ROW,
    UNDETERMINED,
    Observations,
    by_key,
    combine,
    evaluate,
    evaluate_clause,
    gt,
    lt,
    m,
)
from mpcil.report.findings_stats import StatsConfig
from mpcil.table import RunRecord

SEEDS = ("0", "1", "2", "3", "4", "5")

# A table in which every finding holds, in every seed (seed i adds 0.01 i to CL).
GOOD: dict[str, dict[str, float]] = {
    "1": {
        "off_road": 600,
        "cl_likelihood": 0.05,
        "ol_error_mean": 0.003,
        "srr": 2.0,
        "lateral_jerk_mean": 0.05,
    },
    "2": {
        "off_road": 0,
        "cl_likelihood": 0.9,
        "ol_error_mean": 0.05,
        "learned/d_bar": -0.5,
        "lateral_deviation_mean": -0.53,
        "srr": 7.0,
        "lateral_jerk_mean": 0.07,
    },
    "3": {"off_road": 800, "cl_likelihood": 0.02, "lateral_jerk_mean": 1.3, "srr": 14.6},
    "4": {"off_road": 0, "cl_likelihood": 1.2, "lateral_jerk_mean": 0.14, "srr": 18.0},
    "5": {"off_road": 2, "cl_likelihood": 0.5, "lateral_jerk_mean": 0.1, "srr": 17.5},
    "6": {"off_road": 678, "cl_likelihood": 0.02, "lateral_jerk_mean": 0.08, "srr": 5.8},
    "7": {"off_road": 0, "cl_likelihood": 0.8, "lateral_jerk_mean": 0.11, "srr": 67.5},
    "8": {"off_road": 0, "cl_likelihood": 0.93, "lateral_jerk_mean": 0.07, "srr": 23.3},
    "9": {"off_road": 0, "cl_likelihood": 0.9, "lateral_jerk_mean": 0.1, "srr": 30.0},
    "10": {"off_road": 300, "cl_likelihood": 0.1, "lateral_jerk_mean": 0.3, "srr": 40.0},
    "human": {"off_road": 0, "cl_likelihood": 1.22, "srr": 19.5, "lateral_jerk_mean": 0.09},
}


def table(overrides: dict[tuple[str, str], list[float]] | None = None, seeds=SEEDS):
    """Observations of GOOD over ``seeds``; ``overrides[(row, metric)]`` = per-seed values."""
    values: dict = {}
    for key, metrics in GOOD.items():
        row = ROW[key]
        for i, s in enumerate(seeds):
            run = {k: (v + 0.01 * i if k == "cl_likelihood" else v) for k, v in metrics.items()}
            for (r, metric), per_seed in (overrides or {}).items():
                if r == key:
                    if per_seed[i] is None:
                        run.pop(metric, None)
                    else:
                        run[metric] = per_seed[i]
            values.setdefault(row, {})[(s, "0")] = run
    return Observations(values)


STATS = StatsConfig(resamples=999)


def verdict(key: str, obs: Observations) -> str:
    return evaluate(by_key()[key], obs, STATS).verdict


ALL = [f.key for f in FINDINGS]

# One per-run change per finding that puts a clause's interval on the wrong side, and one that
# makes it contain the threshold (true in some runs, false in others, a mean near it).
FAIL = {
    "F1": {("1", "off_road"): [0, 0, 0, 0, 0, 0]},
    "F2": {("2", "learned/d_bar"): [0.3, 0.2, 0.1, 0.25, 0.15, 0.2]},
    "F3": {("4", "lateral_jerk_mean"): [2.0, 2.0, 2.1, 1.9, 2.0, 2.2]},
    "F4": {("5", "cl_likelihood"): [1.4, 1.3, 1.5, 1.35, 1.45, 1.4]},
    "F5": {("7", "off_road"): [5, 1, 9, 4, 6, 3]},
    "F6": {("10", "cl_likelihood"): [1.0, 1.1, 1.2, 1.05, 1.15, 1.1]},
    "F7": {("8", "srr"): [80.0, 90.0, 77.0, 85.0, 88.0, 79.0]},
    "Q1": {("9", "off_road"): [10, 20, 30, 15, 25, 20]},
}
STRADDLE = {
    "F1": {("1", "off_road"): [0, 0, 0, 0, 0, 684]},
    "F2": {("2", "off_road"): [0, 0, 0, 0, 0, 3]},
    "F3": {("4", "cl_likelihood"): [1.2, 0.01, 1.2, 0.01, 0.02, 0.05]},
    "F4": {("6", "off_road"): [0, 0, 0, 0, 0, 678]},
    "F5": {("8", "cl_likelihood"): [1.5, 0.3, 1.5, 0.3, 0.35, 0.5]},
    "F6": {("10", "off_road"): [300, 0, 0, 0, 0, 0]},
    "F7": {("8", "lateral_jerk_mean"): [0.07, 0.5, 0.07, 0.09, 0.2, 0.05]},
    "Q1": {("9", "cl_likelihood"): [0.9, 0.01, 0.9, 0.01, 0.02, 0.05]},
}
NEEDS = {"F1": "1", "F2": "2", "F3": "3", "F4": "6", "F5": "7", "F6": "10", "F7": "8", "Q1": "9"}


@pytest.mark.parametrize("key", ALL)
def test_each_finding_holds_on_a_table_where_it_does(key):
    assert verdict(key, table()) == HOLDS


@pytest.mark.parametrize("key", ALL)
def test_each_finding_fails_when_a_clause_is_false_in_every_seed(key):
    assert set(FAIL) == set(ALL) and verdict(key, table(FAIL[key])) == FAILS
    others = [k for k in ALL if k != key and verdict(k, table(FAIL[key])) == FAILS]
    assert not others or key in ("F4", "F5", "F6"), others  # shared rows may fail together


@pytest.mark.parametrize("key", ALL)
def test_each_finding_is_undetermined_when_an_interval_contains_the_threshold(key):
    res = evaluate(by_key()[key], table(STRADDLE[key]), STATS)
    assert res.verdict == UNDETERMINED
    assert "contains 0" in res.why or "not only 0" in res.why, res.why


@pytest.mark.parametrize("key", ALL)
def test_each_finding_is_undetermined_without_its_row_or_with_too_few_runs(key):
    obs = table()
    del obs.values[ROW[NEEDS[key]]]
    res = evaluate(by_key()[key], obs, STATS)
    assert res.verdict == UNDETERMINED and f"no FINISHED runs of {ROW[NEEDS[key]]}" in res.why
    five = evaluate(by_key()[key], table(seeds=SEEDS[:5]), STATS)  # all true, but 5 < 6 runs
    assert five.verdict == UNDETERMINED and "5 run(s), at least 6 needed" in five.why


def test_a_false_clause_beats_an_undetermined_one_and_mean_alone_never_decides():
    assert combine([HOLDS, UNDETERMINED, FAILS]) == FAILS
    assert combine([HOLDS, UNDETERMINED]) == UNDETERMINED and combine([HOLDS, HOLDS]) == HOLDS
    # mean CL of row 5 (0.50) is below row 4's (0.63) but runs 1 and 4 have it above, and the
    # interval of the mean difference contains 0: undetermined
    row4 = [1.0, 0.3, 0.55, 0.9, 0.2, 0.85]
    obs = table({("4", "cl_likelihood"): row4, ("5", "cl_likelihood"): [0.5] * 6})
    res = evaluate_clause(lt(m("5", "cl_likelihood"), m("4", "cl_likelihood")), obs, STATS)
    assert res.verdict == UNDETERMINED and res.true == [True, False, True, True, False, True]
    assert res.left == [0.5] * 6 and res.right == row4
    e = res.evidence
    assert e.low < 0 < e.high and e.effect == pytest.approx(0.5 - sum(row4) / 6)
    assert (e.k, e.n_sign) == (4, 6)


def test_seeds_pair_runs_and_the_human_row_matches_on_the_demos_seed_only():
    obs = Observations(
        {
            "a": {("0", "0"): {"x": 1.0}, ("1", "0"): {"x": 1.0}, ("0", "1"): {"x": 5.0}},
            "human": {("0", "0"): {"x": 2.0}, ("0", "1"): {"x": 4.0}},
        }
    )
    res = evaluate_clause(lt(m("a", "x"), m("human", "x")), obs, STATS)
    assert res.seeds == [("0", "0"), ("0", "1"), ("1", "0")]
    assert res.right == [2.0, 4.0, 2.0] and res.true == [True, False, True]
    # unpaired seeds are left out: b has seed 2 only, a has 0 and 1 -> nothing to compare
    obs.values["b"] = {("2", "0"): {"x": 0.0}}
    res = evaluate_clause(gt(m("a", "x"), m("b", "x")), obs, STATS)
    assert res.verdict == UNDETERMINED and res.seeds == [] and "no run" in res.why


def test_a_missing_or_nan_metric_is_skipped_not_counted():
    obs = table({("2", "learned/d_bar"): [None, float("nan"), -0.5, -0.4, -0.6, -0.5]})
    res = evaluate(by_key()["F2"], obs, STATS)
    clause = res.clauses[1]
    assert clause.seeds == [(s, "0") for s in "2345"] and "2 run(s) lack a value" in clause.why
    assert clause.evidence.n == 4 and res.verdict == UNDETERMINED


def _rec(row, seed, metrics, condition=None, start=0, status_plant="pacejka", demos="0"):
    params = {
        "seed": seed,
        "demos_seed": demos,
        "budget": "paper",
        "plant": status_plant,
        "backend": "qp" if row not in ("row1_nn_bc", "row7_nn_bc_sc", "human") else "none",
        "policy": "human" if row == "human" else "x",
    }
    if condition is not None:
        params["condition"] = condition
    return RunRecord(f"{row}-{seed}-{condition}-{start}", row, params, metrics, start)


def records_of(obs: Observations, condition=None, rows=None, start=0):
    out = []
    for row, runs in obs.values.items():
        if rows is not None and row not in rows:
            continue
        for (s, d), metrics in runs.items():
            out.append(_rec(row, s, metrics, condition, start, demos=d))
    return out


def test_a_condition_reads_the_rows_it_does_not_run_from_the_baseline():
    base = records_of(table(), "baseline")
    sc_rows = {ROW["7"], ROW["8"], ROW["10"]}
    raw = records_of(table({("8", "cl_likelihood"): [0.1] * 6}), "sc_raw", sc_rows, 10)
    attempted = {"baseline": {r.row for r in base}, "sc_raw": set(sc_rows)}
    report = build_report(base + raw, attempted, by_condition=True, stats=STATS)
    assert [c.condition for c in report.conditions] == ["baseline", "sc_raw"]
    baseline, sc_raw = report.conditions
    assert all(r.verdict == HOLDS for r in baseline.results)
    assert ROW["1"] in sc_raw.inherited and ROW["8"] not in sc_raw.inherited
    got = {r.finding.key: r.verdict for r in sc_raw.results}
    assert got["F5"] == FAILS and got["F1"] == HOLDS  # row 8's CL < row 5's in every seed
    # a row the condition tried but did not finish is missing, not inherited
    attempted["sc_raw"].add(ROW["5"])
    report = build_report(base + raw, attempted, by_condition=True, stats=STATS)
    sc_raw = report.conditions[1]
    assert ROW["5"] not in sc_raw.inherited
    f5 = next(r for r in sc_raw.results if r.finding.key == "F5")
    assert f5.verdict == UNDETERMINED  # row 8 vs row 5 can no longer be read
    assert "no FINISHED run of row5_nnmpc_sl_rate_d9_72 under condition=sc_raw" in f5.why
    f4 = next(r for r in sc_raw.results if r.finding.key == "F4")
    assert f4.verdict == UNDETERMINED and "under condition=sc_raw" in f4.why
    # one condition by name (--where condition=sc_raw) still reads the baseline's rows
    only = build_report(base + raw, attempted, stats=STATS, condition="sc_raw")
    assert [c.condition for c in only.conditions] == ["sc_raw"]
    assert ROW["1"] in only.conditions[0].inherited
    with pytest.raises(ValueError, match="condition=nope: no FINISHED runs; conditions with"):
        build_report(base + raw, attempted, stats=STATS, condition="nope")
    # without --by: the baseline only, the other condition named on stderr
    single = build_report(base + raw, attempted, stats=STATS)
    assert [c.condition for c in single.conditions] == ["baseline"]
    assert "sc_raw" in single.messages[0]


def test_newest_run_per_row_and_seed_counts_and_runs_without_a_condition_are_baseline():
    old = records_of(table({("1", "off_road"): [0] * 6}), None, start=0)
    new = records_of(table(), None, start=5)
    obs = observations(old + new)
    assert obs.get(ROW["1"], "off_road", ("1", "0")) == 600
    report = build_report(old + new, stats=STATS)
    assert report.conditions[0].condition == "baseline"
    assert all(r.verdict == HOLDS for r in report.conditions[0].results)
    assert "66 older run(s) of the same row and seeds left out" in report.conditions[0].notes[0]


def test_reports_name_claim_numbers_and_verdict_in_every_format():
    report = build_report(records_of(table()), stats=STATS)
    text = format_report(report, "text")
    for f in FINDINGS:
        assert f"{f.key} [holds] {f.title}" in text and f.claim in text
    assert "off_road[row1_nn_bc] > 0: holds (0.95 interval [600, 600] above 0)" in text
    assert "effect 600 [600, 600] (none (no spread)), n=6, sign test 6/6 p=0.016" in text
    assert "600 (0/0)" in text  # the numbers used, per run
    assert "design: training seeds {0, 1, 2, 3, 4, 5} x demonstration seeds {0}" in text
    md = format_report(report, "markdown")
    assert "### F4: " in md and "| `cl_likelihood[row5_nnmpc_sl_rate_d9_72] < " in md
    assert "| effect | interval | n | sign test (k/n, p) |" in md
    data = json.loads(format_report(report, "json"))
    f1 = data["conditions"][0]["findings"][0]
    assert f1["verdict"] == HOLDS and f1["clauses"][0]["left"] == [600] * 6
    c = f1["clauses"][1]  # CL[1] < CL[2]: 0.05 against 0.9 in every run
    assert c["effect"] == pytest.approx(-0.85) and c["low"] == c["high"] == pytest.approx(-0.85)
    assert (c["n"], c["k"], c["n_sign"], c["p_sign"]) == (6, 6, 6, 0.5**6)
    assert data["stats"]["min_runs"] == 6 and data["stats"]["resamples"] == 999
    page = format_report(report, "html")  # the Markdown report as a page MLflow shows whole
    assert page.startswith("<!DOCTYPE html>") and "<h1>Findings</h1>" in page
    for f in FINDINGS:
        assert f"<h3>{f.key}: " in page
    assert '<td class="text"><code>off_road[row1_nn_bc] &gt; 0</code></td>' in page
    assert page.count("<table>") == len(report.conditions[0].results)
    with pytest.raises(ValueError, match="accepted: text, markdown, json, html"):
        format_report(report, "rst")


def test_the_matrix_has_one_cell_per_finding_and_condition():
    base = records_of(table(), "baseline")
    other = records_of(table(FAIL["F4"]), "long_preview", start=10)
    report = build_report(base + other, by_condition=True, stats=STATS)
    md = format_report(report, "markdown")
    assert "| finding | baseline | long_preview |" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("| F4 "))
    assert "holds (6/6 6/6 6/6)" in line and "fails (0/6 6/6 6/6)" in line


def test_diagnostics_are_reported_but_never_change_the_verdict():
    obs = table(
        {
            ("4", "diag/sl_gain_d"): [0.1] * 6,
            ("5", "diag/sl_gain_d"): [0.05, 0.9, 0.97, 0.02, 0.04, 0.03],
            ("5", "diag/sl_r2_d"): [0.58, 0.6, 0.5, 0.55, 0.62, 0.57],
            ("5", "diag/sl_r2_d_copy"): [0.975, 0.97, 0.98, 0.96, 0.97, 0.975],
        }
    )
    res = evaluate(by_key()["F4"], obs, STATS)
    assert res.verdict == HOLDS
    assert [d.verdict for d in res.diagnostics] == [UNDETERMINED, HOLDS]
    assert res.diagnostics[0].true == [False, True, True, False, False, False]
    assert evaluate(by_key()["F4"], table(), STATS).diagnostics[0].why.startswith("no run")
    text = format_report(build_report(records_of(obs), stats=STATS), "text")
    assert "diagnostic (not in the verdict): diag/sl_r2_d[row5_nnmpc_sl_rate_d9_72] <" in text


def test_bad_input_is_one_line_naming_what_is_accepted(tmp_path, mlflow_uri, capsys):
    from mpcil import findings
    from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker

    assert findings.main(["--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}"]) == 2
    assert "error: no MLflow store at" in capsys.readouterr().err
    tracker = Tracker(mlflow_uri, "bad")
    run = tracker.start_run("row1_nn_bc", {TAG_KIND: KIND_ROW, TAG_ROW: "row1_nn_bc"})
    run.log_params({"seed": 0, "demos_seed": 0, "budget": "smoke", "plant": "pacejka"})
    run.finish("FINISHED")
    base = ["--tracking-uri", mlflow_uri, "--experiment", "bad"]
    assert findings.main([*base, "--sweep", "nosuch"]) == 2
    assert "error: no sweep parent runs in this experiment" in capsys.readouterr().err
    assert findings.main([*base, "--where", "budget"]) == 2
    assert "expected PARAM=VALUE" in capsys.readouterr().err
    assert findings.main([*base, "--where", "budget=paper"]) == 2
    assert capsys.readouterr().err == (
        "error: --where budget=paper: no FINISHED row run matches; accepted values of budget: "
        "smoke\n"
    )
    assert findings.main([*base, "--resamples", "999"]) == 0
    out = capsys.readouterr().out
    assert "F1 [undetermined]" in out and "no FINISHED runs of row2_mpc_bc" in out
    assert "second column: cl_w1: not in these runs; add it: python -m mpcil.recompute" in out
