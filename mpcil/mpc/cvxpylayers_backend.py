"""``cvxpylayers`` backend: the same linearised, condensed QP as the ``qp`` backend
(:mod:`mpcil.mpc.condense`, same data), solved and differentiated by cvxpylayers 1.2 (diffcp
with Clarabel, dense derivative). The reference for parity tests and the benchmark; slow.

DPP parametrisation (parameters enter affinely, never multiplied together)::

    min  || Yc u + yc ||^2 + rho_1 1^T s + rho_2 ||s||^2
    s.t. |Y_lane u + y0_lane| <= w/2 + s,  s >= 0,   |Y_hard u + y0_hard| <= b_hard

with ``Yc = sqrt(c/2) Y`` and ``yc = sqrt(c/2) (y0 - tau)`` on the cost rows (d, phi, u).
Gradients: torch autograd through the layer and through the condensing to ``x0`` and ``theta``.

Status: cvxpylayers 1.2 drops the solver's status (diffcp's Clarabel path returns an iterate
even for an infeasible problem, with no error), so a sample counts as converged only if its
solution is finite and satisfies the hard boxes ``|Y_hard u + y0_hard| <= b_hard`` to
``feasibility_tol``; the soft lane is feasible for any start. A start the boxes cannot contain
(e.g. ``|phi| > 0.8`` rad that one step cannot bring back) is reported as not converged and gets
the fallback control and a zero gradient, as on the other backends. Iteration counts are not
exposed by cvxpylayers and are reported as 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mpcil.mpc.backend import Backend, SolveStatus
from mpcil.mpc.condense import Condenser
from mpcil.mpc.problem import MPCProblem


@dataclass
class _CvxpyContext:
    x0: torch.Tensor
    theta: torch.Tensor
    u0: torch.Tensor | None  # with graph; None when the solver raised
    ok: np.ndarray


class CvxpyLayersBackend(Backend):
    """Reference QP backend through ``cvxpylayers.torch.CvxpyLayer``.

    Options:
        table_step: grid step (m) of the tabulated linearisation (as for ``qp``).
        solver_args: passed to the layer (default: Clarabel with tight tolerances, dense
            derivative, serial).
        feasibility_tol: largest violation of a hard box (rad, rad/s) a converged solution may
            have (default 1e-6; Clarabel's own feasibility tolerance is 1e-11).
    """

    name = "cvxpylayers"

    def __init__(
        self,
        problem: MPCProblem,
        table_step: float = 0.25,
        solver_args: dict[str, Any] | None = None,
        feasibility_tol: float = 1e-6,
        **options: Any,
    ) -> None:
        """Build the cvxpylayers problem for ``problem``.

        Args:
            problem: the MPC problem (paper sec. 4.3).
            table_step: see the class docstring.
            solver_args: see the class docstring.
            feasibility_tol: see the class docstring.
            **options: other backend options (none are accepted).
        """
        if options:
            raise ValueError(
                f"unknown cvxpylayers backend options {sorted(options)}; accepted: "
                "table_step, solver_args, feasibility_tol"
            )
        if not feasibility_tol > 0:
            raise ValueError(f"feasibility_tol must be > 0, got {feasibility_tol}")
        super().__init__(
            problem, table_step=table_step, solver_args=solver_args, feasibility_tol=feasibility_tol
        )
        self.feasibility_tol = float(feasibility_tol)
        import cvxpy as cp
        from cvxpylayers.torch import CvxpyLayer

        self.condenser = Condenser(problem, table_step)
        n = problem.horizon
        nv = self.condenser.nv
        sl = self.condenser.row_slices()
        self.cost_rows = np.r_[
            np.arange(nv)[sl["d"]], np.arange(nv)[sl["phi"]], np.arange(nv)[sl["u"]]
        ]
        nc = self.cost_rows.size
        bound = self.condenser.bound.numpy()
        nl = n
        u = cp.Variable(n)
        s = cp.Variable(nl)
        yc = cp.Parameter((nc, n))
        oc = cp.Parameter(nc)
        yb = cp.Parameter((nv, n))
        ob = cp.Parameter(nv)
        v = yb @ u + ob
        objective = (
            cp.sum_squares(yc @ u + oc)
            + problem.lane_penalty_l1 * cp.sum(s)
            + problem.lane_penalty_l2 * cp.sum_squares(s)
        )
        constraints = [
            v[:nl] <= bound[:nl] + s,
            -v[:nl] <= bound[:nl] + s,
            s >= 0,
            v[nl:] <= bound[nl:],
            -v[nl:] <= bound[nl:],
        ]
        prob = cp.Problem(cp.Minimize(objective), constraints)
        if not prob.is_dpp():
            raise RuntimeError("internal error: the cvxpylayers QP is not DPP")
        self.layer = CvxpyLayer(prob, parameters=[yc, oc, yb, ob], variables=[u])
        self.solver_args = solver_args or {
            "solve_method": "Clarabel",
            "mode": "dense",
            "n_jobs_forward": 1,
            "n_jobs_backward": 1,
            "tol_gap_abs": 1e-11,
            "tol_gap_rel": 1e-11,
            "tol_feas": 1e-11,
            "tol_ktratio": 1e-9,
            "max_iter": 200,
        }

    def _solve_torch(self, x0: torch.Tensor, theta: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """All controls ``u`` (B, N), differentiable (torch autograd), and the condensed QP."""
        qp = self.condenser(x0, theta)
        rows = torch.as_tensor(self.cost_rows)
        sc = torch.sqrt(0.5 * qp.cost[:, rows])
        yc = sc.unsqueeze(2) * qp.Y[:, rows]
        oc = sc * (qp.y0[:, rows] - qp.target[:, rows])
        (u,) = self.layer(yc, oc, qp.Y, qp.y0, solver_args=self.solver_args)
        return u, qp

    def _feasible(self, qp: Any, u: torch.Tensor) -> np.ndarray:
        """Per sample: ``u`` finite and within the hard boxes to ``feasibility_tol``."""
        with torch.no_grad():
            n = self.problem.horizon
            v = torch.einsum("bvn,bn->bv", qp.Y[:, n:], u) + qp.y0[:, n:]
            excess = (v.abs() - qp.bound[n:]).clamp(min=0.0).amax(1)
            finite = torch.isfinite(u).all(1)
            return (finite & (excess <= self.feasibility_tol)).numpy().copy()

    def solve(
        self, x0: np.ndarray, theta: np.ndarray, need_grad: bool = True
    ) -> tuple[np.ndarray, SolveStatus, _CvxpyContext]:
        """Solve the batch; the reference QP through cvxpylayers (a solver error on the batch
        falls back for every sample).

        Args:
            x0: initial states (B, nx), float64.
            theta: cost parameters (B, n_theta), float64.
            need_grad: False when no backward will follow (see :meth:`Backend.solve`).

        Returns:
            ``(u0, status, ctx)``: first controls (B, nu), per-sample status, the context of
            :meth:`vjp`.
        """
        p = self.problem
        x0_t = torch.as_tensor(np.asarray(x0, dtype=np.float64)).clone().requires_grad_(True)
        th_t = torch.as_tensor(np.asarray(theta, dtype=np.float64)).clone().requires_grad_(True)
        bsz = x0_t.shape[0]
        try:
            with torch.enable_grad():  # MPCLayer calls solve() under no_grad
                u, qp = self._solve_torch(x0_t, th_t)
                u0 = u[:, :1]
            ok = self._feasible(qp, u.detach())
        except Exception:  # noqa: BLE001 - a solver failure must never crash a run
            u0, ok = None, np.zeros(bsz, bool)
        fallback = p.fallback_control(np.asarray(x0))
        out = fallback.copy()
        if u0 is not None:
            out[ok] = u0.detach().numpy()[ok]
        status = SolveStatus(ok.copy(), np.zeros(bsz, int), ~ok)
        return out, status, _CvxpyContext(x0_t, th_t, u0, ok)

    def vjp(self, ctx: _CvxpyContext, grad_u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``grad_u0^T d u0 / d (x0, theta)``; cvxpylayers' differentiation of the conic program.

        Args:
            ctx: the context of :meth:`solve`.
            grad_u0: incoming gradient (B, nu).

        Returns:
            ``(grad_x0, grad_theta)``, (B, nx) and (B, n_theta); zero for fallback samples.
        """
        gx = np.zeros(tuple(ctx.x0.shape))
        gth = np.zeros(tuple(ctx.theta.shape))
        if ctx.u0 is None or not ctx.ok.any():
            return gx, gth
        g = torch.as_tensor(np.asarray(grad_u0, dtype=np.float64)).reshape(-1, 1).clone()
        g[torch.as_tensor(~ctx.ok)] = 0.0
        gx_t, gth_t = torch.autograd.grad(
            ctx.u0, [ctx.x0, ctx.theta], g, allow_unused=True, retain_graph=True
        )
        if gx_t is not None:
            gx = gx_t.numpy().copy()
        if gth_t is not None:
            gth = gth_t.numpy().copy()
        gx[~ctx.ok] = 0.0
        gth[~ctx.ok] = 0.0
        return gx, gth
