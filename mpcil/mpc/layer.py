"""``MPCLayer``: the MPC as a differentiable torch module (paper sec. 3.2).

Forward solves a batch of MPC problems; backward is the implicit-function-theorem VJP of the
first control ``u0`` with respect to the initial state ``x0`` and the parameters ``theta``.
Backends are imported lazily so that optional solvers are needed only when used.

Input handling (the same for every backend, done here so that no backend sees it):

- Floating inputs (float16/32/64, bfloat16) keep their dtype; ``u0`` has the dtype of ``x0``.
- Integer and bool inputs, and array-likes (numpy arrays, lists), are cast to float64: a state
  such as ``d = 1`` is a number of metres, not a request for an integer control.
- Complex inputs are rejected with a ``TypeError``.
- An empty batch (B = 0) returns a ``(0, nu)`` tensor without calling the backend; it stays on
  the autograd graph of ``x0`` and ``theta`` (their gradients are empty), and ``status`` is an
  empty :class:`SolveStatus`.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from mpcil.core.track import Track
from mpcil.mpc.backend import Backend, SolveStatus
from mpcil.mpc.problem import MPCProblem

BACKENDS = {
    "casadi": ("mpcil.mpc.casadi_backend", "CasadiBackend"),
    "qp": ("mpcil.mpc.qp_backend", "QPBackend"),
    "cvxpylayers": ("mpcil.mpc.cvxpylayers_backend", "CvxpyLayersBackend"),
}


def make_backend(name: str, problem: MPCProblem, **options: Any) -> Backend:
    """Build the backend ``name`` that solves ``problem`` (paper sec. 4.3).

    Args:
        name: ``"qp"``, ``"casadi"`` or ``"cvxpylayers"`` (:data:`BACKENDS`).
        problem: the MPC problem (model, horizon, cost, constraints).
        **options: the backend's own options (docs/mpc.md, docs/mpc_casadi.md).

    Returns:
        The backend, ready to :meth:`~mpcil.mpc.backend.Backend.solve`.

    Raises:
        ValueError: an unknown backend name (the message lists the accepted ones).
    """
    if name not in BACKENDS:
        raise ValueError(f"unknown MPC backend {name!r}; accepted: {', '.join(BACKENDS)}")
    module, cls = BACKENDS[name]
    return getattr(importlib.import_module(module), cls)(problem, **options)


def _as_float(value: npt.ArrayLike | torch.Tensor, name: str) -> torch.Tensor:
    """``value`` as a floating tensor: floats unchanged, integers/bools/array-likes as float64."""
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"{name} must be a tensor of real numbers, got {type(value).__name__} ({exc})"
            ) from None
    if value.is_floating_point():
        return value
    if value.is_complex():
        raise TypeError(
            f"{name} has dtype {value.dtype}; accepted: real tensors (float, or "
            "integer/bool, which are cast to float64)"
        )
    return value.to(torch.float64)


class _MPCFunction(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, x0: torch.Tensor, theta: torch.Tensor, layer: "MPCLayer", need_grad: bool
    ) -> torch.Tensor:
        x0_np = x0.detach().cpu().double().numpy()
        th_np = theta.detach().cpu().double().numpy()
        if not (np.isfinite(x0_np).all() and np.isfinite(th_np).all()):
            bad = ~(np.isfinite(x0_np).all(1) & np.isfinite(th_np).all(1))
            raise ValueError(
                f"x0/theta contain non-finite values in samples {np.flatnonzero(bad).tolist()}"
            )
        u0, status, solver_ctx = layer.backend.solve(x0_np, th_np, need_grad=need_grad)
        layer._record(status)
        ctx.layer, ctx.solver_ctx = layer, solver_ctx
        ctx.dtype, ctx.device = x0.dtype, x0.device
        ctx.theta_dtype = theta.dtype
        return torch.as_tensor(u0, dtype=x0.dtype, device=x0.device)

    @staticmethod
    def backward(ctx: Any, grad_u0: torch.Tensor) -> tuple[Any, ...]:
        g = grad_u0.detach().cpu().double().numpy()
        gx, gth = ctx.layer.backend.vjp(ctx.solver_ctx, g)
        gx_t = torch.as_tensor(gx, dtype=ctx.dtype, device=ctx.device)
        gth_t = torch.as_tensor(gth, dtype=ctx.theta_dtype, device=ctx.device)
        return gx_t, gth_t, None, None


class MPCLayer(torch.nn.Module):
    """The MPC of paper sec. 4.3 as a layer: ``u0 = MPCLayer(...)(x0, theta)``.

    Args:
        track: the road (its curvature is known along the horizon).
        action: ``"delta"`` (u = steering angle) or ``"delta_rate"`` (u = steering rate, delta
            appended to the state).
        d_la: lookahead distance in metres; ``horizon = round(d_la / (v_x dt))``.
        cost: ``"weights"`` (theta = log W_d, log W_phi, log W_u, d_bar) or ``"setpoint"``
            (theta = d_bar, phi_bar, log W_u).
        backend: ``"casadi"`` (nonlinear problem, implicit KKT gradient), ``"qp"`` (batched
            linearised QP in torch) or ``"cvxpylayers"`` (the same QP, reference).
        **options: backend options (see docs/mpc.md) and ``MPCProblem`` fields such as
            ``lane_penalty_l1``.
    """

    def __init__(
        self,
        track: Track,
        action: str = "delta",
        d_la: float = 30.0,
        cost: str = "weights",
        backend: str = "casadi",
        **options: Any,
    ) -> None:
        super().__init__()
        problem_fields = {
            k: options.pop(k) for k in list(options) if k in MPCProblem.__dataclass_fields__
        }
        self.problem = MPCProblem(track, action, d_la, cost, **problem_fields)
        self.backend_name = backend
        self.backend = make_backend(backend, self.problem, **options)
        self.status: SolveStatus | None = None
        self.failures = 0  # samples that fell back since the last reset_failures()
        self.solves = 0

    @property
    def state_names(self) -> tuple[str, ...]:
        """Columns of ``x0``: ``(beta, yaw_rate, sigma, d, phi[, delta])`` (paper sec. 4.3)."""
        return self.problem.state_names

    @property
    def theta_names(self) -> tuple[str, ...]:
        """Columns of ``theta``: the learnable cost parameters of the chosen ``cost``."""
        return self.problem.theta_names

    @property
    def horizon(self) -> int:
        """N = round(d_la / (v_x dt)) steps (paper sec. 4.3)."""
        return self.problem.horizon

    @property
    def nx(self) -> int:
        """Number of state columns (5, or 6 with ``action="delta_rate"``)."""
        return self.problem.nx

    @property
    def n_theta(self) -> int:
        """Number of ``theta`` columns."""
        return self.problem.n_theta

    def _record(self, status: SolveStatus) -> None:
        # plain attributes (not parameters or submodules): skip nn.Module.__setattr__, which
        # costs more than a small batch's solve
        object.__setattr__(self, "status", status)
        object.__setattr__(self, "failures", self.failures + status.n_failed)
        object.__setattr__(self, "solves", self.solves + status.converged.size)

    def reset_failures(self) -> int:
        """Clear the failure counter (training logs it per epoch).

        Returns:
            The number of samples that fell back since the last reset.
        """
        n, self.failures, self.solves = self.failures, 0, 0
        return n

    def forward(self, x0: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Solve the batch of MPC problems and return the first controls (paper sec. 3.2).

        Args:
            x0: initial states (B, nx), columns :attr:`state_names`; integer or bool inputs
                are cast to float64, B = 0 is allowed.
            theta: cost parameters (B, n_theta) or (n_theta,) shared by the batch, columns
                :attr:`theta_names`.

        Returns:
            ``u0`` (B, nu) in the dtype of ``x0``. Gradients flow to ``x0`` and ``theta``
            (implicit function theorem at the solution); a sample whose solve failed gets
            the fallback control and a zero gradient, and is counted in :attr:`failures`.

        Raises:
            ValueError: a shape that is not (B, nx) / (B, n_theta), or non-finite values
                (the message names the samples).
            TypeError: complex or non-numeric inputs.
        """
        x0 = _as_float(x0, "x0")
        theta = _as_float(theta, "theta")
        if x0.dim() != 2 or x0.shape[1] != self.nx:
            raise ValueError(
                f"x0 must have shape (B, {self.nx}) with columns {self.state_names}, "
                f"got {tuple(x0.shape)}"
            )
        if theta.dim() == 1:
            theta = theta.expand(x0.shape[0], -1)
        if theta.shape != (x0.shape[0], self.n_theta):
            raise ValueError(
                f"theta must have shape (B, {self.n_theta}) with columns "
                f"{self.theta_names}, got {tuple(theta.shape)}"
            )
        if x0.shape[0] == 0:
            self._record(SolveStatus.ok(0))
            # (0, nu) on the graph of both inputs: backward yields their (empty) gradients
            zero = x0[:, :1].sum(1, keepdim=True) * 0.0 + theta[:, :1].sum(1, keepdim=True) * 0.0
            return zero.to(x0.dtype).expand(0, self.problem.nu)
        need_grad = torch.is_grad_enabled() and (x0.requires_grad or theta.requires_grad)
        return _MPCFunction.apply(x0, theta, self, need_grad)

    def extra_repr(self) -> str:
        """The problem's settings for ``repr``.

        Returns:
            ``action=..., d_la=..., horizon=..., cost=..., backend=...``.
        """
        p = self.problem
        return (
            f"action={p.action}, d_la={p.d_la}, horizon={p.horizon}, cost={p.cost}, "
            f"backend={self.backend_name}"
        )
