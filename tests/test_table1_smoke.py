"""The whole of Table 1 as one sweep at ``budget=smoke``: one parent run, nine finished children,
and ``python -m mpcil.table`` with the paper's columns beside ours (issue: Table 1 as one sweep).
The sweep is a real launch; the table app is then called in this process (``mpcil.table.main``:
its command line as a subprocess is checked in test_stores.py).
"""

from __future__ import annotations

import csv
import io
import subprocess
from html import escape
from pathlib import Path

import pytest
from _params import duplicates, targets

from mpcil.resources import paper_table1
from mpcil.table import PRESET_ROWS
from mpcil.table import main as table_main
from mpcil.tracking import TAG_KIND, TAG_PARENT, TAG_ROW, Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)

ROWS = {
    "row1_nn_bc",
    "row2_mpc_bc",
    "row3_nnmpc_sl",
    "row4_nnmpc_sl_rate",
    "row5_nnmpc_sl_rate_d9_72",
    "row6_nnmpc_sl_bc_rate_d9_72",
    "row7_nn_bc_sc",
    "row8_nnmpc_sl_sc_rate_d9_72",
    "human",
}


def test_table1_smoke_sweep_leaves_a_parent_nine_children_and_the_table(
    python, python_env, workdir, mlflow_uri, capsys
):
    sweep = subprocess.run(
        [
            python,
            "-m",
            "mpcil.run",
            "-m",
            "experiment=table1",
            "budget=smoke",
            "demos.n_laps=4",
            "progress=false",
            f"tracking.uri={mlflow_uri}",
            "tracking.experiment=t1",
            f"hydra.sweep.dir={workdir / 'ms'}",
        ],
        cwd=workdir,
        env=python_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    # the sweep ends saying how to see its results (the store is the launch directory's own)
    assert mlflow_uri == f"sqlite:///{workdir / 'mlflow.db'}"
    assert sweep.stdout.strip().splitlines()[-2:] == [
        "mpcil: the table: python -m mpcil.table --experiment t1",
        "mpcil: the runs: mlflow ui --backend-store-uri sqlite:///mlflow.db",
    ]

    tracker = Tracker(mlflow_uri, "t1", create=False)
    runs = tracker.search()
    parents = [r for r in runs if r.data.tags.get(TAG_KIND) == "sweep"]
    # and where Table 1 opens in the UI (model-training mode), one click away
    page = next(x for x in sweep.stdout.splitlines() if x.startswith("mpcil: Table 1 in the"))
    assert page == (
        "mpcil: Table 1 in the MLflow UI: http://127.0.0.1:5000/#/experiments/"
        f"{tracker.experiment_id}/runs/{parents[0].info.run_id}/artifacts/table1.html"
        "?workflowType=machine_learning"
    )
    children = [r for r in runs if r.data.tags.get(TAG_KIND) == "row"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert {r.data.tags[TAG_ROW] for r in children} == ROWS and len(children) == 9
    # short, distinct names that read as Table 1 (not cut to "row6_nnmpc_sl...")
    names = {r.data.tags[TAG_ROW]: r.info.run_name for r in children}
    assert names["row6_nnmpc_sl_bc_rate_d9_72"] == "r6 NN-MPC SL+BC δ̇ 9.72"
    assert names["row1_nn_bc"] == "r1 NN BC δ" and names["human"] == "rH Human"
    assert len(set(names.values())) == 9
    # the UI's "Run Name" sort (the store's order_by, as the UI asks it) is the paper's order
    by_name = tracker.search(
        f"tags.`{TAG_PARENT}` = '{parents[0].info.run_id}'",
        order_by=["tags.`mlflow.runName` ASC"],
    )
    assert [r.data.tags[TAG_ROW] for r in by_name] == list(PRESET_ROWS)
    # the parent holds Table 1 (HTML, Markdown, CSV, mlflow.log_table) and Figure 3
    parent_id = parents[0].info.run_id
    parent_arts = {a.path for a in tracker.client.list_artifacts(parent_id)}
    assert {"table1.html", "table1.md", "table1.csv", "table1.json", "figure3.png"} <= parent_arts
    html = Path(tracker.client.download_artifacts(parent_id, "table1.html", str(workdir)))
    md = Path(tracker.client.download_artifacts(parent_id, "table1.md", str(workdir)))
    page, md_rows = html.read_text(), md.read_text().splitlines()[2:]
    at = [page.index(f'title="{row}"') for row in PRESET_ROWS]
    assert at == sorted(at)  # every row, in the paper's order
    for line, row in zip(md_rows, PRESET_ROWS):
        assert line.startswith(f"| {row} |")
        for cell in line.strip("|").split(" | ")[1:]:  # the Markdown table's rounded cells
            assert f">{escape(cell.strip(), quote=False)}</td>" in page or not cell.strip()
    assert page.count('class="paper">paper</th>') == 6
    # the experiment: model training, described with a link to that page
    exp = tracker.client.get_experiment(tracker.experiment_id)
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    assert (
        f"runs/{parent_id}/artifacts/table1.html?workflowType=machine_learning"
        in (exp.tags["mlflow.note.content"])
    )
    assert all(r.info.status == "FINISHED" for r in children)
    assert all(r.data.tags[TAG_PARENT] == parents[0].info.run_id for r in children)
    for r in children:
        assert {
            "cl_likelihood",
            "off_road",
            "lateral_jerk_mean",
            "lateral_deviation_mean",
            "srr",
        } <= set(r.data.metrics), r.info.run_name
        assert not any(k.startswith("time_") for k in r.data.metrics)  # timers under time/
        assert targets(r.data.params) == [] and duplicates(r.data.params) == [], r.info.run_name
    learned = {
        r.data.tags[TAG_ROW]: {k for k in r.data.metrics if k.startswith("learned/")}
        for r in children
    }
    assert learned["row2_mpc_bc"] == {
        "learned/log_W_d",
        "learned/log_W_phi",
        "learned/log_W_u",
        "learned/d_bar",
    }
    assert learned["row4_nnmpc_sl_rate"] == {"learned/log_W_u"} and not learned["row1_nn_bc"]

    capsys.readouterr()
    code = table_main(
        ["--format", "csv", "--tracking-uri", mlflow_uri, "--experiment", "t1", "--no-log"]
    )
    table = capsys.readouterr()
    assert code == 0, table.err[-3000:]
    rows = list(csv.DictReader(io.StringIO(table.out)))
    assert {r["row"] for r in rows} == ROWS
    paper = paper_table1()
    for r in rows:
        assert r["cl_likelihood_paper"] != "" and r["srr_per_min_paper"] != ""
        key = "human" if r["row"] == "human" else r["paper_row"]
        assert float(r["cl_likelihood_paper"]) == float(paper.loc[key, "cl_likelihood"])
        assert float(r["cl_likelihood"]) >= 0.0
