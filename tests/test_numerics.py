"""What provenance.json records of a run's arithmetic (mpcil.tracking.numerics)."""

from __future__ import annotations

import torch

from mpcil.policies import mlp_c
from mpcil.tracking.numerics import cpu_model, numeric_environment


def test_the_numeric_environment_names_cpu_blas_threads_and_the_compiled_paths(monkeypatch):
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    monkeypatch.delenv("MKL_ENABLE_INSTRUCTIONS", raising=False)
    env = numeric_environment()
    assert env["cpu"] == cpu_model() and env["cpu"]
    assert env["torch_threads"] == torch.get_num_threads()
    assert env["blas_env"]["MKL_CBWR"] == "COMPATIBLE"
    assert "MKL_ENABLE_INSTRUCTIONS" not in env["blas_env"]
    assert env["compiled_network"] is mlp_c.available()
    if torch.backends.mkl.is_available():
        assert "Math Kernel Library" in env["torch_blas"]
