"""Shared fixtures: a temp working directory, a fresh SQLite MLflow store, a private cache.

- ``MPCIL_CACHE`` points at one temp directory for the whole session (autouse), so tests never
  read or write ``~/.cache/mpcil`` and generated demonstrations and compiled kernels are shared
  between tests, and between the pytest-xdist workers of one session (the default ``-n 3``; every
  cache entry is written to a temp file and moved into place with
  ``os.replace``, so two workers building the same entry at once both end with a complete one).
  Set ``MPCIL_TEST_CACHE=/some/dir`` to keep that cache across sessions.
- ``workdir``: a temp directory that is the current directory for the test.
- ``mlflow_uri``: ``sqlite:///<tmp>/mlflow.db``, already migrated (MLflow's schema creation
  takes seconds, so it is done once per session and the empty database copied).
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def pytest_configure(config: pytest.Config) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Modules with a ``slow`` test (the end-to-end launches of the app) first, in their
    collection order, then the rest: the xdist workers start on the long modules and fill in
    with the short ones, instead of ending on two long ones (the order is the same in every
    worker, as xdist requires)."""
    slow = {item.module for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.module not in slow)  # stable: collection order kept


@pytest.fixture(scope="session", autouse=True)
def mpcil_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's ``MPCIL_CACHE`` (demonstrations cache)."""
    keep = os.environ.get("MPCIL_TEST_CACHE")
    if keep:
        path = Path(keep)
    elif os.environ.get("PYTEST_XDIST_WORKER"):
        # a worker's basetemp is <session basetemp>/popen-gwN: the cache is the session's
        path = tmp_path_factory.getbasetemp().parent / "mpcil-cache"
    else:
        path = tmp_path_factory.mktemp("mpcil-cache")
    path.mkdir(parents=True, exist_ok=True)
    if not keep:
        path.chmod(0o700)  # a group-writable kernel cache is refused (docs/reliability.md)
    old = os.environ.get("MPCIL_CACHE")
    os.environ["MPCIL_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("MPCIL_CACHE", None)
    else:
        os.environ["MPCIL_CACHE"] = old


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp directory made the current directory."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(scope="session")
def _empty_mlflow_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("mlflow-template") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()  # creates the schema
    return path


@pytest.fixture
def mlflow_uri(tmp_path: Path, _empty_mlflow_db: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A fresh, migrated SQLite store in the test's temp dir (also $MLFLOW_TRACKING_URI)."""
    db = tmp_path / "mlflow.db"
    shutil.copyfile(_empty_mlflow_db, db)
    uri = f"sqlite:///{db}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def app_env(cache: Path) -> dict[str, str]:
    """Environment for ``python -m mpcil...`` subprocesses: one thread, the cache ``cache``,
    the repository importable (``python_env``; also for module-scoped launches)."""
    env = dict(os.environ)
    path = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        MPCIL_CACHE=str(cache),
        PYTHONPATH=path,
        HYDRA_FULL_ERROR="0",
        PYTHONUNBUFFERED="1",
    )
    env.pop("MPCIL_PARENT_RUN_ID", None)
    return env


@pytest.fixture
def python_env(mpcil_cache: Path) -> dict[str, str]:
    """Environment for ``python -m mpcil...`` subprocesses: one thread, the session cache,
    the repository importable."""
    return app_env(mpcil_cache)


@pytest.fixture
def python() -> str:
    return sys.executable


@pytest.fixture
def fault_env(python_env: dict[str, str]) -> dict[str, str]:
    """``python_env`` with ``tests/hooks`` on PYTHONPATH: its ``sitecustomize`` injects faults
    into the jobs when ``MPCIL_TEST_FIT`` is set (test-only; see tests/hooks/sitecustomize.py)."""
    env = dict(python_env)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "tests" / "hooks"), env["PYTHONPATH"]])
    return env
