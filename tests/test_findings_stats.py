"""The findings' statistics with known answers: a clause's interval and sign test, the runs a
clause needs, the statistics' bad values, the design of a store (paired, crossed, mixed) and
the variance split of a crossed design with known components (docs/findings.md, Method)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mpcil.findings import build_report, format_report, main
from mpcil.report.findings_design import CROSSED, PAIRED, components, design_of, variance_split
from mpcil.report.findings_rules import FAILS, HOLDS, ROW, UNDETERMINED, by_key, score_variant
from mpcil.report.findings_stats import StatsConfig, judge
from mpcil.table import RunRecord

FAST = StatsConfig(resamples=999)


def _noise(n: int, seed: int = 1, sd: float = 0.1) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, sd, n)


def test_an_effect_far_outside_the_spread_holds_inside_it_is_undetermined_reversed_fails():
    far = 1.0 + _noise(10)  # mean 1, spread 0.1: ten standard errors from 0
    verdict, why, e = judge(far, ">", FAST)
    assert verdict == HOLDS and 0 < e.low < e.effect < e.high and "above 0" in why
    assert (e.n, e.k, e.n_sign) == (10, 10, 10) and e.p_sign == pytest.approx(0.5**10)
    assert judge(-far, ">", FAST)[0] == FAILS  # the same effect, reversed
    assert judge(far, "<", FAST)[0] == FAILS and judge(-far, "<", FAST)[0] == HOLDS
    inside = 0.02 + _noise(10, sd=1.0)  # mean far inside the spread
    verdict, why, e = judge(inside, ">", FAST)
    assert verdict == UNDETERMINED and e.low < 0 < e.high and "contains 0" in why
    # reproducible: the same seed gives the same interval, another seed other ends
    assert judge(inside, ">", FAST)[2] == e
    other = judge(inside, ">", StatsConfig(resamples=999, rng_seed=7))[2]
    assert (other.low, other.high) != (e.low, e.high)


def test_the_sign_test_and_the_runs_a_clause_needs():
    verdict, why, e = judge([0.5, 0.7, 0.6], ">", FAST)  # 3 of 3 on the claimed side
    assert e.p_sign == pytest.approx(0.125) and (e.k, e.n_sign) == (3, 3)
    assert verdict == UNDETERMINED and why.startswith("3 run(s), at least 6 needed")
    assert e.low is None and e.high is None  # no interval, never a verdict
    # the fewest runs whose all-on-one-side sign test reaches p <= (1 - level) / 2
    for level, n in ((0.95, 6), (0.9, 5), (0.99, 8), (0.5, 2)):
        cfg = StatsConfig(level=level, resamples=999)
        assert cfg.min_runs == n and 0.5**n <= cfg.alpha < 0.5 ** (n - 1)
    assert judge([], "<", FAST)[0] == UNDETERMINED
    # ties do not count for < and >: 4 of 5 non-zero differences below 0
    e = judge([-1.0, -2.0, 0.0, -1.5, 0.5, -0.7], "<", FAST)[2]
    assert (e.k, e.n_sign) == (4, 5) and e.p_sign == pytest.approx(6 / 32)


def test_an_equality_holds_on_the_point_fails_away_from_it():
    assert judge([0.0] * 8, "==", FAST)[0] == HOLDS  # never off the road in 8 runs
    verdict, why, e = judge([0, 0, 0, 0, 0, 0, 0, 12.0], "==", FAST)  # one run of 8 leaves it
    assert verdict == UNDETERMINED and e.low == 0 < e.high and (e.k, e.n_sign) == (7, 8)
    assert judge([5, 3, 9, 4, 6, 8], "==", FAST)[0] == FAILS  # every run leaves it


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"level": 1.0}, "findings.level=1.0: accepted: a confidence level in (0, 1), e.g. 0.95"),
        ({"level": 0}, "findings.level=0: accepted: a confidence level in (0, 1)"),
        ({"level": float("nan")}, "findings.level=nan: accepted"),
        ({"resamples": 99}, "findings.resamples=99: accepted: an integer >= 100"),
        ({"interval": "studentized"}, "findings.interval='studentized': accepted: bca, perc"),
        ({"score_direction": "down"}, "findings.score_direction='down': accepted: minimize, max"),
        ({"alpha": 0.05}, "findings.alpha: no such key; accepted: interval, resamples, level"),
    ],
)
def test_bad_statistics_are_refused_in_one_line(bad, message):
    with pytest.raises(ValueError) as err:
        StatsConfig.from_mapping(bad)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_the_app_refuses_a_bad_level_or_resample_count_before_reading_the_store(tmp_path, capsys):
    absent = f"sqlite:///{tmp_path / 'absent.db'}"  # never opened: the refusal comes first
    assert main(["--tracking-uri", absent, "--level", "1.5"]) == 2
    err = capsys.readouterr().err
    assert err == "error: --level 1.5: accepted: a confidence level in (0, 1), e.g. 0.95\n"
    assert main(["--tracking-uri", absent, "--resamples", "50"]) == 2
    assert capsys.readouterr().err == "error: --resamples 50: accepted: an integer >= 100\n"
    assert not (tmp_path / "absent.db").exists()


def test_the_findings_node_is_checked_with_the_run_config_and_changes_no_hash():
    from mpcil.config.build import PARAM_EXCLUDE, ConfigError, check_findings
    from mpcil.findings import stats_defaults
    from mpcil.tracking import config_hash, sweep_overrides

    assert stats_defaults() == StatsConfig()  # conf/config.yaml holds the documented defaults
    with pytest.raises(ConfigError, match=r"^findings.resamples=10: accepted: an integer >= 100$"):
        check_findings({"findings": {"resamples": 10}})
    check_findings({"findings": {"level": 0.9}})
    cfg = {"seed": 0, "budget": {"ol_epochs": 25}}
    assert config_hash({**cfg, "findings": {"level": 0.9}}) == config_hash(cfg)
    assert "findings" in PARAM_EXCLUDE
    assert sweep_overrides(["findings.level=0.9", "seed=1"]) == ["seed=1"]


# --------------------------------------------------------------------------- design
def _grid(seeds, demos):
    return {(str(s), str(d)) for s in seeds for d in demos}


def test_paired_crossed_and_mixed_stores_are_told_apart_and_the_left_out_runs_named():
    paired = design_of({"a": _grid([0], [0]) | _grid([1], [1]) | _grid([2], [2])}, set())
    assert paired.kind == PAIRED and "paired: training seed i with demonstration seed i" in (
        paired.text()
    )
    crossed = _grid([0, 1], range(5))
    mixed = design_of({"a": crossed | {("2", "2")}, "b": crossed - {("1", "3")}}, set())
    assert mixed.kind == CROSSED and mixed.seeds == ["0", "1"] and len(mixed.demos) == 5
    assert mixed.text().startswith("crossed: training seeds {0, 1} x demonstration seeds")
    assert [(r, k) for r, k, _ in mixed.left_out] == [("a", ("2", "2"))]
    assert "outside the crossed design" in mixed.left_out[0][2]
    assert "a paired run" in mixed.left_out[0][2]
    assert mixed.missing == [("b", ("1", "3"))]


def test_the_variance_split_recovers_known_components():
    # no residual: the estimates are the effects' own sample variances, exactly
    a, b = np.array([0.3, -0.3]), np.array([1.0, -0.5, 0.2, -0.4, -0.3])
    grid = 2.0 + a[:, None] + b[None, :]
    var_d, var_s, var_e = components(grid)
    assert var_d == pytest.approx(np.var(b, ddof=1)) and var_s == pytest.approx(np.var(a, ddof=1))
    assert var_e == pytest.approx(0.0, abs=1e-24)
    # a large simulated design: the estimator is unbiased for the true components
    rng = np.random.default_rng(3)
    sd_seed, sd_driver, sd_noise = 0.5, 1.0, 0.3
    y = (
        rng.normal(0, sd_seed, (60, 1))
        + rng.normal(0, sd_driver, (1, 80))
        + rng.normal(0, sd_noise, (60, 80))
    )
    var_d, var_s, var_e = components(y)
    assert var_d == pytest.approx(sd_driver**2, rel=0.25)
    assert var_s == pytest.approx(sd_seed**2, rel=0.3)
    assert var_e == pytest.approx(sd_noise**2, rel=0.05)
    # a missing cell drops its demonstration seed from the split, and says so
    vals = {(str(s), str(d)): float(grid[s, d]) for s in range(2) for d in range(5)}
    del vals[("1", "3")]
    split = variance_split("r", "m", vals, ["0", "1"], [str(d) for d in range(5)])
    assert split is not None and split.n == 8 and split.demos == ["0", "1", "2", "4"]
    assert "demonstration seeds {3} left out: a missing run" in split.note
    assert variance_split("r", "m", vals, ["0"], ["0", "1"]) is None


# --------------------------------------------------------------------------- reports
def _records(rows, keys, make, start=0):
    """RunRecords of ``rows`` at ``keys``; ``make(row, seed, demos)`` -> metrics."""
    out = []
    for row in rows:
        for s, d in sorted(keys):
            params = {"seed": s, "demos_seed": d, "budget": "paper", "plant": "pacejka"}
            params["backend"] = "none"
            params["policy"] = "human" if row == "human" else "x"
            out.append(RunRecord(f"{row}-{s}-{d}-{start}", row, params, make(row, s, d), start))
    return out


def _f1(row, s, d):
    driver, init = 0.1 * int(d), 0.02 * int(s)  # rows 1 and 2 share the driver's effect
    if row == ROW["1"]:
        return {"off_road": 300 + 10 * int(d), "cl_likelihood": 0.1 + driver + init,
                "ol_error_mean": 0.003, "cl_w1": 0.30 + driver}  # fmt: skip
    return {"off_road": 0, "cl_likelihood": 0.9 + driver - init, "ol_error_mean": 0.05,
            "cl_w1": 0.05 + driver + 0.01 * int(s)}  # fmt: skip


def test_a_crossed_store_reports_its_design_split_and_second_column():
    keys = _grid([0, 1], range(5))
    recs = _records([ROW["1"], ROW["2"]], keys, _f1)
    recs += _records([ROW["1"], ROW["2"]], {("2", "2")}, _f1, start=-1)  # an old paired run
    f1 = by_key()["F1"]
    report = build_report(recs, stats=FAST, findings=[f1, by_key()["F2"]])
    rep = report.conditions[0]
    assert rep.design.kind == CROSSED and rep.n_runs == 20
    assert [r for r, _, _ in rep.design.left_out] == [ROW["1"], ROW["2"]]
    res = rep.results[0]
    assert res.verdict == HOLDS and [c.evidence.n for c in res.clauses] == [10, 10, 10]
    second = rep.score[0]  # CL[1] < CL[2] read as cl_w1[1] > cl_w1[2] (lower is better)
    assert second is not None and second.verdict == HOLDS
    assert second.clauses[1].clause == "cl_w1[row1_nn_bc] > cl_w1[row2_mpc_bc]"
    assert rep.score[1] is None  # F2 reads no CL: no second column
    split = next(s for s in rep.splits if s.row == ROW["2"] and s.metric == "cl_likelihood")
    assert split.var_driver == pytest.approx(np.var(0.1 * np.arange(5), ddof=1))
    assert split.var_seed == pytest.approx(0.02**2 / 2) and split.var_resid == pytest.approx(0)
    text = format_report(report, "text")
    assert "design: crossed: training seeds {0, 1} x demonstration seeds {0, 1, 2, 3, 4}" in text
    assert "left out: row1_nn_bc 2/2: outside the crossed design" in text
    assert "second column, cl_w1 (lower is better) [holds]" in text
    assert "variance split (crossed seeds; driver = demos.seed, init = seed" in text
    md = format_report(report, "markdown")
    assert "— **holds**; cl_w1: **holds**" in md and "| row | metric | n | mean | sd driver" in md
    data = json.loads(format_report(report, "json"))["conditions"][0]
    assert data["design"]["kind"] == CROSSED and data["design"]["left_out"][0]["run"] == "2/2"
    assert data["score_findings"][0]["verdict"] == HOLDS and data["score_findings"][1] is None
    got = {(s["row"], s["metric"]): s for s in data["variance_split"]}
    assert math.isclose(got[(ROW["2"], "cl_likelihood")]["share_driver"], 0.025 / 0.0252)
    # W1 reversed (row 1 closer to the human than row 2): the second column fails
    flipped = _records(
        [ROW["1"], ROW["2"]],
        keys,
        lambda r, s, d: {**_f1(r, s, d), "cl_w1": 0.4 if r == ROW["2"] else 0.1 + 0.01 * int(d)},
    )
    again = build_report(flipped, stats=FAST, findings=[f1]).conditions[0]
    assert again.results[0].verdict == HOLDS and again.score[0].verdict == FAILS


def test_without_the_score_metric_the_second_column_says_how_to_add_it():
    recs = _records([ROW["1"], ROW["2"]], _grid([0, 1], range(3)), _f1)
    for r in recs:
        r.metrics.pop("cl_w1")
    rep = build_report(recs, stats=FAST, findings=[by_key()["F1"]]).conditions[0]
    assert rep.score == [None]
    assert rep.score_note == (
        "cl_w1: not in these runs; add it: python -m mpcil.recompute --metrics cl_w1"
    )
    assert score_variant(by_key()["F2"], "cl_w1", True) is None


def test_a_forest_plot_per_finding_is_a_png(tmp_path):
    from mpcil.report.findings_plot import write_forest_plots

    recs = _records([ROW["1"], ROW["2"]], _grid([0, 1], range(5)), _f1)
    other = _records([ROW["1"], ROW["2"]], _grid([0, 1], range(5)), _f1, start=5)
    for r in other:
        r.params["condition"] = "long_preview"
    report = build_report(recs + other, stats=FAST, findings=[by_key()["F1"]], by_condition=True)
    (path,) = write_forest_plots(report, tmp_path / "plots")
    assert path.name == "forest_F1.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
