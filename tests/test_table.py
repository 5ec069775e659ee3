"""Table 1 from synthetic MLflow runs: seed aggregation, paper values beside ours, formats."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _fixtures import TABLE1_ROWS

from mpcil import table
from mpcil.resources import PAPER_ROWS, paper_table1
from mpcil.tracking import KIND_REPORT, KIND_ROW, TAG_KIND, TAG_ROW, Tracker

METRIC_KEYS = [ours for ours, _ in table.METRICS]


def _metrics(**over: float) -> dict[str, float]:
    base = dict(
        ol_error_mean=0.5,
        ol_error_std=0.1,
        cl_likelihood=0.9,
        off_road=0.0,
        lateral_jerk_mean=0.1,
        lateral_jerk_std=0.2,
        lateral_deviation_mean=-0.5,
        lateral_deviation_std=0.3,
        srr=20.0,
    )
    base.update(over)
    return base


def _log_row(
    tracker: Tracker,
    row: str,
    params: dict,
    metrics: dict,
    status: str = "FINISHED",
    tmp: Path | None = None,
    d: np.ndarray | None = None,
) -> str:
    run = tracker.start_run(row, {TAG_KIND: KIND_ROW, TAG_ROW: row})
    run.log_params(params)
    run.log_metrics(metrics)
    if tmp is not None:
        sigma = np.linspace(0, 100, 11)
        pd.DataFrame(
            {
                "lap": 0,
                "sigma": sigma,
                "d": d if d is not None else -0.5 + 0 * sigma,
                "lane_width": 3.5,
            }
        ).to_csv(tmp / "rollout.csv", index=False)
        pd.DataFrame({"sigma": sigma, "mean": -0.5 + 0 * sigma, "std": 0.2 + 0 * sigma}).to_csv(
            tmp / "human_band.csv", index=False
        )
        run.log_file(tmp / "rollout.csv")
        run.log_file(tmp / "human_band.csv")
    run.finish(status)
    return run.run_id


MPC = {"policy": "mpc", "algo": "bc", "action": "delta", "d_la": 30.0, "budget": "paper"}
HUMAN = {"policy": "human", "algo": "none", "action": "delta", "d_la": 30.0, "budget": "paper"}
RATE = {"policy": "nnmpc", "algo": "sl", "action": "delta_rate", "d_la": 9.72, "budget": "paper"}


@pytest.fixture
def tracker(mlflow_uri: str) -> Tracker:
    return Tracker(mlflow_uri, "table")


def test_paper_table_resource() -> None:
    t = paper_table1()
    assert list(t.index) == list(PAPER_ROWS)
    assert t.loc["2", "cl_likelihood"] == 0.93 and t.loc["6", "d_mean"] == -153.85
    assert t.loc["human", "srr_per_min"] == 19.5 and math.isnan(t.loc["human", "ol_error_mean"])
    assert math.isnan(t.loc["1", "d_la_m"]) and t.loc["5", "d_la_m"] == 9.72
    assert set(table.PRESET_ROWS.values()) == set(PAPER_ROWS)


def test_seeds_are_aggregated_and_the_newest_run_per_seed_counts(tracker: Tracker) -> None:
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "0"}, _metrics(cl_likelihood=0.10))  # old
    time.sleep(0.01)
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "0"}, _metrics(cl_likelihood=0.80))
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "1"}, _metrics(cl_likelihood=0.90, srr=30))
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "2"}, _metrics(cl_likelihood=1.00, srr=40))
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "3"}, _metrics(cl_likelihood=5.0), "FAILED")
    _log_row(
        tracker,
        "human",
        {**HUMAN, "seed": "0"},
        _metrics(ol_error_mean=math.nan, ol_error_std=math.nan, cl_likelihood=1.2),
    )
    stats = table.aggregate(table.collect(tracker))
    assert [s.row for s in stats] == ["row2_mpc_bc", "human"]  # the paper's order
    mpc = stats[0]
    assert mpc.n_seeds == 3 and mpc.seeds == ["0", "1", "2"]
    assert mpc.mean["cl_likelihood"] == pytest.approx(0.9)
    assert mpc.std["cl_likelihood"] == pytest.approx(0.1)  # sample std (ddof=1)
    assert mpc.mean["srr"] == pytest.approx(30.0) and mpc.std["srr"] == pytest.approx(10.0)
    assert stats[1].n_seeds == 1 and stats[1].std["cl_likelihood"] == 0.0

    md = table.format_table(stats, "markdown").splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head[:5] == ["Row", "Policy", "Algorithm", "a", "d_la"]
    for group in ("OL", "CL", "Off-road", "j_y", "d", "SRR"):
        assert head.index(f"{group} (paper)") == head.index(group) + 1
    cells = dict(zip(head, (c.strip() for c in md[2].strip("|").split("|"))))
    assert cells["Policy"] == "MPC" and cells["Algorithm"] == "BC" and cells["d_la"] == "30"
    assert cells["CL"] == "0.90 ± 0.10" and cells["CL (paper)"] == "0.93"
    assert cells["OL"] == "0.50 ± 0.10 (±0.00)" and cells["OL (paper)"] == "0.66 ± 0.20"
    assert cells["d (paper)"] == "-0.58 ± 0.04" and cells["SRR (paper)"] == "52.90"
    assert cells["SRR"] == "30.00 ± 10.00" and cells["seeds"] == "3"
    human = dict(zip(head, (c.strip() for c in md[3].strip("|").split("|"))))
    assert human["OL"] == "/" and human["OL (paper)"] == "/" and human["CL"] == "1.20"
    assert human["Off-road"] == "0" and human["j_y (paper)"] == "0.09 ± 0.13"


def test_csv_and_latex(tracker: Tracker) -> None:
    _log_row(tracker, "row5_nnmpc_sl_rate_d9_72", {**RATE, "seed": "0"}, _metrics(off_road=2.0))
    _log_row(tracker, "my_custom_row", {**MPC, "seed": "0"}, _metrics())
    stats = table.aggregate(table.collect(tracker))
    assert [s.row for s in stats] == ["row5_nnmpc_sl_rate_d9_72", "my_custom_row"]
    frame = pd.read_csv(pd.io.common.StringIO(table.format_table(stats, "csv")))
    for _, paper in table.METRICS:
        assert {paper, f"{paper}_seed_std", f"{paper}_paper"} <= set(frame.columns)
    r5 = frame.iloc[0]
    assert r5["paper_row"] == 5 or str(r5["paper_row"]) == "5"
    assert r5["off_road_steps"] == 2.0 and r5["off_road_steps_paper"] == 2.0
    assert r5["cl_likelihood_paper"] == 0.48 and r5["d_std_paper"] == 0.76
    assert math.isnan(frame.iloc[1]["cl_likelihood_paper"])  # not a paper row
    tex = table.format_table(stats, "latex")
    assert tex.startswith(r"\begin{tabular}") and tex.rstrip().endswith(r"\end{tabular}")
    assert r"row5\_nnmpc\_sl\_rate\_d9\_72 & NN-MPC & SL & $\dot{\delta}$ & 9.72" in tex
    assert r"0.11 $\pm$ 0.02" in tex  # the paper's OL of row 5


def test_where_filters_and_missing_rows_are_named(tracker: Tracker) -> None:
    _log_row(tracker, "row2_mpc_bc", {**MPC, "seed": "0", "budget": "smoke"}, _metrics())
    _log_row(tracker, "human", {**HUMAN, "seed": "0"}, _metrics())
    recs = table.collect(tracker, where={"budget": "paper"})
    assert [r.row for r in recs] == ["human"]
    with pytest.raises(ValueError, match="row2_mpc_bc.*rows with runs: human"):
        table.aggregate(recs, rows=["row2_mpc_bc"])


def test_main_writes_table_and_figure_and_logs_a_report(
    tracker: Tracker, mlflow_uri: str, tmp_path: Path, capsys
) -> None:
    art = tmp_path / "art"
    art.mkdir()
    for row, d in [("row4_nnmpc_sl_rate", -0.4), ("row5_nnmpc_sl_rate_d9_72", -0.7)]:
        _log_row(
            tracker,
            row,
            {**RATE, "seed": "0"},
            _metrics(),
            tmp=art,
            d=d + 0.1 * np.sin(np.linspace(0, 6, 11)),
        )
    fig = tmp_path / "fig3.png"
    out = tmp_path / "table.md"
    argv = [
        "--experiment",
        "table",
        "--tracking-uri",
        mlflow_uri,
        "--figure",
        str(fig),
        "--output",
        str(out),
        "--log",
    ]
    assert table.main(argv) == 0
    text = capsys.readouterr().out
    assert "| row5_nnmpc_sl_rate_d9_72 | NN-MPC | SL | δ̇ | 9.72 |" in text
    assert out.read_text() == text
    assert fig.stat().st_size > 10_000 and fig.read_bytes()[:4] == b"\x89PNG"
    reports = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_REPORT}'")
    assert len(reports) == 1 and reports[0].info.status == "FINISHED"
    logged = {a.path for a in tracker.client.list_artifacts(reports[0].info.run_id)}
    assert logged == {"table1.md", "fig3.png"}
    # a second call reuses the report run; without --log nothing is written
    assert table.main(argv[:4] + ["--format", "csv", "--log"]) == 0
    assert len(tracker.search(f"tags.`{TAG_KIND}` = '{KIND_REPORT}'")) == 1
    n = tracker.run_count()
    assert table.main(argv[:4]) == 0 and tracker.run_count() == n


def test_main_errors_are_one_line(mlflow_uri: str, tmp_path: Path, capsys) -> None:
    assert table.main(["--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}"]) == 2
    assert capsys.readouterr().err.startswith(f"error: no MLflow store at {tmp_path / 'none.db'}")
    assert not (tmp_path / "none.db").exists()
    Tracker(mlflow_uri, "empty")
    assert table.main(["--experiment", "nope", "--tracking-uri", mlflow_uri]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no MLflow experiment 'nope'") and err.count("\n") == 1
    assert (
        table.main(["--experiment", "empty", "--tracking-uri", mlflow_uri, "--rows", "row1_nn_bc"])
        == 2
    )
    assert "no FINISHED runs for row(s) row1_nn_bc" in capsys.readouterr().err


def test_run_labels_read_as_table1() -> None:
    assert (
        table.run_label(
            {
                "row": "row6_nnmpc_sl_bc_rate_d9_72",
                "policy": "nnmpc",
                "algo": "sl_bc",
                "action": "delta_rate",
                "d_la": "9.72",
                "seed": "0",
            }
        )
        == "r6 NN-MPC SL+BC δ̇ 9.72"
    )
    assert (
        table.run_label(
            {
                "row": "row1_nn_bc",
                "policy": "nn",
                "algo": "bc",
                "action": "delta",
                "d_la": 30.0,
                "seed": 2,
            }
        )
        == "r1 NN BC δ s2"
    )
    assert table.run_label({"row": "human", "policy": "human", "algo": "none"}) == "rH Human"
    assert (
        table.run_label(
            {
                "row": "nnmpc_sl_delta_rate_d15",
                "policy": "nnmpc",
                "algo": "sl",
                "action": "delta_rate",
                "d_la": 15.0,
            }
        )
        == "NN-MPC SL δ̇ 15"
    )
    labels = {
        table.run_label({"row": r, **dict(zip(("policy", "algo", "action", "d_la"), spec))})
        for r, spec in [
            ("row4_nnmpc_sl_rate", ("nnmpc", "sl", "delta_rate", 30)),
            ("row5_nnmpc_sl_rate_d9_72", ("nnmpc", "sl", "delta_rate", 9.72)),
            ("row8_nnmpc_sl_sc_rate_d9_72", ("nnmpc", "sl_sc", "delta_rate", 9.72)),
        ]
    }
    assert len(labels) == 3 and all(len(x) <= 24 for x in labels)


PRESET_PARAMS = {**TABLE1_ROWS, "human": ("human", "none", "delta", 30.0)}


def _preset_params(row: str, seed: int = 0) -> dict:
    return {
        "row": row,
        "seed": seed,
        **dict(zip(("policy", "algo", "action", "d_la"), PRESET_PARAMS[row])),
    }


def test_run_names_sort_in_the_papers_order() -> None:
    """The MLflow UI's "Run Name" sort (SQL string order, binary or case-insensitive) lists the
    rows as the paper does, 1 to 8 then Human, each row's seeds together."""
    assert list(PRESET_PARAMS) == list(table.PRESET_ROWS)  # the paper's order
    named = {table.run_label(_preset_params(r, s)): r for r in PRESET_PARAMS for s in (0, 1, 2)}
    assert len(named) == 27
    for key in (None, str.lower):
        rows = [named[n] for n in sorted(named, key=key)]
        assert list(dict.fromkeys(rows)) == list(PRESET_PARAMS)


def test_budgets_plants_and_backends_are_never_mixed(tracker: Tracker, capsys) -> None:
    # before: smoke and paper runs of a row were averaged together without a word
    _log_row(
        tracker,
        "row2_mpc_bc",
        {**MPC, "seed": "0", "budget": "paper", "plant": "pacejka", "backend": "qp"},
        _metrics(cl_likelihood=0.9),
    )
    _log_row(
        tracker,
        "row2_mpc_bc",
        {**MPC, "seed": "0", "budget": "paper", "plant": "pacejka", "backend": "casadi"},
        _metrics(cl_likelihood=0.8),
    )
    _log_row(
        tracker,
        "human",
        {**HUMAN, "seed": "0", "budget": "paper", "plant": "pacejka", "backend": "none"},
        _metrics(),
    )
    time.sleep(0.01)
    _log_row(
        tracker,
        "row2_mpc_bc",
        {**MPC, "seed": "0", "budget": "smoke", "plant": "pacejka", "backend": "qp"},
        _metrics(cl_likelihood=0.1),
    )
    found = table.groups(table.collect(tracker))
    assert sorted(found) == [
        ("paper", "pacejka", "casadi"),
        ("paper", "pacejka", "qp"),
        ("smoke", "pacejka", "qp"),
    ]
    assert {r.row for r in found[("paper", "pacejka", "qp")]} == {"row2_mpc_bc", "human"}
    uri = tracker.uri
    assert table.main(["--experiment", "table", "--tracking-uri", uri, "--format", "csv"]) == 0
    out, err = capsys.readouterr()
    frame = pd.read_csv(pd.io.common.StringIO(out))
    assert list(frame["row"]) == ["row2_mpc_bc"] and frame["cl_likelihood"][0] == 0.1
    assert err.startswith("mpcil.table: budget=smoke plant=pacejka backend=qp: 1 row(s)")
    assert "budget=paper plant=pacejka backend=casadi (2 runs)" in err and "--where" in err
    assert (
        table.main(
            [
                "--experiment",
                "table",
                "--tracking-uri",
                uri,
                "--format",
                "csv",
                "--where",
                "budget=paper",
                "--where",
                "backend=casadi",
            ]
        )
        == 0
    )
    out, err = capsys.readouterr()
    frame = pd.read_csv(pd.io.common.StringIO(out))
    assert list(frame["row"]) == ["row2_mpc_bc", "human"] and frame["cl_likelihood"][0] == 0.8
    assert "Other groups" not in err


def test_log_to_parent_holds_table1_and_figure3(tracker: Tracker, tmp_path: Path) -> None:
    art = tmp_path / "art"
    art.mkdir()
    ids = [
        _log_row(tracker, row, {**RATE, "seed": "0"}, _metrics(), tmp=art)
        for row in ("row4_nnmpc_sl_rate", "row5_nnmpc_sl_rate_d9_72")
    ]
    parent = tracker.start_run("sweep")
    text = table.log_to_parent(tracker, parent.run_id, ids)
    assert text == "logged table1.html/.md/.csv/.json (2 rows), figure3.png"
    arts = {a.path for a in tracker.client.list_artifacts(parent.run_id)}
    assert arts == {"table1.html", "table1.md", "table1.csv", "table1.json", "figure3.png"}
    md = Path(tracker.client.download_artifacts(parent.run_id, "table1.md", str(tmp_path)))
    assert "| row5_nnmpc_sl_rate_d9_72 | NN-MPC | SL | δ̇ | 9.72 |" in md.read_text()
    page = Path(tracker.client.download_artifacts(parent.run_id, "table1.html", str(tmp_path)))
    assert "<caption>budget=paper plant=? backend=none: 2 row(s) from 2 run(s)</caption>" in (
        page.read_text()
    )


def _html_rows(page: str) -> list[list[str]]:
    """The body rows of an HTML table as the text of their cells (unescaped)."""
    import html
    import re

    body = page.split("<tbody>", 1)[1].split("</tbody>", 1)[0]
    return [
        [html.unescape(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", tr)]
        for tr in re.findall(r"<tr>(.*?)</tr>", body)
    ]


def test_the_html_table_is_the_markdown_table_beside_the_paper_in_the_papers_order(
    tracker: Tracker,
) -> None:
    """table1.html: every row in the paper's order (whatever the order of the runs), the
    Markdown table's rounded cells, and the paper's value beside each of ours."""
    ids = [
        _log_row(tracker, r, {**_preset_params(r), "budget": "paper"}, _metrics(srr=21.23456))
        for r in reversed(list(PRESET_PARAMS))
    ]
    stats = table.aggregate([table.record_of(tracker.client.get_run(i)) for i in ids])
    page = table.format_table(stats, "html")
    assert page.startswith("<!DOCTYPE html>") and page.count("<table>") == 1
    assert page.count(">ours</th>") == page.count('class="paper">paper</th>') == 6
    md_rows = [
        [c.strip() for c in line.strip("|").split(" | ")]
        for line in table.format_table(stats, "markdown").splitlines()[2:]
    ]
    got = _html_rows(page)
    labels = {r: k for r, k in table.PRESET_ROWS.items()}
    assert [row[0] for row in got] == [
        "Human" if labels[r] == "human" else labels[r] for r in PRESET_PARAMS
    ]
    for row, md, key in zip(got, md_rows, PRESET_PARAMS):
        assert row[1:] == md[1:], key  # the same rounded cells, ours beside the paper's
        assert f'title="{key}"' in page
    srr_ours, srr_paper = got[0][-3], got[0][-2]
    assert srr_ours == "21.23" and srr_paper == "28.33"  # rounded; paper row 1's SRR
    paper = paper_table1()
    assert got[4][8] == f"{paper.loc['5', 'cl_likelihood']:.2f}"  # row 5's CL (paper)


def test_a_store_refusing_writes_still_prints_the_table(
    tracker: Tracker, mlflow_uri: str, monkeypatch, capsys
) -> None:
    """Before: ``mpcil.table`` crashed writing its report run and printed no table."""
    import sqlite3

    _log_row(tracker, "human", {**HUMAN, "seed": "0"}, _metrics())

    def refuse(*args, **kwargs):
        raise sqlite3.OperationalError("attempt to write a readonly database")

    monkeypatch.setattr(Tracker, "start_run", refuse)
    monkeypatch.setattr(Tracker, "set_status", refuse)
    assert table.main(["--tracking-uri", mlflow_uri, "--experiment", "table", "--log"]) == 0
    out, err = capsys.readouterr()
    assert "| human | Human |" in out
    assert "warning: the report run was not logged (attempt to write a readonly database)" in err


def test_a_read_only_store_file_still_prints_the_table(
    tracker: Tracker, mlflow_uri: str, tmp_path: Path
) -> None:
    import os
    import shutil
    import subprocess
    import sys

    if os.geteuid() == 0:
        pytest.skip(
            "root ignores file modes, so a read-only store cannot be made here; "
            "test_a_store_refusing_writes_still_prints_the_table covers the logic"
        )
    _log_row(tracker, "human", {**HUMAN, "seed": "0"}, _metrics())
    ro = tmp_path / "ro"
    ro.mkdir()
    db = ro / "mlflow.db"
    shutil.copyfile(mlflow_uri[len("sqlite:///") :], db)
    db.chmod(0o444)
    ro.chmod(0o555)
    env = {**os.environ, "PYTHONPATH": str(Path(table.__file__).resolve().parents[1])}
    try:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mpcil.table",
                "--tracking-uri",
                f"sqlite:///{db}",
                "--experiment",
                "table",
                "--log",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
            cwd=ro,
        )
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| human | Human |" in proc.stdout
    assert "warning: the report run was not logged" in proc.stderr
    assert "Traceback" not in proc.stderr


FIGURE_ROWS = {  # row -> its params and the d of its lap
    "row4_nnmpc_sl_rate": ({**RATE, "d_la": 30.0}, -0.3),
    "row5_nnmpc_sl_rate_d9_72": (RATE, -0.5),
    "row8_nnmpc_sl_sc_rate_d9_72": ({**RATE, "algo": "sl_sc"}, -0.7),
}


def _figure_store(tracker: Tracker, tmp_path: Path) -> dict[str, np.ndarray]:
    """Rows 4, 5 and 8 (a d of their own each) and the Human row; returns each row's d."""
    art = tmp_path / "art"
    art.mkdir(exist_ok=True)
    ds = {}
    for i, (row, (params, level)) in enumerate(FIGURE_ROWS.items()):
        ds[row] = level + 0.1 * np.sin(np.linspace(0, 6, 11) + i)
        _log_row(
            tracker,
            row,
            {**params, "seed": "0"},
            _metrics(cl_likelihood=1.0 + i / 10),
            tmp=art,
            d=ds[row],
        )
    _log_row(tracker, "human", {**HUMAN, "seed": "0"}, _metrics(), tmp=art)
    return ds


def _band_limits(ax) -> list[tuple[float, float]]:
    """(min, max) of d of every human band (``fill_between``) on ``ax``."""
    from mpcil.report.figures import BAND_LABEL

    out = []
    for coll in ax.collections:
        if coll.get_label() == BAND_LABEL:
            y = np.concatenate([p.vertices[:, 1] for p in coll.get_paths()])
            out.append((float(y.min()), float(y.max())))
    return out


def test_figure3_is_one_panel_per_row_with_the_band_and_its_curve(
    tracker: Tracker, tmp_path: Path
) -> None:
    import matplotlib.pyplot as plt

    ds = _figure_store(tracker, tmp_path)
    stats = {st.row: st for st in table.aggregate(table.collect(tracker))}
    fig = table.figure3(tracker, list(stats.values()))  # default rows: 4, 5 and 8
    assert len(fig.axes) == 3
    labels = [table.figure_label(stats[row]) for row in FIGURE_ROWS]
    assert labels[0] == r"row 4: NN-MPC SL $\dot{\delta}$, $d_{la}$ = 30 m (CL 1.00)"
    assert labels[2] == r"row 8: NN-MPC SL+SC $\dot{\delta}$, $d_{la}$ = 9.72 m (CL 1.20)"
    for ax, row, label in zip(fig.axes, FIGURE_ROWS, labels):
        assert ax.get_title(loc="left") == label
        assert _band_limits(ax) == [pytest.approx((-0.9, -0.1))]  # mean -0.5 ± 2 x 0.2
        curves = [line for line in ax.get_lines() if line.get_label() in labels]
        assert [line.get_label() for line in curves] == [label]  # its row's curve, only
        np.testing.assert_allclose(curves[0].get_ydata(), ds[row])
        np.testing.assert_allclose(curves[0].get_xdata(), np.linspace(0, 100, 11))
    top, *rest = fig.axes
    assert all(top.get_shared_x_axes().joined(top, ax) for ax in rest)  # sigma on x
    assert all(top.get_shared_y_axes().joined(top, ax) for ax in rest)  # d on y
    assert [ax.get_xlabel() for ax in fig.axes] == ["", "", r"arc length $\sigma$ (m)"]
    plt.close(fig)


def test_figure_rows_choose_the_panels(
    tracker: Tracker, mlflow_uri: str, tmp_path: Path, monkeypatch
) -> None:
    from matplotlib.figure import Figure

    _figure_store(tracker, tmp_path)
    saved: list[Figure] = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: saved.append(self))
    rows = ["row8_nnmpc_sl_sc_rate_d9_72", "row4_nnmpc_sl_rate"]
    argv = ["--experiment", "table", "--tracking-uri", mlflow_uri, "--figure", "f.png"]
    assert table.main([*argv, "--figure-rows", *rows]) == 0
    titles = [ax.get_title(loc="left") for ax in saved[0].axes]
    assert [t.split(":")[0] for t in titles] == ["row 8", "row 4"]
    assert all(_band_limits(ax) for ax in saved[0].axes)
    assert table.main([*argv, "--figure-rows", "row9_nn_dagger"]) == 2  # no such runs
