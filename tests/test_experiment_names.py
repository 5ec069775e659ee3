"""``tracking.experiment`` is a name, not a path (docs/reliability.md, "Tracking and sweeps"):
a new experiment's artifacts go to ``<artifact root>/<name>``, so ``/abs/path`` or ``../../x``
would write outside the store's artifact root. Refused before any run exists, in one line."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from _app import run_main

import mpcil.run
from mpcil.config.build import check_experiment
from mpcil.config.check import ConfigError
from mpcil.tracking import Tracker, TrackingError, experiment_name_problem

BAD = {
    "absolute path": "/abs/path",
    "parent directories": "../../x",
    "subdirectory": "a/b",
    "parent": "..",
    "current": ".",
    "backslash": "a\\b",
    "line break": "x\ny",
    "blank": " ",
    "too long": "x" * 256,
}
GOOD = ("mpcil", "my study", "étude 2", "v1.2-final_3", "x" * 255)


@pytest.mark.parametrize("case", list(BAD))
def test_a_path_is_no_experiment_name(case: str, mlflow_uri: str) -> None:
    name = BAD[case]
    assert experiment_name_problem(name) is not None
    with pytest.raises(TrackingError, match="accepted: a name, not a path") as err:
        Tracker(mlflow_uri, name)
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match=r"^tracking\.experiment=.*accepted: a name, not a path"):
        check_experiment({"tracking": {"experiment": name}})


@pytest.mark.parametrize("name", GOOD)
def test_names_are_accepted_and_their_artifacts_stay_in_the_root(
    name: str, mlflow_uri: str, tmp_path: Path
) -> None:
    assert experiment_name_problem(name) is None
    check_experiment({"tracking": {"experiment": name}})
    tracker = Tracker(mlflow_uri, name)
    location = tracker.client.get_experiment(tracker.experiment_id).artifact_location
    assert Path(unquote(urlparse(location).path)) == tmp_path / "mlartifacts" / name


def test_a_reader_of_an_existing_experiment_is_not_refused(mlflow_uri: str) -> None:
    """Readers (``mpcil.table``, ``recompute``) create nothing: any name is only looked up."""
    with pytest.raises(TrackingError, match="no MLflow experiment"):
        Tracker(mlflow_uri, "../../x", create=False)


@pytest.mark.parametrize("name", ["/abs/path", "../../x"])
def test_the_command_line_is_refused_before_any_run(
    name: str, workdir: Path, mlflow_uri: str, capfd: pytest.CaptureFixture[str]
) -> None:
    """The user's command line, ``python -m mpcil.run tracking.experiment=...``: exit 1, one
    line, no run in the store, nothing written outside the artifact root."""
    if name.startswith("/"):
        name = str(workdir.parent / "abs" / "path")
    outside = workdir.parent / ("abs" if name.startswith("/") else "x")
    code = run_main(
        mpcil.run.main,
        "mpcil.run",
        [f"tracking.experiment={name}", "policy=nn", "algo=bc", "action=delta", "budget=smoke"],
    )
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith(f"error: tracking.experiment={name} is a path")
    assert "accepted: a name, not a path" in err[0]
    assert not outside.exists()
    assert Tracker(mlflow_uri, "mpcil").run_count() == 0
