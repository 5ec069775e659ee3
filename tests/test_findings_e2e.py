"""End to end at budget=smoke: a sweep's parent run holds the findings report when the sweep
ends, and ``python -m mpcil.findings`` prints a verdict with numbers for every claim
(docs/findings.md). Rows 1, 2 and the Human row over two seeds: F1 and F2 are decided on their numbers,
the claims on rows this sweep did not run are undetermined for that reason."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from mpcil.findings import main as findings_main
from mpcil.report.findings_rules import FINDINGS, HOLDS, UNDETERMINED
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
    assert "findings logged findings.html/.md/.json (1 condition(s):" in sweep.stdout
    tracker = Tracker(mlflow_uri, "f", create=False)
    parent = next(r for r in tracker.search() if r.data.tags.get(TAG_KIND) == "sweep")
    arts = {a.path for a in tracker.client.list_artifacts(parent.info.run_id)}
    assert {"findings.html", "findings.md", "findings.json", "table1.html", "table1.md"} <= arts
    page = tracker.client.download_artifacts(parent.info.run_id, "findings.html", str(workdir))
    html = Path(page).read_text()
    assert all(f"<h3>{f.key}: " in html for f in FINDINGS) and "<td" in html
    path = tracker.client.download_artifacts(parent.info.run_id, "findings.json", str(workdir))
    logged = json.loads(Path(path).read_text())
    assert len(logged["run_ids"]) == 6
    assert [f["key"] for f in logged["conditions"][0]["findings"]] == [f.key for f in FINDINGS]

    base = ["mpcil.findings", "--tracking-uri", mlflow_uri, "--experiment", "f", "--min-seeds", "2"]
    text = _run(python, python_env, workdir, *base).stdout  # the app, as a user launches it
    opts = base[1:]
    for f in FINDINGS:
        assert f"\n{f.key} [" in text and f.claim in text
    data = json.loads(_main(capsys, findings_main, *opts, "--format", "json").out)
    found = {f["key"]: f for f in data["conditions"][0]["findings"]}
    for key in ("F1", "F2"):  # decided on two seeds of numbers (whatever two epochs learn)
        for clause in found[key]["clauses"]:
            assert clause["seeds"] == ["0/0", "1/0"], clause
            assert clause["verdict"] != UNDETERMINED or "straddle" in clause["why"], clause
    for key in ("F3", "F4", "F5", "F6", "F7", "Q1"):
        assert found[key]["verdict"] == UNDETERMINED and "no FINISHED runs of" in found[key]["why"]
    human = found["F3"]["clauses"][2]  # |SRR - SRR(human)| reads the human row's numbers
    assert human["verdict"] == UNDETERMINED
    # one seed is too few by default, enough with --min-seeds 1
    one = json.loads(
        _main(capsys, findings_main, *opts, "--format", "json", "--where", "seed=0").out
    )
    f1 = one["conditions"][0]["findings"][0]
    assert f1["verdict"] == UNDETERMINED and "at least 2 needed" in f1["why"]
    one = json.loads(
        _main(
            capsys,
            findings_main,
            *opts,
            "--format",
            "json",
            "--where",
            "seed=0",
            "--min-seeds",
            "1",
        ).out
    )
    assert one["conditions"][0]["findings"][1]["verdict"] in (HOLDS, "fails")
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
