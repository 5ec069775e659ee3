"""A Hydra sweeper plugin drives mpcil with no further keys: the app returns the objective."""

from __future__ import annotations

import subprocess

import pytest

from mpcil.tracking import Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")


def test_two_trial_optuna_study_is_one_parent_with_two_children(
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
    best = max(c.data.metrics["cl_likelihood"] for c in children)
    assert f"Best value: {-best}" in proc.stdout + proc.stderr
    assert "returned as" in proc.stdout
