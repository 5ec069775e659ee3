"""The sweep's way in from the MLflow UI: the experiment's and the parent's descriptions link to
Table 1, the findings, Figure 3 and the rows sorted by name (the paper's order), in the UI's
model-training mode; a description someone else wrote is kept."""

from __future__ import annotations

from urllib.parse import parse_qs, unquote, urlsplit

from mpcil.report.mlflow_ui import (
    RUN_NAME_ORDER,
    TAG_NOTE,
    TAG_OWN_NOTE,
    artifact_link,
    describe_sweep,
    note_digest,
    runs_link,
    table1_page,
    ui_page,
)
from mpcil.tracking import KIND_SWEEP, TAG_KIND, TAG_PARENT, Tracker


def _links(text: str) -> dict[str, str]:
    import re

    return dict(re.findall(r"\[([^\]]+)\]\(([^)]+)\)", text))


def test_links_open_the_model_training_view_sorted_by_run_name() -> None:
    link = runs_link("7", "tags.`mlflow.parentRunId` = 'abc'")
    path, query = link.split("?", 1)
    assert path == "#/experiments/7/runs"
    got = {k: v[0] for k, v in parse_qs(query).items()}
    assert got == {
        "workflowType": "machine_learning",
        "searchFilter": "tags.`mlflow.parentRunId` = 'abc'",
        "orderByKey": RUN_NAME_ORDER,
        "orderByAsc": "true",
    }
    art = artifact_link("7", "abc", "table1.html")
    assert urlsplit(art).path == "" and art.startswith("#/experiments/7/runs/abc/artifacts/")
    assert unquote(art.split("/artifacts/", 1)[1]) == "table1.html?workflowType=machine_learning"


def test_a_finished_sweep_is_described_with_links_and_a_users_text_is_kept(
    mlflow_uri: str, tmp_path
) -> None:
    tracker = Tracker(mlflow_uri, "ui")
    parent = tracker.start_run("sweep experiment=table1", {TAG_KIND: KIND_SWEEP})
    for name in ("table1.html", "table1.md", "findings.html", "figure3.png"):
        (tmp_path / name).write_text("x")
        parent.log_file(tmp_path / name)
    assert describe_sweep(tracker, parent.run_id) == ["experiment", "parent run"]
    exp = tracker.client.get_experiment(tracker.experiment_id)
    note = exp.tags[TAG_NOTE]
    assert exp.tags[TAG_OWN_NOTE] == note_digest(note) and len(note_digest(note)) == 16
    assert note.startswith("Table 1 of the latest sweep")
    assert tracker.client.get_run(parent.run_id).data.tags[TAG_NOTE] == note
    links = _links(note)
    eid, pid = tracker.experiment_id, parent.run_id
    assert links["Table 1"] == artifact_link(eid, pid, "table1.html")
    assert links["findings"] == artifact_link(eid, pid, "findings.html")
    assert links["Figure 3"] == artifact_link(eid, pid, "figure3.png")
    assert links["its runs in the paper's order"] == runs_link(
        eid, f"tags.`{TAG_PARENT}` = '{pid}'"
    )
    assert links["All runs"] == runs_link(eid)

    # the next sweep replaces mpcil's own text; a text someone wrote stays
    second = tracker.start_run("sweep experiment=human", {TAG_KIND: KIND_SWEEP})
    assert describe_sweep(tracker, second.run_id) == ["experiment", "parent run"]
    assert second.run_id in tracker.client.get_experiment(eid).tags[TAG_NOTE]
    tracker.client.set_experiment_tag(eid, TAG_NOTE, "my study")
    parent.set_tags({TAG_NOTE: "my parent"})
    assert describe_sweep(tracker, parent.run_id) == []
    assert tracker.client.get_experiment(eid).tags[TAG_NOTE] == "my study"
    assert tracker.client.get_run(parent.run_id).data.tags[TAG_NOTE] == "my parent"


def test_the_table1_page_is_addressed_on_the_ui_that_serves_the_store(
    mlflow_uri: str, tmp_path
) -> None:
    link = artifact_link("3", "abc", "table1.html")
    assert ui_page("sqlite:///m.db", link) == f"http://127.0.0.1:5000/{link}"  # mlflow ui's
    assert ui_page("https://u:pw@mlflow.lab.org/", link) == (
        f"https://u:***@mlflow.lab.org/{link}"  # the server's own UI, no password printed
    )
    tracker = Tracker(mlflow_uri, "ui")
    parent = tracker.start_run("sweep experiment=table1", {TAG_KIND: KIND_SWEEP})
    assert table1_page(tracker, parent.run_id, mlflow_uri) is None  # no Table 1: no page
    (tmp_path / "table1.html").write_text("x")
    parent.log_file(tmp_path / "table1.html")
    page = table1_page(tracker, parent.run_id, mlflow_uri)
    assert page == "http://127.0.0.1:5000/" + artifact_link(
        tracker.experiment_id, parent.run_id, "table1.html"
    )
