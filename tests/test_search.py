"""A sweeper's search: its objective and space from the config, its best trial by the metric the
runs logged (true sign), the tags on the parent and the run, and no Table 1 unless it sampled the
row presets. In process, on synthetic runs (tests/test_sweepers.py launches a real search)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from mpcil.app.callbacks import close_sweep
from mpcil.app.search import (
    TAG_BEST_OF,
    TAG_BEST_RUN,
    TAG_BEST_VALUE,
    TAG_DIRECTION,
    TAG_OBJECTIVE,
    Search,
    best_trial,
    search_of,
    swept_keys,
)
from mpcil.tracking import KIND_ROW, TAG_KIND, TAG_ROW, Tracker, write_job_file, write_parent_file

CONF = Path(__file__).resolve().parent.parent / "conf"
OPTUNA = "hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper"
RATE = {"policy": "nnmpc", "algo": "sl", "action": "delta_rate", "budget": "smoke"}


def _compose(*overrides: str):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def _search(space: tuple[str, ...] = ("lookahead.d_la",), **over: str) -> Search:
    fields = dict(metric="cl_likelihood", direction="maximize", sweeper_direction="minimize")
    fields.update(over)
    return Search(sweeper="OptunaSweeper", space=space, **fields)  # type: ignore[arg-type]


def _trial(tracker: Tracker, row: str, d_la: float, cl: float, art: Path | None = None) -> str:
    """A FINISHED row run with ``cl_likelihood = cl`` (and Figure 3's artifacts in ``art``)."""
    run = tracker.start_run(row, {TAG_KIND: KIND_ROW, TAG_ROW: row})
    run.log_params({**RATE, "d_la": d_la, "row": row, "seed": 0})
    run.log_metrics({"cl_likelihood": cl, "srr": 10.0 + d_la})
    if art is not None:
        sigma = np.linspace(0.0, 100.0, 11)
        pd.DataFrame({"lap": 0, "sigma": sigma, "d": -0.5 + 0 * sigma, "lane_width": 3.5}).to_csv(
            art / "rollout.csv", index=False
        )
        pd.DataFrame({"sigma": sigma, "mean": -0.5 + 0 * sigma, "std": 0.2 + 0 * sigma}).to_csv(
            art / "human_band.csv", index=False
        )
        run.log_file(art / "rollout.csv")
        run.log_file(art / "human_band.csv")
    run.finish("FINISHED")
    return run.run_id


def _sweep(tmp_path: Path, uri: str, jobs: list[tuple[str, str, list[str]]]) -> tuple[dict, str]:
    """A sweep directory as a launch leaves it: the parent file and one record per job."""
    tracker = Tracker(uri, "search")
    parent = tracker.start_run("sweep", {TAG_KIND: "sweep"})
    sweep_dir = tmp_path / "sweep"
    write_parent_file(sweep_dir, parent.run_id, uri, "search")
    for num, (run_id, row, overrides) in enumerate(jobs):
        write_job_file(
            sweep_dir / str(num),
            job=num,
            overrides=overrides,
            row=row,
            label=row,
            run_id=run_id,
            status="FINISHED",
            reused=False,
            summary="",
        )
    return {"run_id": parent.run_id, "uri": uri, "experiment": "search"}, str(sweep_dir)


def test_swept_keys_are_the_sampled_ones() -> None:
    got = swept_keys(
        ["lookahead.d_la=interval(9,30)", "policy=nnmpc", "seed=0,1", "+experiment@_global_=a,b"]
    )
    assert got == ("lookahead.d_la", "seed", "experiment")
    # a sweeper's own syntax that is no Hydra override (bounds as a dict) is a swept key too
    assert swept_keys(["policy.lr={'lower': 1e-4, 'upper': 1e-2}", "seed=0"]) == ("policy.lr",)


def test_search_of_reads_the_sweeper_the_objective_and_the_space() -> None:
    assert search_of(_compose("experiment=table1")) is None  # Hydra's grid sweeper
    cfg = _compose("hydra/sweeper=optuna", "policy=nnmpc")
    # the primary config of `-m hydra/sweeper=optuna 'lookahead.d_la=interval(9,30)' ...`
    OmegaConf.update(cfg, "hydra.overrides.task", ["lookahead.d_la=interval(9,30)", "policy=nnmpc"])
    found = search_of(cfg)
    assert found == Search(
        "OptunaSweeper", "cl_likelihood", "maximize", "minimize", ("lookahead.d_la",)
    )
    assert found.negated and not found.rows_swept
    # the table1 preset's sweeper params sample the row presets
    rows = search_of(_compose("hydra/sweeper=optuna", "experiment=table1"))
    assert rows is not None and rows.rows_swept and rows.space == ("experiment",)
    # optuna's older search_space form: each of its keys is sampled
    cfg.hydra.sweeper.search_space = {"seed": {"type": "int", "low": 0, "high": 2}}
    later = search_of(cfg)
    assert later is not None and later.space == ("lookahead.d_la", "seed")
    srr = search_of(
        _compose("hydra/sweeper=optuna", "objective.metric=srr", "objective.direction=minimize")
    )
    assert srr is not None and srr.metric == "srr" and not srr.negated


def test_best_trial_is_the_true_signed_best_of_the_logged_metric(mlflow_uri: str) -> None:
    tracker = Tracker(mlflow_uri, "search")
    ids = [
        _trial(tracker, "nnmpc_sl_rate", d, cl) for d, cl in ((9.5, 0.4), (20.0, 1.3), (28.0, 0.9))
    ]
    jobs = [{"job": i, "run_id": r} for i, r in enumerate(ids)]
    best = best_trial(tracker, jobs, "cl_likelihood", "maximize")
    assert best is not None and (best.run_id, best.value, best.trials) == (ids[1], 1.3, 3)
    low = best_trial(tracker, jobs, "cl_likelihood", "minimize")
    assert low is not None and (low.run_id, low.value) == (ids[0], 0.4)
    srr = best_trial(tracker, jobs, "srr", "minimize")
    assert srr is not None and srr.run_id == ids[0] and srr.value == pytest.approx(19.5)
    assert best_trial(tracker, jobs, "off_road", "maximize") is None  # not logged by any
    with pytest.raises(ValueError, match="maximize, minimize"):
        best_trial(tracker, jobs, "cl_likelihood", "max")


def test_a_search_tags_its_best_trial_and_logs_no_table(
    mlflow_uri: str, tmp_path: Path, capsys
) -> None:
    tracker = Tracker(mlflow_uri, "search")
    ids = [_trial(tracker, "nnmpc_sl_rate", d, cl) for d, cl in ((12.5, 1.1), (25.0, 1.4))]
    info, sweep_dir = _sweep(
        tmp_path,
        mlflow_uri,
        [
            (ids[0], "nnmpc_sl_rate", ["lookahead.d_la=12.5", "policy=nnmpc"]),
            (ids[1], "nnmpc_sl_rate", ["lookahead.d_la=25.0", "policy=nnmpc"]),
        ],
    )
    earlier = _trial(tracker, "nnmpc_sl_rate", 30.0, 0.2)  # best of an earlier launch
    tracker.open_run(earlier).set_tags({TAG_BEST_OF: info["run_id"]})
    assert close_sweep(info, sweep_dir, search=_search()) == "FINISHED"
    out = capsys.readouterr().out
    parent = tracker.client.get_run(info["run_id"])
    assert parent.data.tags[TAG_BEST_RUN] == ids[1]
    assert float(parent.data.tags[TAG_BEST_VALUE]) == 1.4
    assert parent.data.tags[TAG_OBJECTIVE] == "cl_likelihood"
    assert parent.data.tags[TAG_DIRECTION] == "maximize"
    tags = tracker.client.get_run(ids[1]).data.tags
    assert tags[TAG_BEST_OF] == info["run_id"] and tags[TAG_OBJECTIVE] == "cl_likelihood"
    assert TAG_BEST_OF not in tracker.client.get_run(ids[0]).data.tags
    assert TAG_BEST_OF not in tracker.client.get_run(earlier).data.tags
    line = (
        f"mpcil: sweep parent run {info['run_id']}: best trial run {ids[1]} (job 1 nnmpc_sl_rate: "
        "lookahead.d_la=25.0): cl_likelihood = 1.4 (maximize, best of 2 trials; OptunaSweeper "
        "saw -1.4: it minimizes)"
    )
    assert line in out.splitlines()
    assert "no Table 1 or findings: the trials of a search over lookahead.d_la" in out
    assert tracker.client.list_artifacts(info["run_id"]) == []


def test_a_search_over_the_row_presets_keeps_table1(
    mlflow_uri: str, tmp_path: Path, capsys
) -> None:
    tracker = Tracker(mlflow_uri, "search")
    art = tmp_path / "art"
    art.mkdir()
    rows = ("row4_nnmpc_sl_rate", "row5_nnmpc_sl_rate_d9_72")
    ids = [_trial(tracker, row, 30.0, cl, art) for row, cl in zip(rows, (1.2, 1.3))]
    info, sweep_dir = _sweep(
        tmp_path, mlflow_uri, [(i, r, [f"+experiment@_global_={r}"]) for i, r in zip(ids, rows)]
    )
    assert close_sweep(info, sweep_dir, search=_search(space=("experiment",))) == "FINISHED"
    arts = {a.path for a in tracker.client.list_artifacts(info["run_id"])}
    assert {"table1.md", "table1.csv", "table1.json", "figure3.png"} <= arts
    assert tracker.client.get_run(info["run_id"]).data.tags[TAG_BEST_RUN] == ids[1]
    assert "no Table 1" not in capsys.readouterr().out
