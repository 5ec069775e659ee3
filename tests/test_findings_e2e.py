"""End to end at budget=smoke: a sweep's parent run holds the findings report when the sweep
ends, and ``python -m mpcil.findings`` prints a verdict with numbers for every claim
(docs/findings.md). Rows 1, 2 and the Human row over two seeds: too few runs for a verdict at the
default level, every clause's effect and count printed; at level 0.5 (2 runs needed) F1 and F2
are decided on their numbers. The claims on rows this sweep did not run are undetermined for
that reason."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from mpcil.findings import main as findings_main
from mpcil.report.findings_rules import FINDINGS, UNDETERMINED
from mpcil.table import main as table_main
from mpcil.tracking import TAG_KIND, Tracker

pytestmark = pytest.mark.slow  # launches of the app (conftest orders these first)


def _run(python, env, cwd, *args, timeout=600):
    proc = subprocess.run(
        [python, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _main(capsys, main, *args):
    """The same app in this process (its start-up already paid by the first launch)."""
    capsys.readouterr()
    assert main(list(args)) == 0
    return capsys.readouterr()


def test_a_smoke_sweep_logs_its_findings_and_the_app_prints_a_verdict_per_claim(
    python, python_env, workdir, mlflow_uri, capsys
):
    sweep = _run(
        python,
        python_env,
        workdir,
        "mpcil.run",
        "-m",
        "+experiment@_global_=row1_nn_bc,row2_mpc_bc,human",
        "seed=0,1",
        "budget=smoke",
        "demos.n_laps=4",
        "progress=false",
        f"tracking.uri={mlflow_uri}",
        "tracking.experiment=f",
        f"hydra.sweep.dir={workdir / 'ms'}",
    )
    logged = f"findings logged findings.html/.md/.json and {len(FINDINGS)} forest plot(s) in"
    assert f"{logged} findings/ (1 condition(s):" in sweep.stdout, sweep.stdout + sweep.stderr
    tracker = Tracker(mlflow_uri, "f", create=False)
    parent = next(r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "sweep")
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

    base = ["mpcil.findings", "--tracking-uri", mlflow_uri, "--experiment", "f"]
    base += ["--resamples", "999"]
    text = _run(python, python_env, workdir, *base).stdout  # the app, as a user launches it
    opts = base[1:]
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
    for key in ("F3", "F4", "F5", "F6", "F7", "Q1"):
        assert found[key]["verdict"] == UNDETERMINED and "no FINISHED runs of" in found[key]["why"]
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
        "f",
        "--format",
        "csv",
        "--where",
        "condition=baseline",
    )
    assert table.out.count("\n") == 4  # header + rows 1, 2, human
