"""The numeric tests again under a second BLAS code path, so that a test that holds only for one
CPU vendor's rounding fails here, before it lands (docs/development.md, "Reproducibility").

torch's x86-64 builds use MKL, which picks its code path by CPU: an AMD EPYC and an Intel Xeon
round a matrix product differently. ``MKL_CBWR=COMPATIBLE`` (MKL's conditional numerical
reproducibility) selects a path that rounds otherwise than the default on every x86-64 CPU, so
running the numeric tests under it stands in for "the same tests on the other vendor's CPU".
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

SECOND_PATH = {"MKL_CBWR": "COMPATIBLE"}
"""The environment of the second BLAS code path."""

NUMERIC_MODULES = (
    "tests/test_rollout_numpy_step.py",
    "tests/test_features_c.py",
    "tests/test_sc_gradient.py",
    "tests/test_mpc_parity.py",
)
"""The tests that compare the fast paths with torch's, or results with stored references: the
ones a BLAS's rounding can break, and the backends against each other."""

_PROBE = """
import torch
g = torch.Generator().manual_seed(0)
x = torch.randn(10, 64, generator=g, dtype=torch.float64)
w = torch.randn(32, 64, generator=g, dtype=torch.float64)
print(torch.nn.functional.linear(x, w).numpy().tobytes().hex())
"""


def _env(extra: dict[str, str], cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MKL_CBWR", "PYTEST_"))}
    path = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(extra, PYTHONPATH=path, MPCIL_TEST_CACHE=str(cache), MKL_NUM_THREADS="1")
    return env


def _product_bits(extra: dict[str, str], cache: Path) -> str:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE],
        env=_env(extra, cache),
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return out.stdout.strip()


def test_the_numeric_tests_pass_under_a_second_blas_path(mpcil_cache: Path) -> None:
    import torch

    if not torch.backends.mkl.is_available():
        pytest.skip("this torch has no MKL: MKL_CBWR selects nothing")
    if _product_bits({}, mpcil_cache) == _product_bits(SECOND_PATH, mpcil_cache):
        pytest.skip("MKL_CBWR=COMPATIBLE rounds as the default path on this CPU")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider"]
        + list(NUMERIC_MODULES),
        cwd=REPO,
        env=_env(SECOND_PATH, mpcil_cache),
        capture_output=True,
        text=True,
        timeout=900,
    )
    tail = (proc.stdout + proc.stderr)[-3000:]
    assert proc.returncode == 0, f"numeric tests under {SECOND_PATH}:\n{tail}"
    passed = re.search(r"(\d+) passed", proc.stdout)
    assert passed and int(passed.group(1)) >= 20, tail
