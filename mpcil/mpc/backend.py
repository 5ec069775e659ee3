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
        """A status in which every sample converged.

        Args:
            batch: number of samples.
            iterations: iterations, one number or one per sample.

        Returns:
            The status.
        """
        it = np.broadcast_to(np.asarray(iterations, dtype=int), (batch,)).copy()
        return cls(np.ones(batch, bool), it, np.zeros(batch, bool))

    @property
    def n_failed(self) -> int:
        """Number of samples that fell back."""
        return int(np.count_nonzero(self.fallback))


class Backend(ABC):
    """Solves a batch of MPC problems and returns vector-Jacobian products of ``u0``.

    Backends work in float64 numpy; :class:`mpcil.mpc.MPCLayer` converts from and to torch.
    """

    name: str = "backend"

    def __init__(self, problem: MPCProblem, **options: Any) -> None:
        """Keep ``problem`` and the backend ``options`` (subclasses validate them).

        Args:
            problem: the MPC problem.
            **options: the backend's options.
        """
        self.problem = problem
        self.options = options

    @abstractmethod
    def solve(
        self, x0: np.ndarray, theta: np.ndarray, need_grad: bool = True
    ) -> tuple[np.ndarray, SolveStatus, Any]:
        """Solve the MPC problems of a batch (paper sec. 4.3, the lower level of sec. 3.1).

        Args:
            x0: initial states (B, nx), float64.
            theta: cost parameters (B, n_theta), float64.
            need_grad: False when no backward will follow: a backend may then skip what
                only :meth:`vjp` needs.

        Returns:
            ``(u0, status, ctx)``: the first controls (B, nu) (the fallback control for a
            failed sample), the per-sample :class:`SolveStatus`, and an opaque context for
            :meth:`vjp` (e.g. the KKT factorisation).
        """

    @abstractmethod
    def vjp(self, ctx: Any, grad_u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vector-Jacobian product of ``u0`` (paper sec. 3.2: adjoint sensitivity).

        Args:
            ctx: the context returned by :meth:`solve`.
            grad_u0: the incoming gradient (B, nu).

        Returns:
            ``(grad_x0, grad_theta)`` = ``grad_u0^T d u0 / d (x0, theta)``, (B, nx) and
            (B, n_theta); zero for the samples that used the fallback.
        """
