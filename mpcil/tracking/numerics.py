"""What a run's numbers depend on beyond its config: the CPU, torch's BLAS and its code path,
the thread counts, and whether the compiled closed-loop paths were there (a run's
``provenance.json``; docs/development.md, "Reproducibility").

Two runs of one config reproduce each other bit for bit when these agree (and the library
versions do); across CPUs they agree to rounding.
"""

from __future__ import annotations

import os
import platform
from typing import Any

BLAS_ENV = ("MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
"""The environment variables that choose MKL's code path and threads."""


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string.

    Returns:
        e.g. ``AMD EPYC`` or ``Intel(R) Xeon(R) ...``.
    """
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def numeric_environment() -> dict[str, Any]:
    """The run's arithmetic: CPU, torch's BLAS and threads, the BLAS environment, and the
    compiled paths of the closed loop (features and network in C: the path of record where
    present, else torch and numpy, equal to rounding).

    Returns:
        A JSON-ready dict.
    """
    import torch

    from mpcil.core import features_c
    from mpcil.policies import mlp_c

    config = torch.__config__.show()
    blas = next(
        (line.strip(" -") for line in config.splitlines() if "Math Kernel Library" in line),
        "MKL" if torch.backends.mkl.is_available() else "not MKL",
    )
    return {
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "torch_blas": blas,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "blas_env": {k: os.environ[k] for k in BLAS_ENV if k in os.environ},
        "compiled_features": features_c.library() is not None,
        "compiled_network": mlp_c.available(),
    }
