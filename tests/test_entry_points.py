"""The console scripts ``mpcil-run`` and ``mpcil-table`` from an empty directory, (a) in the
environment the tests run in (the editable install) and (b) from a wheel built from this tree and
installed into a fresh venv.

A console script imports ``mpcil.run`` as a module, so Hydra looks the configs up as the package
``pkg://mpcil.conf`` (``python -m mpcil.run`` uses the file path instead); Hydra's package config
source only accepts a package with an ``__init__.py``, which ``conf/`` lacked: every
``mpcil-run`` failed with "Primary config module 'mpcil.conf' not found".
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from _venv import Venv, help_args

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
GROUPS = ("action", "algo", "budget", "demos", "experiment", "lookahead", "plant", "policy")


def script(bin_dir: Path, name: str) -> Path:
    path = bin_dir / name
    if not path.exists():
        pytest.skip(f"console script {name} is not installed in {bin_dir} (pip install -e .)")
    return path


def run(cmd: list[str | Path], cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ if env is None else env)
    env.pop("MLFLOW_TRACKING_URI", None)  # the default store: ./mlflow.db
    return subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def check_scripts(bin_dir: Path, cwd: Path, env: dict | None = None) -> None:
    """``mpcil-run --help``, ``mpcil-run --cfg job`` and ``mpcil-table`` (no store) in ``cwd``."""
    mpcil_run = script(bin_dir, "mpcil-run")
    helped = run([mpcil_run, *help_args()], cwd, env)
    assert helped.returncode == 0, helped.stderr
    page = helped.stdout
    assert page.startswith("mpcil: MPC-based imitation learning of human-like driving")
    lines = {
        ln.split(":", 1)[0]: ln.split(":", 1)[1]
        for ln in page.splitlines()
        if ln.split(":", 1)[0] in GROUPS
    }
    for group in GROUPS:  # every group with every option of conf/ (installed plugins may add)
        listed = [o.strip() for o in lines[group].split(",")]
        assert set(options(group)) <= set(listed) and listed == sorted(listed), group
    for needle in (
        "--info metrics",
        "python -m mpcil.table",
        "docs/index.md",
        "docs/config.md",
        "docs/plugins.md",
        "--cfg job",
        "-m experiment=table1",
    ):
        assert needle in page, needle

    job = run([mpcil_run, "--cfg", "job"], cwd, env)
    assert job.returncode == 0, job.stderr
    assert "policy:" in job.stdout and "plant:" in job.stdout and "budget:" in job.stdout

    table = run([script(bin_dir, "mpcil-table")], cwd, env)
    assert table.returncode == 2, table.stdout + table.stderr
    assert f"error: no MLflow store at {cwd / 'mlflow.db'}" in table.stderr  # this directory's
    assert sorted(p.name for p in cwd.iterdir()) == []  # nothing written into the directory


def test_editable_install_scripts_from_an_empty_directory(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    check_scripts(Path(sys.executable).parent, empty)


def test_help_is_mpcils_page_by_default(tmp_path):
    proc = run([sys.executable, "-m", "mpcil.run", "--help"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("mpcil: MPC-based imitation learning of human-like driving")


IGNORE = shutil.ignore_patterns(
    ".git",
    ".venv",
    "venv",
    ".cache",
    "__pycache__",
    "*.egg-info",
    "build",
    "dist",
    "outputs",
    "multirun",
    "mlruns",
    "mlflow.db",
    ".pytest_cache",
    "plugins",
    "tests",
    "docs",
    "*.so",
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel of mpcil built from a copy of this tree (symlink mpcil/conf -> ../conf kept)."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "mpcil"
    shutil.copytree(REPO, src, symlinks=True, ignore=IGNORE)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--disable-pip-version-check",
            "--quiet",
            "-w",
            str(root / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (path,) = (root / "dist").glob("mpcil-*.whl")
    return path


def test_wheel_ships_the_whole_config_root(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"mpcil/conf/{p.relative_to(CONF).as_posix()}" for p in CONF.rglob("*.yaml")}
    assert len(expected) > 30 and "mpcil/conf/hydra/help/mpcil.yaml" in expected
    assert expected - names == set()
    assert "mpcil/conf/__init__.py" in names


def test_wheel_install_scripts_from_an_empty_directory(wheel, tmp_path):
    venv = Venv(tmp_path / "venv")
    venv.pip_install(wheel)
    empty = tmp_path / "empty"
    empty.mkdir()
    where = venv.run_python(
        "import mpcil, mpcil.conf; print(mpcil.__file__); print(mpcil.conf.__file__)", cwd=empty
    ).stdout.split()
    assert all(p.startswith(str(venv.site_packages)) for p in where), where  # the wheel's copy
    check_scripts(venv.bin, empty, venv.env())
