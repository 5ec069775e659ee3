"""Rows against the noise ceiling (mpcil.report.findings_ceiling): known answers on
constructed runs, matched to the Human row's ceiling by demonstration seed."""

from __future__ import annotations

import numpy as np

from mpcil.report.findings_ceiling import (
    BETTER,
    WITHIN,
    WORSE,
    ceiling_levels,
    ceiling_markdown,
    ceiling_results,
    ceiling_text,
)
from mpcil.report.findings_rules import Observations
from mpcil.report.findings_stats import StatsConfig

STATS = StatsConfig(resamples=999)


def _obs(rows: dict[str, list[float]], ceiling: list[float]) -> Observations:
    """Rows' cl_w1 over 2 training seeds x len(ceiling) drivers; the Human row's
    ``ceiling/same_driver_cl_w1`` per driver."""
    drivers = len(ceiling)
    values: dict = {
        "human": {
            ("0", str(d)): {"ceiling/same_driver_cl_w1": c, "cl_w1": 0.0}
            for d, c in enumerate(ceiling)
        }
    }
    for row, offsets in rows.items():
        values[row] = {
            (str(s), str(d)): {"cl_w1": ceiling[d] + offsets[(s * drivers + d) % len(offsets)]}
            for s in range(2)
            for d in range(drivers)
        }
    return Observations(values)


def test_a_row_far_from_the_human_is_worse_one_closer_than_a_lap_better_and_noise_within():
    rng = np.random.default_rng(0)
    ceiling = list(0.05 + 0.01 * rng.random(5))
    obs = _obs(
        {
            "row1_nn_bc": [0.10, 0.12, 0.09, 0.11, 0.13],  # worse than a held-out lap
            "row2_mpc_bc": [-0.02, -0.03, -0.025, -0.021, -0.028],  # closer: better
            "row5_nnmpc_sl_rate_d9_72": [0.01, -0.01, 0.012, -0.011, 0.0005],  # noise: within
        },
        ceiling,
    )
    got = {r.row: r for r in ceiling_results(obs, STATS, metrics=(("cl_w1", "minimize"),))}
    assert [r for r in got] == ["row1_nn_bc", "row2_mpc_bc", "row5_nnmpc_sl_rate_d9_72"]
    assert got["row1_nn_bc"].place == WORSE and got["row2_mpc_bc"].place == BETTER
    assert got["row5_nnmpc_sl_rate_d9_72"].place == WITHIN
    row1 = got["row1_nn_bc"].clause
    assert row1.evidence.n == 10  # both training seeds against the driver's one ceiling
    assert abs(row1.evidence.effect - np.mean([0.10, 0.12, 0.09, 0.11, 0.13])) < 1e-12
    assert got["row1_nn_bc"].ceiling == "same_driver"
    text = "\n".join(ceiling_text(list(got.values())))
    assert "cl_w1 vs same_driver" in text and "worse: +0.11 [" in text
    assert any(
        ln.startswith("| row2_mpc_bc | better: ") for ln in ceiling_markdown(list(got.values()))
    )
    (level,) = ceiling_levels(obs, ("cl_w1",))
    assert level.startswith(
        "same_driver (held-out laps of the same driver, 5 Human run(s)): cl_w1 "
    )


def test_for_cl_higher_is_better_so_a_row_scoring_above_a_human_lap_is_better_than_it():
    values = {
        "human": {("0", str(d)): {"ceiling/population_cl_likelihood": 1.1} for d in range(6)},
        "row9_nn_dagger": {("0", str(d)): {"cl_likelihood": 1.7 + 0.01 * d} for d in range(6)},
    }
    (r,) = ceiling_results(Observations(values), STATS)
    assert (r.metric, r.ceiling, r.place) == ("cl_likelihood", "population", BETTER)


def test_without_a_logged_ceiling_nothing_is_reported():
    values = {
        "human": {("0", "0"): {"cl_likelihood": 1.2}},
        "row1_nn_bc": {("0", "0"): {"cl_likelihood": 0.3}},
    }
    obs = Observations(values)
    assert ceiling_results(obs, STATS) == [] and ceiling_levels(obs) == []
    assert ceiling_text([]) == [] and ceiling_markdown([]) == []


def test_too_few_runs_are_within_never_a_place():
    obs = _obs({"row1_nn_bc": [0.5]}, [0.05, 0.06])  # 4 runs: below the 6 the level needs
    (r,) = ceiling_results(obs, STATS, metrics=(("cl_w1", "minimize"),))
    assert r.place == WITHIN and "at least 6 needed" in r.clause.why
