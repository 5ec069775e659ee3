"""experiment=sensitivity composes: every job passes mpcil's preflight, each factor changes what
it claims to change, and the paired-seed variant pairs the seeds (nothing runs).
"""

from __future__ import annotations

import functools
import itertools
from pathlib import Path
from typing import Any

import pytest
from omegaconf import OmegaConf

from mpcil.config.build import _container, validate
from mpcil.config.preflight import CONFIG_DIR, compose_or_explain, job_overrides
from mpcil.findings import factor_changes

SWEEP = "+experiment@_global_"
FACTORS = {
    "batching_windows": {"budget.ol_batching": "windows"},
    "rate_limit": {"plant.steer_rate_limit": 0.8, "demos.calibration": "pacejka"},
    "no_mismatch": {"plant.yaw_gain_mismatch": 0.0, "demos.calibration": "pacejka"},
    "commonroad": {"plant._target_": "mpcil.plants.commonroad.CommonRoadPlant"},
    "long_preview": {"demos.driver.cut_preview": 4.0},
    "sc_raw": {"budget.sc_grad_clip": None, "budget.sc_restore_best": False},
}


@functools.cache
def _compose(element: str) -> Any:
    """The job of ``element`` at the sweep's largest seeds (compositions are shared by tests)."""
    return compose_or_explain(
        ["experiment=sensitivity", f"{SWEEP}={element}", "seed=2", "demos.seed=2"]
    )


def _present(preset: str) -> bool:
    return (CONFIG_DIR / "experiment" / f"{preset}.yaml").is_file()


@functools.cache
def _jobs() -> tuple[tuple[str, ...], ...]:
    """The sweep's 603 jobs (their overrides; composed once for all tests)."""
    return tuple(tuple(j) for j in job_overrides(["experiment=sensitivity"], multirun=True))


@functools.cache
def _study() -> Any:
    """``experiment=sensitivity`` itself (its sweeper params; composed once for all tests)."""
    return compose_or_explain(["experiment=sensitivity"])


def _elements() -> list[str]:
    jobs = _jobs()
    return list(dict.fromkeys(o.split("=", 1)[1] for j in jobs for o in j if o.startswith(SWEEP)))


def _presets(element: str) -> list[str]:
    return element.strip("[]").split(",")


def _runnable(elements: list[str]) -> list[str]:
    """The elements, after checking that every preset they name exists."""
    absent = {p for e in elements for p in _presets(e) if not _present(p)}
    assert not absent, absent
    return elements


def test_the_sweep_is_the_union_of_one_factor_sweeps_times_three_by_three_seeds():
    jobs = _jobs()
    elements = _elements()
    assert len(elements) == 67 and len(jobs) == 67 * 9
    seeds = {(j[-2], j[-1]) for j in jobs}
    assert seeds == {
        (f"seed={s}", f"demos.seed={d}") for s, d in itertools.product(range(3), (0, 1, 2))
    }
    by_factor: dict[str, set[str]] = {}
    for e in elements:
        row, *factor = _presets(e)
        by_factor.setdefault(factor[0].split("/")[1] if factor else "baseline", set()).add(row)
    assert set(by_factor) == {"baseline", *FACTORS}
    assert (
        len(by_factor["baseline"]) == 11
        and {"row10_nnmpc_sc_rate_d9_72", "human"} <= by_factor["baseline"]
    )
    assert by_factor["sc_raw"] == {
        "row7_nn_bc_sc",
        "row8_nnmpc_sl_sc_rate_d9_72",
        "row10_nnmpc_sc_rate_d9_72",
    }
    assert by_factor["batching_windows"] == {
        r for r in by_factor["baseline"] if r.startswith(tuple(f"row{i}_" for i in range(1, 10)))
    }


def _check(element: str) -> None:
    cfg = _compose(element)
    validate(cfg, None)
    factor = _presets(element)[1].split("/")[1] if element.startswith("[") else "baseline"
    assert cfg.condition == factor and cfg.row == _presets(element)[0]
    assert cfg.seed == 2 and cfg.demos.seed == 2


def test_every_job_passes_the_preflight_with_its_condition():
    """Each distinct (row, factor) composition is validated at the largest seeds of the sweep;
    the seeds themselves are the only other thing that varies (ints in range)."""
    for element in _runnable(_elements()):
        _check(element)


def test_the_dagger_jobs_pass_the_preflight():
    elements = [e for e in _elements() if "row9_nn_dagger" in e]
    assert len(elements) == 6
    for element in elements:
        _check(element)


@pytest.mark.parametrize("factor", ["batching_windows", "sc_raw"])
def test_a_factor_that_lists_some_rows_changes_no_row_it_leaves_out(factor):
    """The rows a factor leaves out are read from the baseline by mpcil.findings, so the factor
    must not change their config (composed and compared as findings does); a row it would
    change is missing from the study (DAgger under batching_windows was, before this test)."""
    listed = {
        _presets(e)[0]
        for e in _elements()
        if e.startswith("[") and _presets(e)[1] == f"sens/{factor}"
    }
    baseline = {e for e in _elements() if not e.startswith("[")}
    left_out = sorted(baseline - listed)
    assert left_out
    assert [row for row in left_out if factor_changes(row, factor)] == []


@pytest.mark.parametrize("factor", sorted(FACTORS))
def test_each_factor_changes_every_row_it_lists_and_only_its_keys(factor):
    rows = [
        _presets(e)[0]
        for e in _runnable(_elements())
        if e.startswith("[") and _presets(e)[1] == f"sens/{factor}"
    ]
    assert rows
    for row in rows:
        base = _container(_compose(row))
        cfg = _container(_compose(f"[{row},sens/{factor}]"))
        for key, value in FACTORS[factor].items():
            assert OmegaConf.select(OmegaConf.create(cfg), key) == value, (row, key)
            # a factor equal to the default would only relabel the baseline (see sensitivity.yaml)
            assert OmegaConf.select(OmegaConf.create(base), key) != value, (row, key)
        changed = {k for k in set(base) | set(cfg) if base.get(k) != cfg.get(k)}
        tops = {k.split(".")[0] for k in FACTORS[factor]} | {"condition"}
        if "algo" in changed:  # DAgger's labeller is the demonstrations' driver (algo/dagger.yaml)
            assert cfg["algo"]["stages"]["dagger"]["driver"] == cfg["demos"]["driver"], row
            base["algo"]["stages"]["dagger"]["driver"] = cfg["demos"]["driver"]
            assert base["algo"] == cfg["algo"], row
            changed.discard("algo")
        assert changed == tops, (row, changed)


def test_paired_seeds_variant_gives_one_demos_seed_per_training_seed():
    """``'demos.seed=${seed}'``: Hydra's basic sweeper lets the command line replace the config's
    demos.seed sweep (201 jobs), and each job's demonstration seed is its training seed."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = OmegaConf.to_container(_study().hydra.sweeper.params)
    args = [f"{k}={v}" for k, v in params.items()] + ["demos.seed=${seed}"]
    batches = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    jobs = [j for batch in batches for j in batch]
    assert len(jobs) == 67 * 3
    for job in jobs[:: 67 * 3 // 7]:
        row = next(o for o in job if o.startswith(SWEEP))
        if not all(_present(p) for p in _presets(row.split("=", 1)[1])):
            continue
        c = compose_or_explain(["experiment=sensitivity", *job])
        assert c.demos.seed == c.seed


def test_one_seed_variant_is_one_job_per_row_and_condition():
    """``seed=0 demos.seed=0`` on the command line replaces both seed sweeps: 67 jobs."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = OmegaConf.to_container(_study().hydra.sweeper.params)
    args = [f"{k}={v}" for k, v in params.items()] + ["seed=0", "demos.seed=0"]
    batches = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    jobs = [j for batch in batches for j in batch]
    assert len(jobs) == 67 and all(j[-2:] == ["seed=0", "demos.seed=0"] for j in jobs)


def test_row10_is_sc_alone_on_nnmpc_at_9_72_m():
    cfg = compose_or_explain(["experiment=row10_nnmpc_sc_rate_d9_72"])
    validate(cfg, None)
    assert list(cfg.algo.stages) == ["sc"] and cfg.lookahead.d_la == 9.72
    assert cfg.policy._target_.endswith("NNMPCPolicy") and cfg.action.name == "delta_rate"
    assert "row10" not in Path(CONFIG_DIR / "experiment" / "table1.yaml").read_text()


def test_preflight_counts_the_jobs_hydra_launches() -> None:
    """A plain value on the command line replaces the config's sweep of that key, as in Hydra's
    basic sweeper: the preflight checks the paired and one-seed variants, not the 603 jobs."""
    assert len(job_overrides(["experiment=sensitivity", "seed=0", "demos.seed=0"], True)) == 67
    paired = job_overrides(["experiment=sensitivity", "demos.seed=${seed}"], True)
    assert len(paired) == 67 * 3
    assert all("demos.seed=${seed}" in job for job in paired)


def test_findings_know_which_rows_a_factor_changes() -> None:
    """mpcil.findings reads a row from the baseline only when the factor leaves it unchanged."""
    from mpcil.findings import factor_changes

    assert not factor_changes("row1_nn_bc", "sc_raw")  # no SC stage: the SC budget is unused
    assert factor_changes("row7_nn_bc_sc", "sc_raw")
    assert factor_changes("row1_nn_bc", "rate_limit")  # the plant (and the laps) change
    assert not factor_changes("human", "batching_windows")
    assert factor_changes("row9_nn_dagger", "batching_windows")  # its BC warm start
    assert not factor_changes("row1_nn_bc", "no_such_factor")
