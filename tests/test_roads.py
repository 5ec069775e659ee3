"""Roads as a config group (docs/track.md): the mirrored and generated roads, the bad roads
refused before a run exists, the resume hash at the default road, a smoke row evaluated on a
held-out road (metrics heldout/*) and the held-out Table 1 (``--track heldout``)."""

from __future__ import annotations

import numpy as np
import pytest

from mpcil.config.build import _container, build_row, row_params, validate
from mpcil.config.check import ConfigError
from mpcil.config.preflight import compose_job
from mpcil.core.track import Track
from mpcil.core.vehicle import V_X
from mpcil.tracking import config_hash


def test_mirrored_road_is_the_paper_road_with_curvature_negated() -> None:
    paper, mirrored = Track.paper(), Track.mirrored()
    sigma = np.linspace(-10.0, paper.length + 10.0, 5001)
    np.testing.assert_array_equal(mirrored.kappa(sigma), -paper.kappa(sigma))
    np.testing.assert_array_equal(mirrored.knots_sigma, paper.knots_sigma)
    # the geometry is the mirror image: same x, y and heading negated
    x_p, y_p = paper.to_cartesian(sigma, 0.0)
    x_m, y_m = mirrored.to_cartesian(sigma, 0.0)
    np.testing.assert_allclose(x_m, x_p, atol=1e-9)
    np.testing.assert_allclose(y_m, -y_p, atol=1e-9)
    np.testing.assert_allclose(mirrored.heading(sigma), -paper.heading(sigma), atol=1e-12)


def test_generated_road_is_reproducible_within_its_ranges_and_of_the_paper_family() -> None:
    ranges = dict(kappa_min=0.0015, kappa_max=0.0025, arc_min=30.0, arc_max=50.0)
    ranges.update(clothoid_min=40.0, clothoid_max=45.0, curves=5, length=900.0)
    a, b = Track.generated(seed=3, **ranges), Track.generated(seed=3, **ranges)
    np.testing.assert_array_equal(a.knots_sigma, b.knots_sigma)
    np.testing.assert_array_equal(a.knots_kappa, b.knots_kappa)
    assert not np.array_equal(Track.generated(seed=4, **ranges).knots_kappa, a.knots_kappa)
    assert a.length == pytest.approx(900.0, abs=1e-9)
    curves = a.meta["curves"]
    assert len(curves) == 5
    for c in curves:
        assert 0.0015 <= abs(c["kappa"]) <= 0.0025
        assert 30.0 <= c["arc"] <= 50.0 and 40.0 <= c["entry"] == c["exit"] <= 45.0
    assert np.max(np.abs(a.knots_kappa)) <= 0.0025
    # the family: with the paper's ranges, seed 0 draws the paper road's radii and lengths
    paper, same = Track.paper(), Track.generated(seed=0)
    np.testing.assert_allclose(same.knots_sigma, paper.knots_sigma, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.abs(same.knots_kappa), np.abs(paper.knots_kappa), atol=1e-15)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["track=oval"], "track=oval: no such option; accepted: generated, mirrored, paper"),
        (["track.length=25"], "track.length=25 m leaves no room for the 30 m look-ahead"),
        (
            ["track=generated", "track.kappa_max=0.05"],
            "track.kappa_max=0.05 1/m is too tight: at 50 km/h it needs 9.65 m/s^2, above the "
            "tyres' peak mu g = 8.83 m/s^2; accepted: a curvature <= 0.04577 1/m",
        ),
        (
            [
                "track=generated",
                "track.seed=3",
                "track.curves=6",
                "track.kappa_min=0.04",
                "track.kappa_max=0.045",
                "track.arc_min=60",
                "track.arc_max=70",
                "track.clothoid_min=5",
                "track.clothoid_max=6",
                "track.length=800",
            ],
            "track: road generated-seed3 crosses itself (its lanes overlap at sigma 3 m and 246 m)",
        ),
        (
            ["track@eval_track=generated", "eval_track.length=300"],
            "eval_track.length=300 m: the 7 curves drawn",
        ),
        (
            ["track@eval_track=generated", "eval_track.kappa_min=0"],
            "eval_track.kappa_min=0: accepted: a curvature > 0 (1/m)",
        ),
    ],
)
def test_bad_roads_are_refused_with_one_line_before_a_run(overrides, expected) -> None:
    with pytest.raises(ConfigError) as err:
        validate(compose_job(overrides))
    message = str(err.value)
    assert expected in message and "\n" not in message
    assert "accepted" in message


def test_default_road_keeps_the_resume_hash_and_other_roads_change_it() -> None:
    cfg = _container(compose_job(["experiment=row1_nn_bc"]))
    assert cfg["track"]["_target_"] == "mpcil.core.track.Track.paper" and "eval_track" not in cfg
    before = {k: v for k, v in cfg.items() if k != "track"}  # a config from before the group
    assert config_hash(cfg) == config_hash(before)
    hashes = {config_hash(cfg)}
    for extra in (["track=mirrored"], ["track.seed=1"], ["track@eval_track=generated"]):
        hashes.add(config_hash(_container(compose_job(["experiment=row1_nn_bc", *extra]))))
    assert len(hashes) == 4
    row = build_row(compose_job(["experiment=row1_nn_bc", "track=mirrored"]))
    assert row.track.name == "mirrored-paper-seed0" and row.heldout is None
    assert row.params["track"] == "mirrored" and row.params["eval_track"] == "none"
    # the app passes Hydra's own choices (the held-out road's is named track@eval_track)
    held = compose_job(["experiment=row1_nn_bc", "track@eval_track=mirrored"])
    params = row_params(held, choices=dict(held.hydra.runtime.choices))
    assert params["eval_track"] == "mirrored" and params["eval_track_seed"] == 0
    # the tightest curve the car can drive at 50 km/h is the tyres' mu g over v^2
    assert 0.9 * 9.81 / V_X**2 == pytest.approx(0.04577, abs=1e-5)


@pytest.mark.slow
def test_smoke_row_logs_heldout_metrics_and_the_table_shows_them(mlflow_uri, capsys) -> None:
    from mpcil.experiment.pipeline import run_row
    from mpcil.table import main as table_main
    from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker

    short = ["curves=2", "length=450"]  # laps of 324 steps: a third of the paper road's cost
    cfg = compose_job(
        [
            "experiment=row1_nn_bc",
            "budget=smoke",
            "demos.n_laps=2",
            "track=generated",
            "track.seed=2",
            *(f"track.{o}" for o in short),
            "track@eval_track=generated",
            *(f"eval_track.{o}" for o in short),
            "progress=false",
        ]
    )
    row = build_row(cfg)
    assert row.track.name == "generated-seed2" and row.track.length == pytest.approx(450.0)
    assert row.heldout is not None and row.heldout.track.name == "generated-seed1"
    assert row.params["eval_track"] == "generated" and row.params["eval_track_seed"] == 1
    tracker = Tracker(mlflow_uri, "roads")
    run = tracker.start_run("r1", {TAG_KIND: KIND_ROW, TAG_ROW: row.name})
    result = run_row(row, run)
    run.finish("FINISHED")
    logged = tracker.client.get_run(run.run_id).data
    for key in ("cl_likelihood", "off_road", "lateral_jerk_mean", "srr", "ol_error_mean"):
        assert np.isfinite(logged.metrics[f"heldout/{key}"])
        assert logged.metrics[f"heldout/{key}"] == pytest.approx(result.metrics[f"heldout/{key}"])
    # the held-out lap is another lap: another road, another human reference
    assert logged.metrics["heldout/cl_likelihood"] != logged.metrics["cl_likelihood"]
    assert logged.metrics["time/heldout_s"] > 0
    assert logged.tags["mpcil.heldout_track"] == "generated-seed1"
    names = {a.path for a in tracker.client.list_artifacts(run.run_id, "heldout")}
    assert {"heldout/lateral_deviation.png", "heldout/rollout.csv", "heldout/track.json"} <= names
    capsys.readouterr()
    for track, key in (("heldout", "heldout/cl_likelihood"), ("train", "cl_likelihood")):
        code = table_main(["--tracking-uri", mlflow_uri, "--experiment", "roads", "--track", track])
        out = capsys.readouterr().out
        assert code == 0 and "row1_nn_bc" in out
        assert f"{logged.metrics[key]:.2f}" in out.split("row1_nn_bc", 1)[1].split("|")[7]


def test_label_matched_bc_row_has_as_many_human_labels_as_dagger() -> None:
    """row11's laps: row 9's demonstrations plus DAgger's labels (iterations x CL training
    windows x steps), counted from row 9's own config, in laps of the human."""
    from omegaconf import OmegaConf

    from mpcil.algos import make_datamodule
    from mpcil.experiment.pipeline import call_with, prepare

    dagger = build_row(compose_job(["experiment=row9_nn_dagger", "progress=false"]))
    prepared = prepare(dagger)
    policy = call_with(dagger.policy, track=prepared.track, demos=prepared.demos)
    data = make_datamodule(prepared.demos, policy, dagger.budget, windows=dagger.windows)
    budget = dagger.budget
    windows = data.describe()["cl_train"]
    if budget.dagger_windows is not None:
        windows = min(windows, budget.dagger_windows)
    samples = sum(len(lap) for lap in prepared.demos.laps)
    labels = samples + budget.dagger_iterations * windows * budget.dagger_steps
    per_lap = samples / len(prepared.demos.laps)
    matched = compose_job(["experiment=row11_nn_bc_labels"])
    validate(matched)
    assert OmegaConf.select(matched, "algo.stages.bc") is not None
    assert "dagger" not in matched.algo.stages and matched.policy._target_.endswith("NNPolicy")
    assert matched.demos.n_laps == round(labels / per_lap)
    assert abs(matched.demos.n_laps * per_lap - labels) / labels < 0.01
