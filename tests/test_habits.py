"""The codebase's habits: Google-style docstrings on the public API, one meaning per
public name."""

from __future__ import annotations

import ast
import collections
import re
from pathlib import Path

import pytest
from docstring_coverage import check, definitions

ROOT = Path(__file__).resolve().parents[1]

PUBLIC_API = [
    # the MPC layer (docs/architecture.md, Public API) and its backends' entry points
    "mpcil.mpc.layer.MPCLayer",
    "mpcil.mpc.layer.MPCLayer.__init__",
    "mpcil.mpc.layer.MPCLayer.forward",
    "mpcil.mpc.layer.MPCLayer.state_names",
    "mpcil.mpc.layer.MPCLayer.theta_names",
    "mpcil.mpc.layer.MPCLayer.horizon",
    "mpcil.mpc.layer.MPCLayer.reset_failures",
    "mpcil.mpc.layer.make_backend",
    "mpcil.mpc.backend.Backend.solve",
    "mpcil.mpc.backend.Backend.vjp",
    "mpcil.mpc.qp_backend.QPBackend.solve",
    "mpcil.mpc.qp_backend.QPBackend.vjp",
    "mpcil.mpc.casadi_backend.CasadiBackend.solve",
    "mpcil.mpc.casadi_backend.CasadiBackend.vjp",
    "mpcil.mpc.cvxpylayers_backend.CvxpyLayersBackend.solve",
    "mpcil.mpc.cvxpylayers_backend.CvxpyLayersBackend.vjp",
    # the policies
    "mpcil.config.factories.make_policy",
    "mpcil.policies.base.Policy",
    "mpcil.policies.base.Policy.act",
    "mpcil.policies.base.Policy.own_laps",
    "mpcil.policies.base.Policy.param_groups",
    "mpcil.policies.nn.NNPolicy",
    "mpcil.policies.nn.NNPolicy.forward",
    "mpcil.policies.mpc.MPCPolicy",
    "mpcil.policies.mpc.MPCPolicy.forward",
    "mpcil.policies.nnmpc.NNMPCPolicy",
    "mpcil.policies.nnmpc.NNMPCPolicy.forward",
    "mpcil.policies.nnmpc.NNMPCPolicy.setpoints",
    "mpcil.policies.human.HumanPolicy",
    "mpcil.policies.human.HumanPolicy.own_laps",
    # the algorithms
    "mpcil.algos.bc.BehaviouralCloning.loss",
    "mpcil.algos.sl.SupervisedLearning.loss",
    "mpcil.algos.sc.StateCloning.loss",
    "mpcil.algos.sc.StateCloning.bind",
    "mpcil.algos.bc.ol_predictions",
    "mpcil.algos.stages.make_stages",
    "mpcil.algos.stages.make_datamodule",
    "mpcil.algos.stages.fit",
    # the plants
    "mpcil.plants.make_plant",
    "mpcil.plants.base.Plant",
    "mpcil.plants.base.Plant.initial_state",
    "mpcil.plants.base.Plant.step",
    "mpcil.plants.base.Plant.observe",
    "mpcil.plants.base.Plant.lateral_acceleration",
    "mpcil.plants.base.Plant.wheel_angle",
    "mpcil.plants.bicycle.BicyclePlant",
    "mpcil.plants.pacejka.PacejkaPlant",
    # the metrics and their registry
    "mpcil.metrics.registry.register",
    "mpcil.metrics.registry.names",
    "mpcil.metrics.registry.get",
    "mpcil.metrics.registry.compute",
    "mpcil.metrics.builtin.ol_error",
    "mpcil.metrics.builtin.cl_likelihood",
    "mpcil.metrics.builtin.off_road",
    "mpcil.metrics.builtin.lateral_jerk",
    "mpcil.metrics.builtin.lateral_deviation",
    "mpcil.metrics.builtin.srr",
    "mpcil.metrics.signals.srr_per_minute",
    "mpcil.metrics.signals.steering_reversals",
    "mpcil.metrics.signals.lateral_jerk_signal",
    "mpcil.metrics.signals.butter_lowpass_filtfilt",
    "mpcil.metrics.likelihood.HumanLateralModel.cl_likelihood",
    # the pipeline and the road
    "mpcil.experiment.pipeline.run_row",
    "mpcil.core.track.Track",
    "mpcil.core.track.Track.paper",
    "mpcil.core.track.Track.from_curves",
    "mpcil.core.track.Track.kappa",
]


@pytest.fixture(scope="module")
def api() -> dict[str, tuple[str, ...]]:
    return check(PUBLIC_API)


@pytest.mark.parametrize("name", PUBLIC_API)
def test_public_api_has_a_google_style_docstring(api: dict, name: str) -> None:
    missing = api[name]
    assert not missing, f"{name}: the docstring lacks {', '.join(missing)}"


def test_the_checker_sees_a_missing_section() -> None:
    """The check is not vacuous: a docstring without Args/Returns fails it."""
    tree = ast.parse('def f(x: int) -> int:\n    """Twice x."""\n    return 2 * x\n')
    from docstring_coverage import _lacks

    assert _lacks(tree.body[0]) == ("Args", "Returns")
    assert len(definitions(ROOT / "mpcil")) > 400


def test_no_two_public_classes_share_a_name() -> None:
    """Bug: ``mpcil.algos.Stage`` (a training stage) and ``mpcil.human.calibrate.Stage`` (a
    calibration search stage) were different dataclasses under one name."""
    where = collections.defaultdict(list)
    for path in sorted((ROOT / "mpcil").rglob("*.py")):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                where[node.name].append(str(path.relative_to(ROOT)))
    assert {k: v for k, v in where.items() if len(v) > 1} == {}


# What a user of the repository cannot follow: the project's internal design file, a folder
# beside the repository, and the numbers of its internal work items. The patterns are built from
# pieces so that this file does not match them itself (it is scanned like every other).
_PLACES = ("README.md", "docs", "mpcil", "conf", "plugins", "tests")
_SKIP_DIRS = {"__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache", "build", "dist"}
_ISSUE = "iss" + "ue"
_UNFOLLOWABLE = [
    ("the design file", re.compile("DES" + r"IGN\.md")),
    ("a folder outside the repository", re.compile(r"\.\./shar" + r"ed|(?<![\w/.-])shar" + "ed/")),
    ("an internal work item", re.compile(r"\b[Ii]" + _ISSUE[1:] + r"s?\s?#?\d+")),
    ("an internal work item", re.compile(r"\b(?:[Tt]his|[Tt]hat) " + _ISSUE + r"\b")),
    ("an internal work item", re.compile(r"\breview " + r"items?\b")),
    ("an internal work item", re.compile(r"\b(?:[Tt]ask|[Ss]top) " + r"\d+\b")),
]
# another project's tracker, named with its repository: "owner/name issues #N"
_EXTERNAL = re.compile(r"[\w.-]+/[\w.-]+\s+$")
_ALLOWED: set[tuple[str, str]] = set()
"""(file, phrase) pairs left on purpose; none today."""


def _text_files() -> list[Path]:
    out = []
    for place in _PLACES:
        top = ROOT / place
        paths = [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file())
        for p in paths:
            rel = p.relative_to(ROOT).parts
            if _SKIP_DIRS.intersection(rel) or any(part.endswith(".egg-info") for part in rel):
                continue
            out.append(p)
    return out


def _unfollowable(rel: str, line: str) -> list[str]:
    found = []
    for what, pattern in _UNFOLLOWABLE:
        for m in pattern.finditer(line):
            if "#" in m.group() and _EXTERNAL.search(line[: m.start()]):
                continue
            if any(rel == f and phrase in line for f, phrase in _ALLOWED):
                continue
            found.append(f"{what}: {m.group()!r}")
    return found


def test_docs_and_code_cite_nothing_a_user_does_not_have() -> None:
    """README, docs, code, config and tests name no internal design file, outside folder or
    internal work-item number: a sentence states the fact (and where docs/ documents it)."""
    bad = []
    for path in _text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        rel = path.relative_to(ROOT).as_posix()
        for no, line in enumerate(text.splitlines(), 1):
            bad += [f"{rel}:{no}: {hit}: {line.strip()[:120]}" for hit in _unfollowable(rel, line)]
    assert not bad, "references a user cannot follow (state the fact instead):\n" + "\n".join(bad)


def test_the_reference_check_sees_each_kind() -> None:
    """The patterns catch what they are for and let an external tracker through."""
    samples = {
        "see DES" + "IGN.md's target": 1,
        "data in ../shar" + "ed/data": 1,
        "see shar" + "ed/DES" + "IGN.md": 2,
        "the defaults of " + _ISSUE + " 9": 1,
        "(" + _ISSUE.capitalize() + " #11)": 1,
        "as this " + _ISSUE + "'s review said": 1,
        "facebookresearch/hydra " + _ISSUE + "s #1918, #2851": 0,
        "hydra.sweep.dir=/shar" + "ed/mpcil/multirun": 0,
        "the issue at hand is the solver": 0,
    }
    for line, hits in samples.items():
        assert len(_unfollowable("x.md", line)) == hits, line


DOCSTRING_SHARE_FLOOR = 0.93
"""The share of public definitions with a Google-style docstring may only rise (measured: 947 of
1016, 93.2 %, when this floor was set; most of the rest are in mpcil/report/findings_rules.py,
the other findings_* modules and mpcil/demos/consistency.py). Raise the floor as docstrings are
added."""


def test_the_share_of_google_style_docstrings_does_not_fall() -> None:
    defs = definitions(ROOT / "mpcil")
    share = sum(not d.missing for d in defs) / len(defs)
    assert share >= DOCSTRING_SHARE_FLOOR, (
        f"{share:.1%} of {len(defs)} public definitions have a Google-style docstring, below the "
        f"floor {DOCSTRING_SHARE_FLOOR:.0%}: python tests/docstring_coverage.py --missing mpcil"
    )
