"""Every ``python -m mpcil.run`` command in README.md and docs/ composes and validates (the
pre-flight the app runs before launching), and every documented error line is the error the
command gets. docs/config.md's key reference is current (``python -m mpcil.config.doc --check``).
"""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from mpcil.config.check import ConfigError
from mpcil.config.preflight import check_command_line

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PREFIX = "python -m mpcil.run"
# the study presets that sweep the training and demonstration seeds (conf/experiment/)
CROSSED_STUDIES = {
    f"experiment={name}"
    for name in ("sensitivity", "evidence", "evidence_conditions", "generalisation", "epochs")
}
# launcher / sweeper plugins a command may need, by the option that selects them
PLUGINS = {
    "hydra/launcher=submitit": "hydra_plugins.hydra_submitit_launcher",
    "hydra/launcher=ray": "hydra_plugins.hydra_ray_launcher",
    "hydra/sweeper=optuna": "hydra_plugins.hydra_optuna_sweeper",
    "plant=kinematic": "mpcil_kinematic_plant",
}


def _commands() -> list[tuple[str, str, str | None]]:
    """(page:line, command, documented error line or None) of every mpcil.run command."""
    out = []
    for page in PAGES:
        lines = page.read_text().splitlines()
        in_code = False
        i = 0
        while i < len(lines):
            line = lines[i]
            if line.strip().startswith("```"):
                in_code = not in_code
                i += 1
                continue
            text = line.strip()
            shown = text[2:] if text.startswith("$ ") else text
            if in_code and shown.startswith(PREFIX):
                where, cmd = f"{page.name}:{i + 1}", shown
                while cmd.endswith("\\") and i + 1 < len(lines):
                    i += 1
                    cmd = cmd[:-1] + " " + lines[i].strip()
                cmd = cmd.split(" && ")[0].split(" # ")[0].split("  #")[0].strip()
                error = None
                if (
                    text.startswith("$ ")
                    and i + 1 < len(lines)
                    and lines[i + 1].startswith("error: ")
                ):
                    error = lines[i + 1][len("error: ") :]
                out.append((where, cmd, error))
            i += 1
    return out


COMMANDS = _commands()


def test_the_docs_have_commands() -> None:
    assert len(COMMANDS) >= 30 and sum(e is not None for *_, e in COMMANDS) >= 5


@pytest.fixture(scope="module")
def launch_dir(tmp_path_factory) -> Path:
    """A directory with the files the documented commands name (my_laps.csv)."""
    from mpcil.demos import load_demos
    from mpcil.demos.file import write_demos_file

    d = tmp_path_factory.mktemp("docs")
    write_demos_file(load_demos("synthetic", n_laps=2, progress=False), d / "my_laps.csv")
    return d


@pytest.mark.parametrize(("where", "command", "error"), COMMANDS, ids=[w for w, *_ in COMMANDS])
def test_documented_command(
    where: str, command: str, error: str | None, launch_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for needle, module in PLUGINS.items():
        if (
            needle in command
            and importlib.util.find_spec(module.split(".")[0]) is None
            or (needle in command and importlib.util.find_spec(module) is None)
        ):
            pytest.skip(f"{where}: needs {module} (an optional extra)")
    monkeypatch.chdir(launch_dir)
    argv = shlex.split(command)[len(PREFIX.split()) :]
    if CROSSED_STUDIES & set(argv) and not any(a.startswith("seed=") for a in argv):
        # a study crossed over seeds differs from its one-seed variant only in two integers the
        # preflight range-checks (the 603 jobs of experiment=sensitivity are all composed and
        # validated by tests/test_sensitivity_config.py; each row of the others at any seed by
        # the table and sweep tests): composing the 110 or 144 jobs here would only repeat that
        argv += ["seed=0", "demos.seed=0"]
    argv = [re.sub(r"^demos\.path=.*laps\.csv$", "demos.path=my_laps.csv", a) for a in argv]
    if error is None:
        check_command_line(argv, launch_dir)
    else:
        with pytest.raises(ConfigError) as err:
            check_command_line(argv, launch_dir)
        assert str(err.value) == error, where


def test_config_reference_is_current() -> None:
    from mpcil.config.doc import main

    assert main(["--check"]) == 0, "run: python -m mpcil.config.doc --write"
