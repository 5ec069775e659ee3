"""Meaningless values are refused by the preflight, before a run exists; a run whose MPC solves
fail too often ends FAILED, never FINISHED.

Each value of the table below once ran (or trained fully, then failed) as a FINISHED or FAILED
run; the app now ends it with one ``error:`` line naming the key, the value and the accepted
range, exit code 1, and the store holds no run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, cast

import pytest
from _app import run_main
from omegaconf import OmegaConf

import mpcil.run
from mpcil.config.build import lap_seconds, value_rules
from mpcil.config.check import ConfigError, Rule, check_values, number_in
from mpcil.config.preflight import check_command_line, compose_job
from mpcil.experiment.pipeline import (
    MAX_MPC_FAILURE_SHARE,
    MPCFailureError,
    Row,
    check_mpc_failures,
)
from mpcil.tracking import HASH_EXCLUDE, Tracker, config_hash

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]
R1 = ["experiment=row1_nn_bc", *SMOKE]
R5 = ["experiment=row5_nnmpc_sl_rate_d9_72", *SMOKE]
R8 = ["experiment=row8_nnmpc_sl_sc_rate_d9_72", *SMOKE]

PHYSICAL = "accepted: a finite number in (0, 1e+12]"
LR = "accepted: a finite learning rate > 0"
BOUND = "accepted: a finite bound > 0"
WINDOW = "accepted: a finite duration in (0, 86.4] s (one lap)"
CASES: list[tuple[list[str], str, str]] = [
    # (row, override, the start of the line after "error: ", what it accepts)
    (R5, "model.mass=-5", "model.mass: -5 is out of range", PHYSICAL),
    (R5, "model.cf=0", "model.cf: 0 is out of range", PHYSICAL),
    (R5, "plant.mu=inf", "plant.mu: inf is out of range", PHYSICAL),
    (R5, "plant.yaw_inertia=1e300", "plant.yaw_inertia: 1e+300 is out of range", PHYSICAL),
    (R5, "policy.mpc.limits.phi=0", "policy.mpc.limits.phi: 0 is out of range", BOUND),
    (R5, "policy.mpc.limits.delta=-0.5", "policy.mpc.limits.delta: -0.5 is out of range", BOUND),
    (R8, "policy.mpc_lr=-1", "policy.mpc_lr: -1 is out of range", LR),
    (R5, "policy.lr=-1", "policy.lr: -1 is out of range", LR),
    (R5, "policy.lr=0", "policy.lr: 0 is out of range", LR),
    (R5, "policy.lr=nan", "policy.lr: nan is out of range", LR),
    (R1, "policy.lr=-1", "policy.lr: -1 is out of range", LR),
    (R5, "data.overlap=1.0", "data.overlap: 1.0 is out of range", "accepted: [0, 1)"),
    (R5, "data.overlap=-0.5", "data.overlap: -0.5 is out of range", "accepted: [0, 1)"),
    (R5, "data.ol_seconds=0", "data.ol_seconds: 0 is out of range", WINDOW),
    (R5, "data.ol_seconds=100000", "data.ol_seconds: 100000 is out of range", WINDOW),
    (R5, "policy.mpc.qp.max_iter=0", "policy.mpc.qp.max_iter: 0 is out of range", ">= 1"),
    (R5, "policy.mpc.qp.tol=-1", "policy.mpc.qp.tol: -1 is out of range", "tolerance > 0"),
    (
        R5,
        "policy.mpc.lane_penalty_l1=nan",
        "policy.mpc.lane_penalty_l1: nan is out of range",
        "accepted: a finite number >= 0",
    ),
    (
        R5,
        "policy.mpc.qp.engine=gpu",
        "policy.mpc.qp.engine: 'gpu' is unknown",
        "accepted: auto, c, torch",
    ),
    (
        R1,
        "objective.metric=nonexistent",
        "objective.metric: 'nonexistent' is not a metric",
        "accepted: a registered metric (--info metrics): ol_error, cl_likelihood",
    ),
    (
        R5,
        "tracking.max_mpc_failure_share=2",
        "tracking.max_mpc_failure_share: 2 is out of range",
        "accepted: a share in [0, 1]",
    ),
]


def _id(case: tuple[list[str], str, str, str]) -> str:
    return f"{case[0][0].split('=')[1].split('_')[0]}-{case[1]}"


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_a_meaningless_value_is_one_line_before_any_run(
    case: tuple[list[str], str, str, str],
    workdir: Any,
    mlflow_uri: str,
    capfd: pytest.CaptureFixture[str],
) -> None:
    row, override, start, accepted = case
    code = run_main(mpcil.run.main, "mpcil.run", [*row, override])
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {start}; accepted: "), err[0]
    assert accepted in err[0]
    assert Tracker(mlflow_uri, "mpcil").run_count() == 0


def test_the_preflight_refuses_them_in_a_sweep_too() -> None:
    with pytest.raises(ConfigError, match=r"^job 1 of 2 \(.*model.mass=-5\): model.mass: -5 "):
        check_command_line(["-m", *R5, "model.mass=1420,-5"])


@pytest.mark.parametrize(
    "override",
    [
        "model.mass=1500",
        "data.overlap=0",
        "data.ol_seconds=86.4",
        "policy.mpc.lane_penalty_l1=0",
        "plant.steer_rate_limit=0.8",
        "tracking.max_mpc_failure_share=null",
        "tracking.max_mpc_failure_share=0",
        "objective.metric=srr",
        "plant=bicycle",
        "plant=commonroad",
        "policy.backend=casadi",
    ],
)
def test_meaningful_values_pass(override: str) -> None:
    assert check_command_line([*R5, override]) == 1


def test_every_table1_row_passes() -> None:
    """(The study's conditions: tests/test_sensitivity_config.py checks every job.)"""
    assert check_command_line(["-m", "experiment=table1"]) == 9


def test_the_first_matching_rule_decides() -> None:
    rules = (
        Rule("a.b", number_in(0.0), "> 0"),
        Rule("a.*", number_in(10.0), "> 10"),
    )
    assert check_values({"a": {"b": 1.0, "c": 11}}, rules) == []
    (problem,) = check_values({"a": {"b": 1.0, "c": 5}}, rules)
    assert str(problem) == "a.c: 5 is out of range; accepted: > 10"
    assert check_values({"x": -1}, rules) == []  # no rule: the constructors check it
    assert all(isinstance(r, Rule) for r in value_rules(lap_seconds()))


# ------------------------------------------------------------------------- MPC failure share
@dataclass
class _Lap:
    steps: int
    failures: int | None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.failures is not None:
            self.meta["mpc_failures"] = self.failures

    def __len__(self) -> int:
        return self.steps


def _row(share: float | None = MAX_MPC_FAILURE_SHARE) -> Row:
    return Row(name="r5 test", policy=object, plant=None, demos=None, max_mpc_failure_share=share)


def test_a_lap_with_too_many_failed_solves_fails() -> None:
    with pytest.raises(MPCFailureError) as err:
        check_mpc_failures(_row(), [_Lap(864, 864)])
    assert str(err.value).startswith(
        "r5 test: 864 of 864 closed-loop MPC solves failed (100.0%, over "
        "tracking.max_mpc_failure_share=0.05)"
    )
    with pytest.raises(MPCFailureError, match=r"44 of 864 .* \(5\.1%"):
        check_mpc_failures(_row(), [_Lap(864, 44)])


def test_a_lap_within_the_share_passes() -> None:
    check_mpc_failures(_row(), [_Lap(864, 43)])  # 4.98 %
    check_mpc_failures(_row(), [_Lap(864, 0)])
    check_mpc_failures(_row(None), [_Lap(864, 864)])  # no limit
    check_mpc_failures(_row(0.0), [_Lap(864, 0)])
    check_mpc_failures(_row(), [_Lap(864, None)])  # no MPC: nothing counted


def test_the_failure_share_changes_no_resume_hash() -> None:
    """Finished runs made before the key existed, or under another share, are still found."""
    assert "tracking" in HASH_EXCLUDE
    cfg = cast(dict[str, Any], OmegaConf.to_container(compose_job(R5), resolve=False))
    cfg.pop("hydra", None)
    without = {**cfg, "tracking": {**cfg["tracking"]}}
    del without["tracking"]["max_mpc_failure_share"]
    other = {**cfg, "tracking": {**cfg["tracking"], "max_mpc_failure_share": 0.5}}
    assert config_hash(cfg) == config_hash(without) == config_hash(other)


def test_a_run_with_failed_solves_ends_failed(
    workdir: Any, mlflow_uri: str, capfd: pytest.CaptureFixture[str]
) -> None:
    """A real R5 at the smoke budget whose QP has 2 interior-point iterations: every solve of
    the lap fails. The run is recorded with its metrics, then ends FAILED (never FINISHED)
    with the share in its one error line."""
    code = run_main(
        mpcil.run.main, "mpcil.run", [*R5, "budget.ol_epochs=1", "policy.mpc.qp.max_iter=2"]
    )
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 1
    assert err[-1].startswith("error: row5_nnmpc_sl_rate_d9_72: 864 of 864 closed-loop MPC ")
    assert "(100.0%, over tracking.max_mpc_failure_share=0.05)" in err[-1]
    (run,) = Tracker(mlflow_uri, "mpcil").search()
    assert run.info.status == "FAILED"
    assert run.data.metrics["rollout/mpc_failures"] == 864.0
