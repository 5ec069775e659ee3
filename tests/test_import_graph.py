"""The package's import graph keeps its contracts (pyproject's [tool.importlinter]): every
subpackage imports only the layers below it, and no modules import each other in a circle.
docs/architecture.md draws the layers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [
        sys.executable,
        "-c",
        "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
        "--no-cache",
    ]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "2 kept, 0 broken" in out.stdout


def test_a_new_upward_import_breaks_the_layers(tmp_path):
    """The check can fail: a copy of the package in which core imports the app is refused."""
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("mpcil", include_external_packages=False)
    graph.add_import(importer="mpcil.core.track", imported="mpcil.app.callbacks")
    layers = ["mpcil.app", "mpcil.config", "mpcil.core"]
    assert graph.find_illegal_dependencies_for_layers(layers=layers)


def test_the_public_names_stay_importable_where_users_import_them():
    """The layout moved the modules; the public API's paths (docs/architecture.md) still work."""
    from mpcil.core.track import Track as CoreTrack
    from mpcil.mpc import MPCLayer
    from mpcil.policies import Policy
    from mpcil.track import Track

    assert Track is CoreTrack and Track.paper().length > 0
    assert MPCLayer.__module__ == "mpcil.mpc.layer" and Policy.__module__ == "mpcil.policies.base"
