"""cl_w1 (known answers) and the Human row's noise ceiling: on laps made here, through the
registered metric, the ceiling's code, the pipeline's hook, recompute and Table 1."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml

from mpcil import metrics, table
from mpcil.core.trajectory import Trajectory
from mpcil.metrics import MetricContext
from mpcil.metrics.ceiling import heldout_seed, noise_ceiling, population_seeds
from mpcil.metrics.wasserstein import BIN_WIDTH_M, station_w1
from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker

DT = 0.1
V = 50 / 3.6
N_BINS = 40
LENGTH = N_BINS * BIN_WIDTH_M  # 200 m of road: 40 stations
OFFSETS = np.array([-0.31, -0.2, -0.12, -0.05, 0.0, 0.04, 0.1, 0.17, 0.26, 0.4])


def lap(d: np.ndarray, sigma: np.ndarray) -> Trajectory:
    z = np.zeros(sigma.size)
    return Trajectory(
        t=np.arange(sigma.size) * DT, beta=z, yaw_rate=z, sigma=sigma, d=d, phi=z, delta=z, a_y=z
    )


def road() -> np.ndarray:
    """Sample positions: 4 per 5 m bin, never on an edge; first and last exactly on the ends."""
    inner = (np.arange(N_BINS * 4) + 0.5) * BIN_WIDTH_M / 4
    return np.concatenate([[0.0], inner, [LENGTH]])


def step_profile(sigma: np.ndarray) -> np.ndarray:
    """A lateral profile constant within each 5 m bin (so the bins' W1 is known exactly)."""
    k = np.minimum((sigma // BIN_WIDTH_M).astype(int), N_BINS - 1)
    return -0.5 + 0.3 * np.sin(k / 4.0)


def laps_with(offsets: np.ndarray, shift: float = 0.0) -> list[Trajectory]:
    sigma = road()
    return [lap(step_profile(sigma) + o + shift, sigma) for o in offsets]


def w1(rollouts, laps) -> float:
    return metrics.get("cl_w1")(MetricContext(rollouts, SimpleNamespace(laps=laps, track=None)))


# ---------------------------------------------------------------- cl_w1: known answers
def test_identical_laps_score_zero_and_shifted_laps_their_shift() -> None:
    human = laps_with(OFFSETS)
    assert w1(human, human) == 0.0
    for c in (0.05, -0.3, 1.7):
        assert w1(laps_with(OFFSETS, c), human) == pytest.approx(abs(c), abs=1e-12)


def test_a_car_on_the_mean_or_median_scores_the_mean_absolute_deviation() -> None:
    human, sigma = laps_with(OFFSETS), road()
    mean_car = lap(step_profile(sigma) + OFFSETS.mean(), sigma)
    median_car = lap(step_profile(sigma) + np.median(OFFSETS), sigma)
    assert w1([mean_car], human) == pytest.approx(np.mean(np.abs(OFFSETS - OFFSETS.mean())))
    assert w1([median_car], human) == pytest.approx(np.mean(np.abs(OFFSETS - np.median(OFFSETS))))
    # one human lap judged alone scores its mean distance to the others, more than the median
    # car: a single lap's W1 is smallest on the median (the noise ceiling makes that visible)
    gini = np.mean(np.abs(OFFSETS[:, None] - OFFSETS[None, :]))
    assert np.mean([w1([one], human) for one in human]) == pytest.approx(gini)
    assert gini > w1([median_car], human)


def test_stations_not_reached_are_left_out_and_nothing_reached_is_nan() -> None:
    human, sigma = laps_with(OFFSETS), road()
    half = sigma <= LENGTH / 2
    short = lap(step_profile(sigma[half]) + 0.7, sigma[half])  # stops half way, 0.7 m off
    d = step_profile(sigma) + 0.7
    d[3] = np.nan  # a non-finite sample is dropped, not a station lost
    assert w1([short], human) == pytest.approx(np.mean(np.abs(0.7 - OFFSETS)))
    assert w1([lap(d, sigma)], human) == pytest.approx(np.mean(np.abs(0.7 - OFFSETS)))
    beyond = lap(np.zeros(3), np.array([500.0, 501.0, 502.0]))  # off the human laps' road
    assert math.isnan(w1([beyond], human))
    assert station_w1(human[:2], human[:2]) == 0.0


# ---------------------------------------------------------------- the noise ceiling
def test_heldout_and_population_seeds() -> None:
    assert population_seeds(0, 4) == [1, 2, 3, 4] and population_seeds(3, 4) == [0, 1, 2, 4]
    assert population_seeds(7, 2) == [0, 1] and population_seeds(0, 0) == []
    assert heldout_seed(0) == heldout_seed(0) != heldout_seed(1)
    assert all(heldout_seed(s) > 1000 for s in range(20))  # never a small driver seed
    with pytest.raises(ValueError, match="drivers must be >= 0"):
        population_seeds(0, -1)


class StepDriver:
    """Demonstrations of a fake driver: its held-out seed replays the run's laps exactly, every
    other seed drives them ``SHIFT`` m to the left (``drive(seed, n)`` of the ceiling)."""

    SHIFT = 1.5

    def __init__(self, seed: int = 0, n_laps: int = OFFSETS.size) -> None:
        self.seed, self.n_laps, self.calls = seed, n_laps, []

    def with_seed(self, seed: int, n_laps: int | None = None) -> "StepDriver":
        self.calls.append((seed, n_laps))
        return StepDriver(seed, self.n_laps if n_laps is None else n_laps)

    def load(self, track=None, plant=None, progress=False) -> SimpleNamespace:
        own = self.seed in (0, heldout_seed(0))
        offsets = np.resize(OFFSETS, self.n_laps)
        return SimpleNamespace(laps=laps_with(offsets, 0.0 if own else self.SHIFT), track=None)


def test_the_ceiling_of_a_tiny_synthetic_driver() -> None:
    """Held-out laps identical to the demonstrations: each lap alone scores its mean distance
    to the others (the Gini mean difference of the offsets) and, judged together, 0; the other
    drivers, 1.5 m away, score 1.5 m. CL of the held-out laps is the demonstrations' own."""
    from mpcil.experiment.pipeline import Prepared, ceiling_metrics

    source = StepDriver()
    demos = source.load()
    values = ceiling_metrics(
        source, demos, Prepared(None, None, demos, 0.0), {"laps": 10, "drivers": 2}
    )
    assert source.calls == [(heldout_seed(0), 10), (1, 10), (2, 10)]
    gini = np.mean(np.abs(OFFSETS[:, None] - OFFSETS[None, :]))
    assert values["ceiling/same_driver_cl_w1"] == pytest.approx(gini)
    assert values["ceiling/same_driver_joint_cl_w1"] == 0.0
    assert values["ceiling/population_cl_w1"] == pytest.approx(StepDriver.SHIFT)
    assert values["ceiling/population_joint_cl_w1"] == pytest.approx(StepDriver.SHIFT)
    own_cl = metrics.get("cl_likelihood")(MetricContext(demos.laps, demos))
    assert values["ceiling/same_driver_cl_likelihood"] == pytest.approx(own_cl, rel=1e-12)
    assert values["ceiling/population_cl_likelihood"] < 1e-3 * own_cl
    assert values["ceiling/same_driver_laps"] == 10 and values["ceiling/population_laps"] == 20
    assert values["ceiling/population_drivers"] == 2
    assert values["ceiling/same_driver_off_road"] == 0.0
    per_lap = [w1([one], demos.laps) for one in demos.laps]
    assert values["ceiling/same_driver_cl_w1_lap_std"] == pytest.approx(np.std(per_lap))
    drive = lambda s, n: source.with_seed(s, n).load()  # noqa: E731
    assert noise_ceiling(demos, drive, 0, laps=0, drivers=0) == {}  # budget=smoke: none
    one = noise_ceiling(demos, drive, 0, laps=0, drivers=1)
    assert one["ceiling/same_driver_laps"] == 0 and math.isnan(one["ceiling/same_driver_cl_w1"])
    file_like = SimpleNamespace(laps=demos.laps)  # demos=file: it cannot drive other laps
    assert (
        ceiling_metrics(
            file_like, demos, Prepared(None, None, demos, 0.0), {"laps": 1, "drivers": 1}
        )
        == {}
    )


def test_the_paper_ceiling_is_neutral_for_the_resume_hash_smoke_has_none_and_checked() -> None:
    from mpcil.algos import Budget
    from mpcil.config.build import CEILING_DEFAULTS, ceiling_of, value_rules
    from mpcil.config.check import check_values
    from mpcil.tracking import config_hash

    conf = Path(table.__file__).parent / "conf" / "budget"
    paper = yaml.safe_load((conf / "paper.yaml").read_text())
    smoke = yaml.safe_load((conf / "smoke.yaml").read_text())
    assert ceiling_of(paper) == CEILING_DEFAULTS == ceiling_of({})  # older runs get these
    assert ceiling_of(smoke) == {"laps": 0, "drivers": 0} and Budget.smoke().ceiling_laps == 0
    before = {k: v for k, v in paper.items() if not k.startswith("ceiling_")}
    assert config_hash({"seed": 0, "budget": paper}) == config_hash({"seed": 0, "budget": before})
    other = {**paper, "ceiling_laps": 3}
    assert config_hash({"seed": 0, "budget": other}) != config_hash({"seed": 0, "budget": before})
    (problem,) = check_values({"budget": {"ceiling_laps": -1}}, value_rules(86.4))
    assert str(problem) == (
        "budget.ceiling_laps: -1 is out of range; accepted: an integer >= 0 (0: no such ceiling)"
    )
    with pytest.raises(ValueError, match="ceiling_drivers must be an integer >= 0"):
        Budget(ceiling_drivers=-2)


# ---------------------------------------------------------------- recompute and Table 1
def _human_run(tracker: Tracker, tmp: Path, metrics_: dict[str, float]) -> str:
    source = StepDriver()
    demos = source.load()
    run = tracker.start_run("human", {TAG_KIND: KIND_ROW, TAG_ROW: "human"})
    run.log_params(
        {
            "policy": "human",
            "algo": "none",
            "action": "delta",
            "d_la": 30.0,
            "budget": "paper",
            "seed": "0",
            "demos_seed": "0",
        }
    )
    run.log_metrics(metrics_)
    config = {
        "plant": {"_target_": "mpcil.plants.BicyclePlant"},
        "demos": {"_target_": f"{__name__}.StepDriver"},
        "budget": {"ceiling_laps": 10, "ceiling_drivers": 1},
    }
    (tmp / "config.yaml").write_text(yaml.safe_dump(config))
    frames = [
        pd.DataFrame({"lap": i, **t.to_dict(), "lane_width": 3.5}) for i, t in enumerate(demos.laps)
    ]
    pd.concat(frames).to_csv(tmp / "rollout.csv", index=False, float_format="%.17g")
    run.log_file(tmp / "config.yaml")
    run.log_file(tmp / "rollout.csv")
    run.finish("FINISHED")
    return run.run_id


def test_recompute_adds_the_ceiling_and_the_table_prints_the_held_out_rows(
    mlflow_uri: str, tmp_path: Path
) -> None:
    from mpcil.recompute import recompute

    tracker = Tracker(mlflow_uri, "ceiling")
    base = dict(
        ol_error_mean=math.nan,
        ol_error_std=math.nan,
        cl_likelihood=1.2,
        off_road=0.0,
        lateral_jerk_mean=0.1,
        lateral_jerk_std=0.2,
        lateral_deviation_mean=-0.5,
        lateral_deviation_std=0.3,
        srr=20.0,
    )
    run_id = _human_run(tracker, tmp_path, base)
    before = table.format_table(table.aggregate(table.collect(tracker)), "markdown")
    assert "held-out" not in before and "| W1 |" in before  # no ceiling yet: no extra row
    out = recompute(mlflow_uri, "ceiling", out=open(tmp_path / "log.txt", "w"))
    values = out[run_id]
    assert values["cl_w1"] == 0.0  # the human row's rollouts are its laps
    assert values["ceiling/population_cl_w1"] == pytest.approx(StepDriver.SHIFT)
    assert values["ceiling/population_laps"] == 10  # one other driver of 10 laps
    again = recompute(mlflow_uri, "ceiling", out=open(tmp_path / "log2.txt", "w"))
    assert again == {}  # nothing missing any more
    row2 = tracker.start_run("row2_mpc_bc", {TAG_KIND: KIND_ROW, TAG_ROW: "row2_mpc_bc"})
    row2.log_params(
        {
            "policy": "mpc",
            "algo": "bc",
            "action": "delta",
            "d_la": 30.0,
            "budget": "paper",
            "seed": "0",
            "demos_seed": "0",
        }
    )
    row2.log_metrics({**base, "cl_likelihood": 0.9, "cl_w1": 0.33})
    row2.finish("FINISHED")
    stats = table.aggregate(table.collect(tracker))
    assert [st.row for st in stats] == ["row2_mpc_bc", "human"]
    fig = table.figure_ceiling(stats)
    cl_ax, w1_ax = fig.axes
    assert [t.get_text() for t in cl_ax.get_yticklabels()] == ["row 2"]
    assert len(w1_ax.patches) == 2 and w1_ax.lines[-1].get_xdata()[0] == 0.33  # 2 ceilings
    md = table.format_table(stats, "markdown").splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head.index("W1") == head.index("CL (paper)") + 1
    rows = [dict(zip(head, (c.strip() for c in line.strip("|").split("|")))) for line in md[3:]]
    assert md[2].startswith("| row2_mpc_bc | MPC | BC | δ | 30 |") and "| 0.93 | 0.33 |" in md[2]
    assert [r["Row"] for r in rows] == [
        "human",
        "human (held-out, same driver)",
        "human (held-out, population)",
    ]
    assert rows[0]["CL"] == "1.20" and rows[0]["W1"] == "0.00" and rows[0]["CL (paper)"] == "1.22"
    gini = np.mean(np.abs(OFFSETS[:, None] - OFFSETS[None, :]))
    assert rows[1]["W1"] == f"{gini:.2f}" and rows[2]["W1"] == "1.50"
    assert rows[1]["CL (paper)"] == "" and rows[1]["OL"] == "/" and rows[1]["seeds"] == "1"
    page = table.format_table(stats, "html")
    assert "Human (held-out, same driver)" in page and ">W1</th>" in page
    frame = pd.read_csv(pd.io.common.StringIO(table.format_table(stats, "csv")))
    assert list(frame["row"]) == ["row2_mpc_bc"] + [r["Row"] for r in rows]
    assert frame["cl_w1"].iloc[3] == pytest.approx(StepDriver.SHIFT)


def test_the_human_row_logs_its_ceiling_and_a_policy_row_none() -> None:
    """``run_row``'s hook: a policy that replays the demonstrations scores the ceiling of its
    driver; the same row without ``ceiling`` (a hand-built Row) logs none."""
    from mpcil.experiment.pipeline import Row, run_row
    from mpcil.policies import HumanPolicy

    row = Row("human", HumanPolicy, None, StepDriver(), progress=False, track=object())
    plain = run_row(row)
    assert not any(k.startswith("ceiling/") for k in plain.metrics) and plain.metrics["cl_w1"] == 0
    row.ceiling = {"laps": 10, "drivers": 1}
    values = run_row(row).metrics
    assert values["ceiling/population_cl_w1"] == pytest.approx(StepDriver.SHIFT)
    assert values["ceiling/same_driver_laps"] == 10 and "ceiling/population_drivers" in values
