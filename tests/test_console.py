"""``python -m mpcil.run`` on the console, as a new user meets it, in-process (``run_main``):

- ``--cfg job`` runs mpcil's checks: a job that does not compose is mpcil's one line (not
  Hydra's "To append to your config use +..."), an invalid one is printed, then its error line,
  exit code 1 (it used to print and exit 0);
- a run and a sweep end with the lines naming the table command and the MLflow UI command of
  their store (they used to end without saying how to see the results).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from _app import run_main

import mpcil.run

SMOKE = ["budget=smoke", "demos.n_laps=4", "progress=false"]


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = run_main(mpcil.run.main, "mpcil.run", list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_cfg_job_of_a_valid_job_prints_it(capsys, workdir: Path) -> None:
    code, out, err = _run(capsys, "--cfg", "job", "budget=smoke", "seed=3")
    assert code == 0, err
    assert "\nseed: 3\n" in out and "budget:\n  _target_: mpcil.algos.Budget\n" in out
    assert "error" not in err


def test_cfg_job_of_an_invalid_job_prints_it_then_says_why(capsys, workdir: Path) -> None:
    code, out, err = _run(capsys, "--cfg", "job", "policy=nn", "action=delta_rate")
    assert code == 1
    assert "policy:\n  _target_: mpcil.policies.NNPolicy\n" in out  # what was asked for
    assert err.strip().splitlines() == [
        "error: policy=nn supports action delta, not action=delta_rate (delta_rate needs an "
        "MPC policy: policy=mpc or policy=nnmpc) (the config printed above does not run: a "
        "launch stops here)"
    ]


def test_cfg_job_of_a_typo_is_mpcils_line_not_hydras_hint(capsys, workdir: Path) -> None:
    code, out, err = _run(capsys, "--cfg", "job", "plant.steer_lage=0.1")
    assert code == 1 and out == ""
    (line,) = err.strip().splitlines()
    assert line.startswith(
        "error: plant.steer_lage: no such config key (did you mean plant.steer_lag or "
        "plant.steer_rate_limit?); accepted keys of plant: _target_, mass,"
    )
    assert "To append" not in err and "+plant.steer_lage" not in err


def test_help_with_a_typo_is_mpcils_line(capsys, workdir: Path) -> None:
    code, out, err = _run(capsys, "--help", "plant=pacejak")
    assert code == 1 and out == ""
    assert err.strip() == (
        "error: plant=pacejak: no such option (did you mean pacejka?); accepted: bicycle, "
        "commonroad, pacejka"
    )


@pytest.mark.slow
def test_a_run_and_a_sweep_end_naming_the_table_and_the_ui(
    capsys, workdir: Path, mlflow_uri: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The default store of the launch directory (``./mlflow.db``): the bare commands; another
    store and experiment: the commands that read them."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI")  # the app's default: ./mlflow.db (mlflow_uri's)
    assert mlflow_uri == f"sqlite:///{workdir / 'mlflow.db'}"
    code, out, err = _run(capsys, "experiment=human", *SMOKE, f"hydra.run.dir={workdir / 'o'}")
    assert code == 0, err[-3000:]
    lines = out.strip().splitlines()
    assert "mpcil: rH Human: finished run" in lines[-3]
    assert lines[-2:] == [
        "mpcil: the table: python -m mpcil.table",
        "mpcil: the runs: mlflow ui --backend-store-uri sqlite:///mlflow.db",
    ]
    # the same row as a sweep into another experiment of another store: reused, then the lines
    other = workdir / "other.db"
    (workdir / "mlflow.db").rename(other)
    uri = f"sqlite:///{other}"
    code, out, err = _run(
        capsys,
        "-m",
        "experiment=human",
        *SMOKE,
        f"tracking.uri={uri}",
        "tracking.experiment=study",
        f"hydra.sweep.dir={workdir / 'ms'}",
    )
    assert code == 0, err[-3000:]
    lines = out.strip().splitlines()
    assert lines[-3].startswith("mpcil: sweep parent run ") and " FINISHED: 1 finished" in lines[-3]
    assert lines[-2:] == [
        f"mpcil: the table: python -m mpcil.table --tracking-uri {uri} --experiment study",
        f"mpcil: the runs: mlflow ui --backend-store-uri {uri}",
    ]
