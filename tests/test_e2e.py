"""End to end: ``python -m mpcil.run`` at ``budget=smoke`` and what reached MLflow.

One subprocess launch of a finished row (each pays the app's start-up), shared by the module
(``smoke_row``): the test of what reached MLflow reads it, the recompute test recomputes its
metrics on a copy of its store. The demonstrations are generated once per session into the
shared ``MPCIL_CACHE``. Reuse of finished runs on a rerun is checked in test_sweep.py.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from _params import duplicates, targets
from conftest import app_env

from mpcil.tracking import TAG_HASH, TAG_KIND, TAG_ROW, Tracker

# Small but real: the default plant and track, 4 synthetic laps, the smoke training budget.
SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]
METRICS = (
    "ol_error_mean",
    "ol_error_std",
    "cl_likelihood",
    "off_road",
    "lateral_jerk_mean",
    "lateral_jerk_std",
    "lateral_deviation_mean",
    "lateral_deviation_std",
    "srr",
)


def run_app(
    python: str, env: dict, cwd: Path, *args: str, timeout: float = 400
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [python, "-m", "mpcil.run", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@dataclass
class Launch:
    """A finished ``python -m mpcil.run`` launch: its process, its store and its directory."""

    proc: subprocess.CompletedProcess
    uri: str
    db: Path
    workdir: Path


@pytest.fixture(scope="module")
def smoke_row(
    mpcil_cache: Path, _empty_mlflow_db: Path, tmp_path_factory: pytest.TempPathFactory
) -> Launch:
    """One NN-MPC SL row (row 4) at budget=smoke with overrides, launched once per module."""
    workdir = tmp_path_factory.mktemp("e2e")
    db = workdir / "mlflow.db"
    shutil.copyfile(_empty_mlflow_db, db)
    uri = f"sqlite:///{db}"
    args = [
        "experiment=row4_nnmpc_sl_rate",
        *SMOKE,
        "budget.ol_epochs=3",
        "policy.lr=3e-4",
        f"tracking.uri={uri}",
        "tracking.experiment=e2e",
        f"hydra.run.dir={workdir / 'out'}",
    ]
    env = app_env(mpcil_cache)
    env.pop("MLFLOW_TRACKING_URI", None)
    proc = run_app(sys.executable, env, workdir, *args)
    return Launch(proc, uri, db, workdir)


@pytest.mark.slow
def test_smoke_row_reaches_mlflow(smoke_row: Launch, tmp_path: Path) -> None:
    proc, mlflow_uri = smoke_row.proc, smoke_row.uri
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    tracker = Tracker(mlflow_uri, "e2e")
    runs = tracker.search()
    assert len(runs) == 1
    run = runs[0]
    run_id = run.info.run_id
    assert run.info.status == "FINISHED" and run.info.run_name == "r4 NN-MPC SL δ̇ 30"
    assert f"mpcil: r4 NN-MPC SL δ̇ 30: finished run {run_id}: ol_error_mean=" in proc.stdout
    p = run.data.params
    assert (
        p["policy"],
        p["algo"],
        p["action"],
        p["plant"],
        p["backend"],
        p["seed"],
        p["budget"],
    ) == ("nnmpc", "sl", "delta_rate", "pacejka", "qp", "0", "smoke")
    assert float(p["d_la"]) == 30.0
    # every config value is a param, overrides included
    assert p["budget.ol_epochs"] == "3" and float(p["policy.lr"]) == 3e-4
    assert p["plant.steer_rate_limit"] == "none" and p["policy.mpc.lane_penalty_l1"] == "100.0"
    # each value once, no class paths (config.yaml has them); the data's counts under data.
    assert targets(p) == [] and duplicates(p) == [] and "action.name" not in p
    assert p["data.ol_windows"].isdigit() and "data.action" not in p
    # the MLflow UI opens the experiment as model training, not as a GenAI one
    assert tracker.client.get_experiment(tracker.experiment_id).tags["mlflow.experimentKind"] == (
        "custom_model_development"
    )
    tags = run.data.tags
    assert tags[TAG_KIND] == "row" and tags[TAG_ROW] == "row4_nnmpc_sl_rate"
    assert len(tags[TAG_HASH]) == 64 and tags["mpcil.git_dirty"] in ("True", "False", "None")

    # all six metric groups of Table 1, finite
    m = run.data.metrics
    for key in METRICS:
        assert key in m and math.isfinite(m[key]), key
    assert m["ol_error_std"] >= 0 and m["off_road"] >= 0 and m["srr"] >= 0
    assert 0 <= m["cl_likelihood"] < 10
    # the diagnostics of an NN-MPC SL row (docs/metrics.md)
    for key in (
        "diag/sl_r2_d",
        "diag/sl_r2_d_copy",
        "diag/sl_r2_phi",
        "diag/sl_r2_phi_copy",
        "diag/sl_gain_d",
        "diag/sl_gain_d_cl",
        "diag/saturated_fraction",
        "diag/cl_gap",
        "diag/d_spread_ratio",
        "diag/d_wasserstein",
    ):
        assert key in m and math.isfinite(m[key]), key
    assert m["diag/sl_r2_d"] <= 1 and m["diag/sl_r2_d_copy"] <= 1
    assert 0 <= m["diag/saturated_fraction"] <= 1 and m["diag/d_spread_ratio"] >= 0
    assert m["diag/d_wasserstein"] >= 0
    # SL keeps NN-MPC's log W_u fixed: no learned MPC parameter, so theta_change does not apply
    assert math.isnan(m["diag/theta_change"]) and math.isnan(m["diag/theta_change_stage_sl"])
    # training curve with per-epoch steps (smoke budget: 2 OL epochs)
    curve = tracker.client.get_metric_history(run_id, "train/sl/train_loss")
    assert sorted(x.step for x in curve) == [0, 1, 2]  # budget.ol_epochs=3
    assert all(math.isfinite(x.value) and x.value >= 0 for x in curve)

    arts = {a.path for a in tracker.client.list_artifacts(run_id)}
    assert {
        "config.yaml",
        "provenance.json",
        "dataset.json",
        "rollout.csv",
        "human_band.csv",
        "lateral_deviation.png",
        "learning_curves.png",
        "policy_state_dict.pt",
        "training.json",
    } <= arts
    dst = tmp_path / "artifacts"
    dst.mkdir()
    get = lambda name: Path(tracker.client.download_artifacts(run_id, name, str(dst)))  # noqa: E731
    config = yaml.safe_load(get("config.yaml").read_text())
    assert config["policy"]["_target_"] == "mpcil.policies.NNMPCPolicy"
    assert config["budget"]["ol_epochs"] == 3 and config["policy"]["lr"] == 3e-4
    assert config["row"] == "row4_nnmpc_sl_rate" and "hydra" not in config
    prov = json.loads(get("provenance.json").read_text())
    assert set(prov["git"]) == {"commit", "dirty"} and prov["libraries"]["torch"]
    numerics = prov["numerics"]  # what the bits depend on (docs/development.md)
    assert numerics["cpu"] and numerics["torch_threads"] == 1  # the app's one torch thread
    assert numerics["blas_env"]["MKL_NUM_THREADS"] == "1"  # the test's environment, recorded
    assert isinstance(numerics["compiled_network"], bool)
    data = json.loads(get("dataset.json").read_text())
    assert data["laps"] == 4 and data["digest"] == tags["mpcil.demos_digest"]
    roll = pd.read_csv(get("rollout.csv"))
    assert {"t", "sigma", "d", "phi", "delta", "a_y", "action"} <= set(roll.columns)
    assert len(roll) > 800 and roll["sigma"].iloc[0] == pytest.approx(0.0)  # a lap from s0 = 0
    assert roll["d"].mean() == pytest.approx(m["lateral_deviation_mean"], rel=1e-6, abs=1e-9)
    training = json.loads(get("training.json").read_text())
    assert [(r["stage"], r["learned"], len(r["values"])) for r in training["theta"]] == [
        ("sl", False, 4)  # theta before the first of 3 epochs and after each
    ]
    state = torch.load(get("policy_state_dict.pt"), weights_only=True)
    assert state and all(torch.is_tensor(v) for v in state.values())
    assert get("lateral_deviation.png").read_bytes()[:4] == b"\x89PNG"
    assert get("learning_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_info_metrics_lists_the_installed_metrics(monkeypatch, capsys):
    import mpcil.run

    monkeypatch.setattr("sys.argv", ["mpcil.run", "--info", "metrics"])
    mpcil.run.main()  # answered before Hydra starts
    out = capsys.readouterr().out
    for name in (
        "ol_error",
        "cl_likelihood",
        "off_road",
        "lateral_jerk",
        "lateral_deviation",
        "srr",
    ):
        assert f"\n{name} " in out
    assert "metrics; plugins register through the entry-point group 'mpcil.metrics'" in out


def test_a_bad_demos_file_is_one_clear_error(python, python_env, workdir, mlflow_uri):
    bad = workdir / "laps.csv"
    bad.write_text("lap,t,sigma,d\n0,0.0,0.0,0.1\n0,0.1,1.4,oops\n")
    proc = run_app(
        python,
        python_env,
        workdir,
        "demos=file",
        f"demos.path={bad}",
        f"tracking.uri={mlflow_uri}",
        "tracking.experiment=bad",
        f"hydra.run.dir={workdir / 'out'}",
        timeout=120,
    )
    assert proc.returncode == 1
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and "laps.csv" in err[0], proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert Tracker(mlflow_uri, "bad").run_count() == 0  # no half-written run


@pytest.mark.slow
def test_recompute_adds_a_new_metric_and_reproduces_the_logged_ones(
    smoke_row: Launch, tmp_path: Path
) -> None:
    """A finished run's metrics are recomputed from its artifacts alone."""
    from mpcil.metrics import registry
    from mpcil.recompute import recompute

    assert smoke_row.proc.returncode == 0, smoke_row.proc.stderr[-3000:]
    db = tmp_path / "mlflow.db"  # a copy: the launch's own store stays as the launch left it
    shutil.copyfile(smoke_row.db, db)
    mlflow_uri = f"sqlite:///{db}"
    (run,) = Tracker(mlflow_uri, "e2e").search()
    logged = dict(run.data.metrics)

    @registry.register("max_abs_d", source="a test plugin")
    def max_abs_d(ctx):
        """Largest |d| of the closed-loop lap (m)."""
        return float(max(abs(x) for x in ctx.rollouts[0].d))

    try:
        new = recompute(mlflow_uri, "e2e")
        assert set(new[run.info.run_id]) == {"max_abs_d"}  # only what the run lacks
        again = recompute(
            mlflow_uri,
            "e2e",
            # diag/sl_gain_d_cl reads the policy rebuilt from its logged weights
            metrics=["cl_likelihood", "srr", "ol_error", "lateral_jerk", "off_road"]
            + ["diag/sl_gain_d_cl"],
        )
    finally:
        registry._REGISTRY.pop("max_abs_d", None)
    for key, value in again[run.info.run_id].items():
        assert value == pytest.approx(logged[key], rel=1e-9, abs=1e-12), key
    after = Tracker(mlflow_uri, "e2e").client.get_run(run.info.run_id)
    assert after.data.metrics["max_abs_d"] == pytest.approx(new[run.info.run_id]["max_abs_d"])
    assert "max_abs_d" in after.data.tags["mpcil.recomputed"] or after.data.tags[
        "mpcil.recomputed"
    ].startswith("cl_likelihood")
    assert after.info.status == "FINISHED"
