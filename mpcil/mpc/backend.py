"""The interface every MPC backend implements, and the per-sample solver status."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcil.mpc.problem import MPCProblem


@dataclass
class SolveStatus:
    """Per-sample outcome of the last forward call (arrays of length B)."""

    converged: np.ndarray  # bool
    iterations: np.ndarray  # int
    fallback: np.ndarray  # bool: the fallback control was returned, gradient zeroed

    @classmethod
    def ok(cls, batch: int, iterations: np.ndarray | int = 0) -> "SolveStatus":
        it = np.broadcast_to(np.asarray(iterations, dtype=int), (batch,)).copy()
        return cls(np.ones(batch, bool), it, np.zeros(batch, bool))

    @property
    def n_failed(self) -> int:
        return int(np.count_nonzero(self.fallback))


class Backend(ABC):
    """Solves a batch of MPC problems and returns vector-Jacobian products of ``u0``.

    Backends work in float64 numpy; :class:`mpcil.mpc.MPCLayer` converts from and to torch.
    """

    name: str = "backend"

    def __init__(self, problem: MPCProblem, **options: Any) -> None:
        self.problem = problem
        self.options = options

    @abstractmethod
    def solve(
        self, x0: np.ndarray, theta: np.ndarray, need_grad: bool = True
    ) -> tuple[np.ndarray, SolveStatus, Any]:
        """Solve for ``x0`` (B, nx), ``theta`` (B, n_theta). Returns ``u0`` (B, nu), the status
        and an opaque context kept for :meth:`vjp` (e.g. the KKT factorisation). With
        ``need_grad=False`` (no backward will follow) a backend may skip that preparation."""

    @abstractmethod
    def vjp(self, ctx: Any, grad_u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(grad_x0, grad_theta)`` = ``grad_u0^T d u0 / d (x0, theta)``; zero for samples that
        used the fallback."""
