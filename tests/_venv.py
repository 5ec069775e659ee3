"""Throw-away virtual environments for installing packages as a user would, in a fresh process,
without touching the environment the tests run in.

A venv made with ``--system-site-packages`` from inside another venv sees the *base*
interpreter's site-packages, not the outer venv's (where mpcil, torch and hydra are). So the new
venv also gets a ``.pth`` file that adds the running interpreter's site directories with
``site.addsitedir`` (their own ``.pth`` files, e.g. an editable mpcil, are processed too). The
venv's own site-packages comes first on ``sys.path``: what is installed into it shadows the
outer environment; then the repository of these tests, so that the mpcil under test is the one
imported (an editable install elsewhere, e.g. of another checkout, does not shadow it). pip is the running interpreter's (``pip --python <venv>``), which saves the
~13 s of ``ensurepip``; installs use ``--no-deps --no-build-isolation --no-index`` (nothing is
downloaded) and ``--ignore-installed``.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def help_args() -> list[str]:
    """``--help`` once conf/config.yaml selects ``hydra/help: mpcil``; until then the page is
    selected on the command line (``hydra/help=mpcil --help`` works either way)."""
    selected = "override hydra/help: mpcil" in (REPO / "conf" / "config.yaml").read_text()
    return ["--help"] if selected else ["hydra/help=mpcil", "--help"]


class Venv:
    """A ``--system-site-packages`` venv at ``root`` that also sees the running environment."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "venv",
                "--without-pip",
                "--system-site-packages",
                str(self.root),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        self.bin = self.root / ("Scripts" if os.name == "nt" else "bin")
        self.python = self.bin / ("python.exe" if os.name == "nt" else "python")
        self.site_packages = Path(
            self.run_python(
                "import sysconfig; print(sysconfig.get_paths()['purelib'])"
            ).stdout.strip()
        )
        # Inside a venv, its site-packages are not the "system" ones: add them. Outside one,
        # --system-site-packages already covers the running interpreter's.
        in_venv = sys.prefix != sys.base_prefix
        outer = [p for p in site.getsitepackages() if in_venv and Path(p).is_dir()]
        # The repository comes first: the venv runs the mpcil under test (the checkout these
        # tests belong to), whichever mpcil the outer environment has installed.
        (self.site_packages / "_outer_environment.pth").write_text(
            f"{REPO}\n" + "".join(f"import site; site.addsitedir({p!r})\n" for p in outer)
        )

    def pip_install(self, *targets: str | Path) -> None:
        """``pip install --no-deps --no-build-isolation --no-index --ignore-installed`` into this
        venv: ``--ignore-installed`` because the outer environment is visible, so pip would
        otherwise take a same-version install there (e.g. mpcil itself) as already satisfied
        and install nothing; the outer environment is never modified."""
        if subprocess.run(
            [sys.executable, "-m", "pip", "--version"], capture_output=True
        ).returncode:
            pytest.skip(f"pip is not available for {sys.executable}")
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "--python",
                str(self.python),
                "install",
                "--no-deps",
                "--no-build-isolation",
                "--no-index",
                "--ignore-installed",
                "--no-input",
                "--disable-pip-version-check",
                "--quiet",
                *map(str, targets),
            ],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr

    def env(self) -> dict[str, str]:
        """The environment of a process in this venv (``PATH`` first, no ``PYTHONPATH``)."""
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        env["PATH"] = f"{self.bin}{os.pathsep}{env.get('PATH', '')}"
        env["VIRTUAL_ENV"] = str(self.root)
        return env

    def run(
        self, args: list[str], cwd: Path | None = None, timeout: float = 300
    ) -> subprocess.CompletedProcess:
        """Run ``args`` (a program of this venv or on ``PATH``) in ``cwd``."""
        return subprocess.run(
            args, capture_output=True, text=True, timeout=timeout, cwd=cwd, env=self.env()
        )

    def run_python(
        self, code: str, cwd: Path | None = None, timeout: float = 300
    ) -> subprocess.CompletedProcess:
        """Run ``python -c code`` in this venv (``cwd``: an empty directory is best, so that
        nothing is imported from the repository by accident)."""
        proc = self.run([str(self.python), "-c", code], cwd=cwd, timeout=timeout)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return proc
