"""The whole of Table 1 as one sweep at ``budget=smoke``, then the findings over a second sweep.

1. ``experiment=table1``: one parent run, nine finished children, and ``python -m mpcil.table``
   with the paper's columns beside ours. The sweep is a real launch; the table app is then
   called in this process (``mpcil.table.main``: its command line as a subprocess is checked in
   test_stores.py).
2. Rows 1, 2 and the Human row over training seeds 0 and 1 in the same store: the seed-0 jobs
   are the first sweep's runs (reused), the seed-1 jobs run in this process. The sweep's parent
   holds the findings report when it ends, and ``python -m mpcil.findings`` prints a verdict
   with numbers for every claim (docs/findings.md): two runs per row are too few for a verdict
   at the default level, every clause's effect and count printed; at level 0.5 (2 runs needed)
   F1 and F2 are decided on their numbers; the claims on rows with one run or none are
   undetermined for that reason.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
from html import escape
from pathlib import Path

import pytest
from _app import run_main
from _params import duplicates, targets
from conftest import app_env

from mpcil.findings import main as findings_main
from mpcil.report.findings_rules import FINDINGS, UNDETERMINED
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


@pytest.fixture(scope="module")
def table1_sweep(tmp_path_factory, mpcil_cache, _empty_mlflow_db):
    """``python -m mpcil.run -m experiment=table1 budget=smoke`` in a fresh launch directory,
    its store the directory's own SQLite file: (the finished process, the directory, the URI)."""
    workdir = tmp_path_factory.mktemp("table1")
    shutil.copyfile(_empty_mlflow_db, workdir / "mlflow.db")
    env = {k: v for k, v in app_env(mpcil_cache).items() if k != "MLFLOW_TRACKING_URI"}
    sweep = subprocess.run(
        [
            sys.executable,
            "-m",
            "mpcil.run",
            "-m",
            "experiment=table1",
            "budget=smoke",
            "demos.n_laps=4",
            "progress=false",
            "tracking.experiment=t1",
            f"hydra.sweep.dir={workdir / 'ms'}",
        ],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return sweep, workdir, f"sqlite:///{workdir / 'mlflow.db'}"


def test_table1_smoke_sweep_leaves_a_parent_nine_children_and_the_table(table1_sweep, capsys):
    sweep, workdir, mlflow_uri = table1_sweep
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    # the sweep ends saying how to see its results (the store is the launch directory's own)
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


def _main(capsys, main, *args):
    """An app's ``main(argv)`` in this process (its start-up paid by the first launch)."""
    capsys.readouterr()
    assert main(list(args)) == 0
    return capsys.readouterr()


def test_a_second_sweep_logs_its_findings_and_the_app_prints_a_verdict_per_claim(
    table1_sweep, monkeypatch, capsys
):
    first, workdir, mlflow_uri = table1_sweep
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    monkeypatch.chdir(workdir)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    import mpcil.run

    capsys.readouterr()
    args = ["-m", "+experiment@_global_=row1_nn_bc,row2_mpc_bc,human", "seed=0,1"]
    args += ["budget=smoke", "demos.n_laps=4", "progress=false", "tracking.experiment=t1"]
    code = run_main(mpcil.run.main, "mpcil.run", [*args, f"hydra.sweep.dir={workdir / 'ms2'}"])
    sweep = capsys.readouterr()
    assert code == 0, sweep.out[-3000:] + sweep.err[-3000:]
    assert sweep.out.count(": reused run ") == 3  # seed 0 of each row: the first sweep's runs
    logged = f"findings logged findings.html/.md/.json and {len(FINDINGS)} forest plot(s) in"
    assert f"{logged} findings/ (1 condition(s):" in sweep.out, sweep.out + sweep.err
    tracker = Tracker(mlflow_uri, "t1", create=False)
    parent = max(
        (r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "sweep"),
        key=lambda r: r.info.start_time,
    )
    arts = {a.path for a in tracker.client.list_artifacts(parent.info.run_id)}
    assert {"findings.html", "findings.md", "findings.json", "table1.html", "table1.md"} <= arts
    plots = {a.path for a in tracker.client.list_artifacts(parent.info.run_id, "findings")}
    assert {f"findings/forest_{f.key}.png" for f in FINDINGS} == plots
    page = tracker.client.download_artifacts(parent.info.run_id, "findings.html", str(workdir))
    html = Path(page).read_text()
    assert all(f"<h3>{f.key}: " in html for f in FINDINGS) and "<td" in html
    path = tracker.client.download_artifacts(parent.info.run_id, "findings.json", str(workdir))
    logged = json.loads(Path(path).read_text())
    assert len(logged["run_ids"]) == 6
    assert [f["key"] for f in logged["conditions"][0]["findings"]] == [f.key for f in FINDINGS]

    opts = ["--tracking-uri", mlflow_uri, "--experiment", "t1", "--resamples", "999"]
    shown = subprocess.run(  # the app as a user launches it; then its main() in this process
        [sys.executable, "-m", "mpcil.findings", *opts],
        cwd=workdir,
        env=app_env(Path(os.environ["MPCIL_CACHE"])),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert shown.returncode == 0, shown.stdout[-3000:] + shown.stderr[-3000:]
    text = shown.stdout
    for f in FINDINGS:
        assert f"\n{f.key} [" in text and f.claim in text
    assert "design: training seeds {0, 1} x demonstration seeds {0}" in text
    data = json.loads(_main(capsys, findings_main, *opts, "--format", "json").out)
    found = {f["key"]: f for f in data["conditions"][0]["findings"]}
    for key in ("F1", "F2"):  # two runs: effects printed, too few for a verdict at 0.95
        for clause in found[key]["clauses"]:
            assert clause["seeds"] == ["0/0", "1/0"] and clause["n"] == 2, clause
            assert clause["verdict"] == UNDETERMINED and clause["effect"] is not None
            assert clause["why"].startswith("2 run(s), at least 6 needed"), clause
    for key in ("F3", "F4", "F5", "F6", "F7"):  # rows 3-8: the first sweep's seed 0 only
        assert found[key]["verdict"] == UNDETERMINED
        for clause in found[key]["clauses"]:  # row 10 (SC alone) is not a Table 1 row
            assert clause["verdict"] == UNDETERMINED, clause
            assert (
                clause["why"].startswith("1 run(s), at least 6 needed")
                or "no FINISHED runs of row10_nnmpc_sc_rate_d9_72" in clause["why"]
            ), clause
    assert all("1 run(s)" in found[key]["why"] for key in ("F3", "F4", "F7"))
    assert "no FINISHED runs of" in found["Q1"]["why"]  # DAgger (row 9) never ran
    human = found["F3"]["clauses"][2]  # |SRR - SRR(human)| reads the human row's numbers
    assert human["verdict"] == UNDETERMINED
    # at level 0.5 two runs are enough (0.5 ** 2 <= 0.25): decided on two runs of numbers
    half = json.loads(_main(capsys, findings_main, *opts, "--format", "json", "--level", "0.5").out)
    for clause in half["conditions"][0]["findings"][1]["clauses"]:  # F2, whatever 2 epochs learn
        assert (
            clause["verdict"] != UNDETERMINED
            or "contains 0" in clause["why"]
            or ("not only 0" in clause["why"])
        ), clause
    one = json.loads(
        _main(capsys, findings_main, *opts, "--format", "json", "--where", "seed=0").out
    )
    f1 = one["conditions"][0]["findings"][0]
    assert f1["verdict"] == UNDETERMINED and "1 run(s), at least 6 needed" in f1["why"]
    # --sweep rereads the sweep's runs and logs the report to its parent again
    again = _main(capsys, findings_main, *opts, "--sweep", "latest", "--format", "markdown")
    assert "# Findings" in again.out and parent.info.run_id in again.err
    table = _main(
        capsys,
        table_main,
        "--tracking-uri",
        mlflow_uri,
        "--experiment",
        "t1",
        "--format",
        "csv",
        "--where",
        "seed=1",
    )
    assert table.out.count("\n") == 4  # header + rows 1, 2, human (the second sweep's seed)
