"""The way into a sweep from the MLflow UI: descriptions with links to Table 1 and the rows.

MLflow shows an experiment's description (its tag ``mlflow.note.content``, Markdown) on the
experiment's page, whichever mode the UI is in, and a run's description on the run's overview.
When a sweep ends, :func:`describe_sweep` writes both: links to the parent run's Table 1 page
(``table1.html``), findings, Figure 3, and to the sweep's rows sorted by run name, which is the
paper's order (:func:`mpcil.table.run_label`). The links open the UI in its model-training mode
(``workflowType=machine_learning``: MLflow 3's UI otherwise opens an experiment as a GenAI one,
on traces). A description someone else wrote is never replaced: mpcil keeps a digest of what it
wrote in the tag ``mpcil.note_digest`` and writes only where the description is empty or still
its own.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import TYPE_CHECKING
from urllib.parse import quote, urlencode

from mpcil.tracking import TAG_PARENT, Tracker, redact_uri, with_retry

if TYPE_CHECKING:
    from mlflow.entities import Experiment

__all__ = [
    "TAG_NOTE",
    "TAG_OWN_NOTE",
    "RUN_NAME_ORDER",
    "runs_link",
    "artifact_link",
    "sweep_note",
    "describe_sweep",
    "note_digest",
    "UI_ADDRESS",
    "ui_page",
    "table1_page",
]

TAG_NOTE = "mlflow.note.content"
"""MLflow's description tag (of an experiment or a run), shown as Markdown by the UI."""
TAG_OWN_NOTE = "mpcil.note_digest"
"""The digest of the description mpcil last wrote: a description with another is someone's own."""
RUN_NAME_ORDER = "tags.`mlflow.runName`"
"""The runs table's sort key for the "Run Name" column."""
_MODE = {"workflowType": "machine_learning"}
"""The UI's model-training mode (the sidebar's "Model training" switch)."""
UI_ADDRESS = "http://127.0.0.1:5000"
"""Where ``mlflow ui`` serves by default."""


def runs_link(experiment_id: str, search: str = "", order_by: str = RUN_NAME_ORDER) -> str:
    """A link (relative to the UI's page) to the experiment's runs, in model-training mode.

    Args:
        experiment_id: the experiment.
        search: an MLflow filter string for the runs table (empty: every run).
        order_by: the sort key, ascending (default: run name, i.e. the paper's order).

    Returns:
        The ``#/experiments/<id>/runs?...`` link.
    """
    query = dict(_MODE)
    if search:
        query["searchFilter"] = search
    if order_by:
        query.update(orderByKey=order_by, orderByAsc="true")
    return f"#/experiments/{experiment_id}/runs?{urlencode(query, quote_via=quote)}"


def artifact_link(experiment_id: str, run_id: str, path: str) -> str:
    """A link to one artifact of a run in the UI's artifact view (model-training mode).

    Args:
        experiment_id: the run's experiment.
        run_id: the run.
        path: the artifact's path in the run.

    Returns:
        The ``#/experiments/<id>/runs/<run>/artifacts/<path>?...`` link.
    """
    return f"#/experiments/{experiment_id}/runs/{run_id}/artifacts/{quote(path)}?" + urlencode(
        _MODE
    )


def sweep_note(
    experiment_id: str, parent_run_id: str, parent_name: str, artifacts: Sequence[str]
) -> str:
    """The Markdown description of the latest sweep: links to its pages and its rows.

    Args:
        experiment_id: the experiment.
        parent_run_id: the sweep's parent run.
        parent_name: its name (``sweep experiment=table1``).
        artifacts: the parent's artifact paths (its ``table1*.html``, ``findings.html`` and
            ``figure3*.png`` get links).

    Returns:
        The description.
    """
    tables = sorted(a for a in artifacts if a.startswith("table1") and a.endswith(".html"))
    links = []
    for path in tables:
        label = "Table 1" if path == "table1.html" else f"Table 1 ({path[len('table1_') : -5]})"
        links.append(f"[{label}]({artifact_link(experiment_id, parent_run_id, path)})")
    for path, label in (("findings.html", "findings"), ("figure3.png", "Figure 3")):
        if path in artifacts:
            links.append(f"[{label}]({artifact_link(experiment_id, parent_run_id, path)})")
    rows = runs_link(experiment_id, f"tags.`{TAG_PARENT}` = '{parent_run_id}'")
    links.append(f"[its runs in the paper's order]({rows})")
    return (
        f"Table 1 of the latest sweep, `{parent_name}`: " + " · ".join(links) + ". "
        f"[All runs]({runs_link(experiment_id)}). Written by mpcil when a sweep ends; once "
        "edited, this description is yours and mpcil leaves it."
    )


def note_digest(text: str) -> str:
    """A short digest of a description (the value of the tag ``mpcil.note_digest``).

    Args:
        text: the description.

    Returns:
        16 hex digits of its sha256.
    """
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _writable(tags: dict[str, str]) -> bool:
    current = tags.get(TAG_NOTE, "")
    return not current.strip() or note_digest(current) == tags.get(TAG_OWN_NOTE)


def describe_sweep(tracker: Tracker, parent_run_id: str) -> list[str]:
    """Describe the experiment and the sweep's parent run with :func:`sweep_note`.

    A description that someone else wrote (its digest is not the tag ``mpcil.note_digest``) is
    kept.

    Args:
        tracker: the experiment.
        parent_run_id: the sweep's parent run, its Table 1 and findings already logged.

    Returns:
        What was described: ``experiment`` and/or ``parent run``.
    """
    client = tracker.client
    parent = with_retry(client.get_run, parent_run_id)
    artifacts = [f.path for f in with_retry(client.list_artifacts, parent_run_id)]
    text = sweep_note(tracker.experiment_id, parent_run_id, str(parent.info.run_name), artifacts)
    done = []
    experiment: Experiment = with_retry(client.get_experiment, tracker.experiment_id)
    tags = {TAG_NOTE: text, TAG_OWN_NOTE: note_digest(text)}
    if _writable(dict(experiment.tags or {})):
        for key, value in tags.items():
            with_retry(client.set_experiment_tag, tracker.experiment_id, key, value)
        done.append("experiment")
    if _writable(dict(parent.data.tags)):
        tracker.open_run(parent_run_id).set_tags(tags)
        done.append("parent run")
    return done


def ui_page(uri: str, link: str) -> str:
    """The full address of a UI ``link`` for the store ``uri``: on the tracking server for an
    http(s) store (its password left out), else on ``mlflow ui`` run here (:data:`UI_ADDRESS`).

    Args:
        uri: the tracking URI the runs went to.
        link: a link of :func:`runs_link` or :func:`artifact_link`.

    Returns:
        e.g. ``http://127.0.0.1:5000/#/experiments/1/runs/<id>/artifacts/table1.html?...``.
    """
    scheme = uri.split(":", 1)[0].lower()
    base = redact_uri(uri).rstrip("/") if scheme in ("http", "https") else UI_ADDRESS
    return f"{base}/{link}"


def table1_page(tracker: Tracker, parent_run_id: str, uri: str) -> str | None:
    """The address of the sweep's Table 1 page in the UI (model-training mode), or None when
    its parent run holds no ``table1.html``.

    Args:
        tracker: the experiment.
        parent_run_id: the sweep's parent run.
        uri: the tracking URI (for the address of the UI).

    Returns:
        The address, or None.
    """
    artifacts = [f.path for f in with_retry(tracker.client.list_artifacts, parent_run_id)]
    if "table1.html" not in artifacts:
        return None
    return ui_page(uri, artifact_link(tracker.experiment_id, parent_run_id, "table1.html"))
