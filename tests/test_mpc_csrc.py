"""The solvers' C sources (mpcil/mpc/csrc): files, not Python strings; warning-free under
-Werror; typed structs laid out as the compiler does; the same results as before the move."""

from __future__ import annotations

import ast
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from make_c_reference import CONFIGS, OUT, outputs

import mpcil.mpc
from mpcil.core.track import Track
from mpcil.mpc import codegen, qp_kernel
from mpcil.mpc.casadi_backend import CasadiBackend
from mpcil.mpc.problem import MPCProblem
from mpcil.mpc.qp_backend import QPBackend
from mpcil.native.cbuild import find_compiler

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
MPC_DIR = Path(mpcil.mpc.__file__).parent


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def test_no_c_source_lives_in_a_python_string() -> None:
    for path in Path(mpcil.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert "#include <" not in node.value and "static void" not in node.value, path
    assert {p.name for p in (MPC_DIR / "csrc").iterdir() if p.suffix in (".c", ".h")} == {
        "mpcil_qp.c",
        "mpcil_qp.h",
        "mpcil_sqp.c",
        "mpcil_sqp.h",
    }


@needs_cc
@pytest.mark.parametrize("lanes", [qp_kernel.LANES, 1])
def test_qp_kernel_builds_warning_free_under_werror(tmp_path: Path, lanes: int) -> None:
    assert {"-Wall", "-Wextra"} <= set(qp_kernel.CFLAGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a compile failure is a RuntimeWarning
        lib = qp_kernel.build(lanes, qp_kernel.CFLAGS + ("-Werror",), directory=tmp_path)
    assert lib is not None
    dll = qp_kernel.open_library(lib, lanes)  # checks lanes and struct layout
    assert qp_kernel.c_layout(dll) == qp_kernel.python_layout()


@needs_cc
@pytest.mark.parametrize("config", CONFIGS[:2])
def test_casadi_solver_builds_warning_free_under_werror(
    tmp_path: Path, track: Track, config: tuple
) -> None:
    action, cost, d_la = config
    problem = MPCProblem(track, action, d_la, cost)
    source = codegen.library_source(problem, codegen.CurvatureWindow.for_problem(problem))
    assert {"-Wall", "-Wextra"} <= set(codegen.CFLAGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lib = codegen.build_library(source, codegen.CFLAGS + ("-Werror",), directory=tmp_path)
    assert lib is not None
    assert codegen.c_layout(codegen.load_library(lib)) == codegen.python_layout()


def test_struct_layouts_are_what_the_headers_declare() -> None:
    """Python's view of the structs (the C side is checked on every load and above)."""
    names = [n for n, _ in qp_kernel.QPConfig._fields_]
    header = (MPC_DIR / "csrc" / "mpcil_qp.h").read_text()
    body = header[header.index("typedef struct {") : header.index("} mpcil_qp_config;")]
    assert [n for n in names if n in body] == names
    assert len(qp_kernel.python_layout()) == 2 + len(names) + len(qp_kernel.QPIO._fields_)


def test_codegen_never_changes_the_working_directory(monkeypatch, track: Track) -> None:
    def forbidden(path):
        raise AssertionError(f"os.chdir({path!r}) called")

    monkeypatch.setattr(os, "chdir", forbidden)
    problem = MPCProblem(track, "delta", 9.72, "weights")
    source = codegen.library_source(problem, codegen.CurvatureWindow.for_problem(problem))
    assert "mpc_jac" in source and '#include "mpcil_sqp.c"' in source


@needs_cc
@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("backend", ["qp", "casadi"])
def test_results_are_those_recorded_before_the_sources_moved(
    track: Track, config: tuple, backend: str
) -> None:
    """tests/data/c_reference.npz was written by tests/make_c_reference.py with the C code
    still in Python strings (commit "tests: outputs of the compiled qp and casadi solvers")."""
    ref = np.load(OUT)
    action, cost, d_la = config
    key = f"{action}/{cost}/{d_la}"
    problem = MPCProblem(track, action, d_la, cost)
    be = (
        QPBackend(problem, engine="c", threads=2)
        if backend == "qp"
        else CasadiBackend(problem, threads=2)
    )
    assert be.engine == "c"
    out = outputs(be, ref[f"in/{key}/x0"], ref[f"in/{key}/theta"], ref[f"in/{key}/grad"])
    for name, value in out.items():
        np.testing.assert_allclose(
            np.asarray(value, float),
            ref[f"{backend}/{key}/{name}"],
            rtol=0,
            atol=1e-12,
            err_msg=f"{backend} {key} {name}",
        )
