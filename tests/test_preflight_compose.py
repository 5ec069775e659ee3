"""The preflight's composition of a sweep's jobs: the jobs that differ only in plain values
(seeds, dotted keys) share one composition of the rest, and get the config a full composition
gives, key for key; an error is the full composition's one line."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from mpcil.config import preflight
from mpcil.config.check import ConfigError

JOBS = [
    [
        "+experiment@_global_=row8_nnmpc_sl_sc_rate_d9_72",
        "experiment=table1",
        "seed=2",
        "budget=smoke",
    ],
    ["experiment=row5_nnmpc_sl_rate_d9_72", "budget=smoke", "demos.seed=${seed}", "seed=1"],
    ["experiment=row1_nn_bc", "demos.n_laps=4", "policy.lr=0.002", "progress=false", "seed=0"],
    [
        "experiment=row2_mpc_bc",
        "hydra/launcher=slurm",
        "hydra.launcher.partition=debug",
        "hydra.launcher.timeout_min=20",
        "seed=3",
    ],
    ["experiment=row4_nnmpc_sl_rate", "policy.mpc.limits={delta: 0.3}", "budget.ol_epochs=50"],
]


def _plain(cfg) -> dict:
    return OmegaConf.to_container(cfg, resolve=False)


@pytest.mark.parametrize("job", JOBS, ids=lambda j: j[0].split("=")[-1])
def test_a_job_composed_from_the_shared_part_equals_its_full_composition(job):
    base, values = preflight._split_values(job)
    assert values and all(
        "." in v.split("=")[0] or v.split("=")[0] in {"seed", "progress"} for v in values
    )
    fast = preflight.compose_job(job)
    full = preflight.compose_or_explain(job)
    assert _plain(fast) == _plain(full)
    assert fast.seed == full.seed and fast.demos.seed == full.demos.seed  # interpolations too
    for kind in ("task", "hydra"):  # what Hydra records of the command line
        assert list(fast.hydra.overrides[kind]) == list(full.hydra.overrides[kind])
    assert fast.hydra.job.override_dirname == full.hydra.job.override_dirname


def test_seeds_of_one_row_share_one_composition():
    preflight._compose_job.cache_clear()
    for seed in range(4):
        preflight.compose_job(["experiment=row3_nnmpc_sl", "budget=smoke", f"seed={seed}"])
    assert preflight._compose_job.cache_info().misses == 1


def test_groups_prefixes_and_packages_stay_in_the_composition():
    job = [
        "experiment=row1_nn_bc",
        "budget=smoke",
        "+foo.bar=1",
        "track@eval_track=generated",
        "~tracking.artifact_location",
        "seed=1",
    ]
    base, values = preflight._split_values(job)
    assert values == ("seed=1",) and "budget=smoke" in base and "+foo.bar=1" in base


def test_an_unknown_dotted_key_is_the_full_compositions_one_line():
    job = ["experiment=row1_nn_bc", "policy.lrr=0.1", "seed=1"]
    with pytest.raises(ConfigError) as fast:
        preflight.compose_job(job)
    assert "policy.lrr: no such config key" in str(fast.value) and "policy.lr" in str(fast.value)


def test_a_composition_made_in_another_directory_is_not_reused(tmp_path, monkeypatch):
    job = ["experiment=row5_nnmpc_sl_rate_d9_72", "budget=smoke", "seed=1"]
    before = preflight.compose_job(job)
    monkeypatch.chdir(tmp_path)  # Hydra records the working directory (hydra.runtime.cwd)
    after = preflight.compose_job(job)
    assert after.hydra.runtime.cwd == str(tmp_path) != before.hydra.runtime.cwd
    assert _plain(after) == _plain(preflight.compose_or_explain(job))
