"""A Hydra sweeper plugin drives mpcil with no further keys: the app returns the objective, and
the search's best trial is tagged on its parent run and printed, with the objective's true sign."""

from __future__ import annotations

import subprocess

import pytest

from mpcil.tracking import Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")


def test_two_trial_optuna_study_is_one_parent_with_its_best_child_tagged(
    python, python_env, workdir, mlflow_uri
):
    args = [
        "-m",
        "hydra/sweeper=optuna",
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.n_jobs=1",
        "lookahead.d_la=interval(9,30)",
        "policy=nnmpc",
        "algo=sl",
        "action=delta_rate",
        "budget=smoke",
        "demos.n_laps=4",
        "progress=false",
        f"tracking.uri={mlflow_uri}",
        "tracking.experiment=optuna",
        f"hydra.sweep.dir={workdir / 'sweep'}",
    ]
    proc = subprocess.run(
        [python, "-m", "mpcil.run", *args],
        cwd=workdir,
        env=python_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    tracker = Tracker(mlflow_uri, "optuna")
    runs = tracker.search()
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == 2
    assert {c.data.tags["mlflow.parentRunId"] for c in children} == {parents[0].info.run_id}
    assert all(c.info.status == "FINISHED" for c in children)
    d_la = sorted(float(c.data.params["d_la"]) for c in children)
    assert all(9.0 <= x <= 30.0 for x in d_la) and d_la[0] != d_la[1]  # two sampled trials
    # optuna minimises by default: the maximised CL likelihood comes back negated, and the
    # study's best value is the best child's CL
    value = max(c.data.metrics["cl_likelihood"] for c in children)
    # two sampled look-aheads of the same horizon N give the same CL: on a tie the first trial
    # is the best, as Optuna and mpcil pick it
    best = min(
        (c for c in children if c.data.metrics["cl_likelihood"] == value),
        key=lambda c: c.info.start_time,
    )
    assert f"Best value: {-value}" in proc.stdout + proc.stderr
    assert "returned as" in proc.stdout
    # mpcil finds that trial by the metric its run logged, with the true sign, and says so
    parent_id, best_id = parents[0].info.run_id, best.info.run_id
    line = next(x for x in proc.stdout.splitlines() if "best trial run" in x)
    assert line.startswith(f"mpcil: sweep parent run {parent_id}: best trial run {best_id} (job ")
    assert f"lookahead.d_la={best.data.params['d_la']}" in line
    assert f"): cl_likelihood = {value:.6g} (maximize, best of 2 trials;" in line
    tags = tracker.client.get_run(parent_id).data.tags
    assert tags["mpcil.best_run_id"] == best_id and float(tags["mpcil.best_value"]) == value
    assert (tags["mpcil.objective"], tags["mpcil.objective_direction"]) == (
        "cl_likelihood",
        "maximize",
    )
    assert [c.info.run_id for c in tracker.search("tags.`mpcil.best_of` != ''")] == [best_id]
    # its trials are not Table 1's rows: no Table 1, Figure 3 or findings on the parent
    assert tracker.client.list_artifacts(parent_id) == []
    assert "no Table 1 or findings: the trials of a search over lookahead.d_la" in proc.stdout
