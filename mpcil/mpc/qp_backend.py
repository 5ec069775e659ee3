"""``qp`` backend: the MPC linearised about the centreline reference and condensed
(:mod:`mpcil.mpc.condense`), solved as a batch of dense QPs (float64) by a Mehrotra
predictor-corrector primal-dual interior point method, and differentiated through the KKT system
at the solution (OptNet / qpth-style adjoint: one solve with the Cholesky factor of the reduced
KKT matrix).

One production engine: the compiled kernel ``csrc/mpcil_qp.c`` (:mod:`mpcil.mpc.qp_kernel`),
which needs a C compiler. :class:`BatchedIPM` is the same algorithm written as a readable
batched-torch *reference* (``engine="torch"``): the tests compare the kernel with it to a
tolerance (not iteration by iteration), and the benchmark shows what compiling buys. It is not a
fallback: without a compiler the backend raises one line saying what is missing (docs/mpc.md).

The slacks of the soft lane constraint are eliminated analytically from every Newton system, so
each iteration factorises one ``N x N`` matrix per sample: ``K = Y^T diag(Omega) Y``.

Gradient (backward of ``u0``): with ``a = K^{-1} e_0 g`` (``g`` the incoming gradient of ``u0``),
``alpha = Y a`` and the final multipliers, the implicit function theorem on the (barrier-
perturbed) KKT system gives the gradients of the QP data::

    dL/dY = -(nu a^T + (Omega alpha) u^T),  dL/dy0 = -Omega alpha,
    dL/dc = -alpha (V - tau),               dL/dtau = c alpha,

with ``nu = c (V - tau) + lambda_+ - lambda_-``; torch autograd then carries them through the
condensing to ``x0`` and ``theta`` (including the linearisation point's ``sigma_0``).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from mpcil.mpc import qp_kernel
from mpcil.mpc.backend import Backend, SolveStatus
from mpcil.mpc.condense import CondensedQP, Condenser, steady_state_steer_gain
from mpcil.mpc.problem import MPCProblem
from mpcil.native.forksafe import ForkSafePool

NO_KERNEL = (
    "the qp backend needs a working C compiler to build its kernel (none of $CC, cc, "
    "gcc, clang found, or the build failed: see the warning above); install one, e.g. "
    "'apt-get install gcc', or pass engine='torch' for the slow pure-torch reference"
)


@dataclass
class IPMResult:
    """Final iterate of the batched IPM (per-sample tensors)."""

    u: torch.Tensor  # (B, N)
    s: torch.Tensor  # (B, n_lane)
    t: torch.Tensor  # (B, m) constraint slacks [plus | minus | s >= 0]
    lam: torch.Tensor  # (B, m) multipliers
    converged: torch.Tensor  # (B,) bool
    iterations: torch.Tensor  # (B,) int


class BatchedIPM:
    """Batched primal-dual IPM for :class:`CondensedQP` (Mehrotra predictor-corrector): the
    reference implementation of the kernel's algorithm (``engine="torch"``; docs/mpc.md).

    Constraints, flattened per sample as ``[plus (nv) | minus (nv) | slack (n_lane)]``::

        V - S + t_+ = b,   -V - S + t_- = b,   -s + t_s = 0,   t, lambda >= 0,

    with ``S`` the lane slacks padded with zeros on the hard rows.
    """

    def __init__(
        self,
        max_iter: int = 40,
        tol: float = 1e-9,
        tol_gap: float = 1e-11,
        step_fraction: float = 0.99,
    ) -> None:
        """Set the stopping rule and step fraction.

        Args:
            max_iter: iterations at most (>= 1).
            tol: tolerance of the primal and stationarity residuals.
            tol_gap: tolerance of the complementarity gap mu.
            step_fraction: the smallest fraction of the step to the boundary taken (the fraction
                rises to 1 as mu -> 0).

        Raises:
            ValueError: ``max_iter < 1`` or a tolerance <= 0.
        """
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        if not tol > 0 or not tol_gap > 0:
            raise ValueError(f"tol and tol_gap must be positive, got {tol}, {tol_gap}")
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.tol_gap = float(tol_gap)
        self.eta = float(step_fraction)
        self.lam_slack0 = 1.0  # initial multiplier of s >= 0, in units of rho_1
        self.trace: list | None = (
            None  # set to [] to record (mu, |r_p|, |r_u|, |r_s|) per iteration
        )

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _gz(v: torch.Tensor, s: torch.Tensor, nv: int) -> torch.Tensor:
        sp = torch.nn.functional.pad(s, (0, nv - s.shape[1]))
        return torch.cat([v - sp, -v - sp, -s], 1)

    @staticmethod
    def _step(
        t: torch.Tensor, dt: torch.Tensor, lam: torch.Tensor, dl: torch.Tensor
    ) -> torch.Tensor:
        """Largest ``alpha <= 1`` keeping ``t + alpha dt`` and ``lam + alpha dl`` >= 0: (B, 1)."""
        r = torch.minimum((dt / t).amin(1, keepdim=True), (dl / lam).amin(1, keepdim=True))
        return 1.0 / (-r).clamp(min=1.0)

    def weights(self, qp: CondensedQP, t: torch.Tensor, lam: torch.Tensor):
        """Reduced Newton weights ``w = lam/t`` and ``Omega`` (B, nv), and the lane-slack terms.

        Eliminating a lane slack ``s`` couples ``w_+``, ``w_-`` and ``w_s``; the reduced weight
        ``c + w_+ + w_- - (w_- - w_+)^2 / k`` is evaluated without cancellation as
        ``c + (q (w_+ + w_-) + 4 w_+ w_-) / k`` with ``q = 2 rho_2 + w_s``, ``k = q + w_+ + w_-``.

        Args:
            qp: the batch of QPs.
            t: constraint slacks (B, m).
            lam: multipliers (B, m).

        Returns:
            ``(w, Omega, (1/k, beta, g_+, g_-))``: the weights (B, m), the reduced diagonal (B, nv)
            and the lane-slack coupling terms (B, n_lane) each.
        """
        nv, nl = qp.Y.shape[1], qp.n_lane
        w = lam / t
        wp, wm, ws = w[:, :nl], w[:, nv : nv + nl], w[:, 2 * nv :]
        q = 2 * qp.rho2 + ws
        k_s = q + wp + wm
        inv_k = 1.0 / k_s
        beta = (wm - wp) * inv_k
        gp = (q + 2 * wm) * inv_k  # = 1 + beta
        gm = (q + 2 * wp) * inv_k  # = 1 - beta
        omega = qp.cost + w[:, :nv] + w[:, nv : 2 * nv]
        omega[:, :nl] = qp.cost[:, :nl] + (q * (wp + wm) + 4 * wp * wm) * inv_k
        return w, omega, (inv_k, beta, gp, gm)

    @staticmethod
    def factor(qp: CondensedQP, yt: torch.Tensor, omega: torch.Tensor):
        """Cholesky factor of the reduced Newton matrix ``K = Y^T diag(Omega) Y`` (B, N, N).

        Args:
            qp: the batch of QPs.
            yt: ``Y^T`` (B, N, nv), contiguous.
            omega: the reduced diagonal (B, nv).

        Returns:
            ``(L, info)``: the factors and torch's per-sample status (0: positive definite).
        """
        k = torch.bmm(yt, omega.unsqueeze(2) * qp.Y)
        chol, info = torch.linalg.cholesky_ex(k)
        return chol, info

    # ------------------------------------------------------------------ solve
    def solve(self, qp: CondensedQP, active: torch.Tensor | None = None) -> IPMResult:
        """Solve the batch by Mehrotra's predictor-corrector; samples converge and freeze one by one.

        Args:
            qp: the batch of condensed QPs.
            active: samples to solve (B,); the others are frozen at ``u = 0`` and reported as not
                converged. None: all.

        Returns:
            The primal and dual solution and each sample's convergence and iterations
            (:class:`IPMResult`).
        """
        y, y0, c, tau, b = qp.Y, qp.y0, qp.cost, qp.target, qp.bound
        bsz, nv, n = y.shape
        nl = qp.n_lane
        m = 2 * nv + nl
        rho1, rho2 = qp.rho1, qp.rho2
        dtype = y.dtype
        yt = y.transpose(1, 2).contiguous()
        y_max = y.abs().amax((1, 2))
        mu_floor = 0.1 * self.tol_gap
        h = torch.cat([b, b, b.new_zeros(nl)])
        finite = (
            torch.isfinite(y).flatten(1).all(1)
            & torch.isfinite(y0).all(1)
            & torch.isfinite(c).all(1)
            & torch.isfinite(tau).all(1)
        )
        if active is not None:
            finite &= active
        # starting point: u = 0, lane slacks covering the free response, t >= 1, lambda = 1
        u = y.new_zeros(bsz, n)
        v = y0.clone()
        s = (v[:, :nl].abs() - b[:nl]).clamp(min=0.0) + 1.0
        t = (h - self._gz(v, s, nv)).clamp(min=1.0)
        lam = torch.ones((bsz, m), dtype=dtype)
        lam[:, 2 * nv :] = self.lam_slack0 * rho1
        done = ~finite  # failed-before-start samples are frozen (reported as not converged)
        converged = torch.zeros(bsz, dtype=torch.bool)
        iters = torch.zeros(bsz, dtype=torch.long)
        u = torch.where(finite.unsqueeze(1), u, 0.0)
        for it in range(self.max_iter + 1):
            v = torch.baddbmm(y0.unsqueeze(2), y, u.unsqueeze(2)).squeeze(2)
            r_p = self._gz(v, s, nv) + t - h
            lp, lm, ls = lam[:, :nv], lam[:, nv : 2 * nv], lam[:, 2 * nv :]
            nu = c * (v - tau) + lp - lm
            r_u = torch.bmm(yt, nu.unsqueeze(2)).squeeze(2)
            r_s = 2 * rho2 * s + rho1 - lp[:, :nl] - lm[:, :nl] - ls
            mu = (t * lam).sum(1) / m
            lam_max = lam.amax(1)
            res_p = r_p.abs().amax(1)
            ok_u = r_u.abs().amax(1) <= self.tol * (1.0 + lam_max * y_max)
            ok_s = r_s.abs().amax(1) <= self.tol * (1.0 + lam_max)
            now = (res_p <= self.tol) & ok_u & ok_s & (mu <= self.tol_gap) & ~done
            res = res_p + r_u.abs().amax(1)
            converged |= now
            if self.trace is not None:
                self.trace.append(
                    (mu.clone(), r_p.abs().amax(1), r_u.abs().amax(1), r_s.abs().amax(1))
                )
            bad = ~torch.isfinite(mu) | ~torch.isfinite(res)
            done = done | now | bad
            if bool(done.all()) or it == self.max_iter:
                break
            iters += (~done).long()
            w, omega, (inv_k, beta, gp, gm) = self.weights(qp, t, lam)
            chol, _ = self.factor(qp, yt, omega)

            def direction(rc_over_t: torch.Tensor):
                xi = w * r_p - rc_over_t
                xp, xm, xs = xi[:, :nv], xi[:, nv : 2 * nv], xi[:, 2 * nv :]
                rho_v = xm - xp - nu
                rho_v[:, :nl] = beta * (r_s - xs) - gp * xp[:, :nl] + gm * xm[:, :nl] - nu[:, :nl]
                du = torch.cholesky_solve(torch.bmm(yt, rho_v.unsqueeze(2)), chol)
                dv = torch.bmm(y, du).squeeze(2)
                ds = (xp[:, :nl] + xm[:, :nl] + xs - r_s) * inv_k - beta * dv[:, :nl]
                dt = -r_p - self._gz(dv, ds, nv)
                dl = -rc_over_t - w * dt
                return du.squeeze(2), ds, dt, dl

            # predictor (affine scaling)
            du, ds, dt, dl = direction(lam)
            a_aff = self._step(t, dt, lam, dl)
            mu_aff = ((t + a_aff * dt) * (lam + a_aff * dl)).sum(1, keepdim=True) / m
            sigma = (mu_aff / mu.unsqueeze(1)).clamp(max=1.0) ** 3
            # corrector (centring + second-order term)
            rc = t * lam + dt * dl - (sigma * mu.unsqueeze(1)).clamp(min=mu_floor)
            du, ds, dt, dl = direction(rc / t)
            # step fraction max(eta, 1 - sqrt(mu)) -> 1 as mu -> 0 (Nocedal & Wright sec. 16.6):
            # a fixed 0.99 caps the final convergence at mu / 100 per iteration
            eta = torch.clamp(1.0 - mu.unsqueeze(1).sqrt(), min=self.eta)
            alpha = (eta * self._step(t, dt, lam, dl)).clamp(max=1.0)
            alpha = alpha * (~done).unsqueeze(1)
            u = u + alpha * du
            s = s + alpha * ds
            t = t + alpha * dt
            lam = lam + alpha * dl
        return IPMResult(u, s, t, lam, converged & finite & torch.isfinite(u).all(1), iters)

    # ------------------------------------------------------------------ adjoint
    def vjp_data(self, qp: CondensedQP, res: IPMResult, grad_u: torch.Tensor):
        """Gradients of ``L = grad_u . u*`` with respect to the QP data at the solution (implicit
        differentiation of the KKT conditions, paper sec. 4.3).

        Args:
            qp: the batch of QPs.
            res: their solution.
            grad_u: ``dL/du*`` (B, N).

        Returns:
            ``((g_Y, g_y0, g_c, g_tau), ok)``: the gradients, shaped as ``Y``, ``y0``, ``cost`` and
            ``target``, and a mask (B,) of the samples whose reduced matrix factored.
        """
        y, nv = qp.Y, qp.Y.shape[1]
        yt = y.transpose(1, 2).contiguous()
        _, omega, _ = self.weights(qp, res.t, res.lam)
        chol, info = self.factor(qp, yt, omega)
        a = torch.cholesky_solve(grad_u.unsqueeze(2), chol)  # (B, N, 1)
        alpha = torch.bmm(y, a).squeeze(2)  # (B, nv)
        v = torch.baddbmm(qp.y0.unsqueeze(2), y, res.u.unsqueeze(2)).squeeze(2)
        nu = qp.cost * (v - qp.target) + res.lam[:, :nv] - res.lam[:, nv : 2 * nv]
        oa = omega * alpha
        g_y = -(nu.unsqueeze(2) * a.transpose(1, 2) + oa.unsqueeze(2) * res.u.unsqueeze(1))
        g = (g_y, -oa, -alpha * (v - qp.target), alpha * qp.cost)
        ok = (info == 0) & torch.isfinite(a).flatten(1).all(1)
        return g, ok


@dataclass
class _QPContext:
    x0: Any  # torch engine: the leaf tensors of the graph; C engine: their shapes
    theta: Any
    qp: CondensedQP | None  # torch engine: the QP with its autograd graph to x0, theta
    result: IPMResult | None
    ok: np.ndarray
    arrays: dict[str, Any] | None = None  # C engine: data, final iterate, tangents, need_grad


class QPBackend(Backend):
    """Batched differentiable QP backend (see the module docstring and docs/mpc.md).

    Options:
        engine: ``"auto"`` or ``"c"`` (default: the compiled kernel of
            :mod:`mpcil.mpc.qp_kernel`; without a working C compiler a ``RuntimeError`` says
            so), or ``"torch"``: the batched-torch reference :class:`BatchedIPM` (same
            algorithm, 3-30x slower; for tests and comparisons).
        threads: threads over the batch for the C engine (default 2; torch uses its own).
        max_iter: IPM iteration budget (default 40; the batch exits early when all converged).
        tol: tolerance on the KKT residuals (primal absolute, dual relative to the largest
            multiplier; default 1e-9).
        tol_gap: tolerance on the mean complementarity ``t . lambda / m`` (default 1e-11).
        table_step: grid step (m) of the tabulated linearisation along the track (default 0.25).
    """

    name = "qp"
    ENGINES = ("auto", "c", "torch")

    def __init__(
        self,
        problem: MPCProblem,
        engine: str = "auto",
        threads: int = 2,
        max_iter: int = 40,
        tol: float = 1e-9,
        tol_gap: float = 1e-11,
        table_step: float = 0.25,
        **options: Any,
    ) -> None:
        """Validate the options, build the linearisation table and the engine for ``problem``.

        Args:
            problem: the MPC problem (paper sec. 4.3).
            engine: see the class docstring; likewise ``threads``, ``max_iter``, ``tol``,
                ``tol_gap``, ``table_step``.
            threads: threads over the batch (C engine).
            max_iter: IPM iteration budget.
            tol: KKT residual tolerance.
            tol_gap: complementarity tolerance.
            table_step: linearisation grid step (m).
            **options: nothing else is accepted.

        Raises:
            ValueError: an unknown option or a bad value.
            RuntimeError: ``engine="c"`` without a working C compiler.
        """
        if options:
            raise ValueError(
                f"unknown qp backend options {sorted(options)}; accepted: "
                "engine, threads, max_iter, tol, tol_gap, table_step"
            )
        if engine not in self.ENGINES:
            raise ValueError(f"unknown qp engine {engine!r}; accepted: {', '.join(self.ENGINES)}")
        if int(threads) != threads or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        super().__init__(
            problem,
            engine=engine,
            threads=threads,
            max_iter=max_iter,
            tol=tol,
            tol_gap=tol_gap,
            table_step=table_step,
        )
        self.condenser = Condenser(problem, table_step)
        self.ipm = BatchedIPM(max_iter, tol, tol_gap)
        self._lib = self._load_kernel() if engine in ("auto", "c") else None
        if engine in ("auto", "c") and self._lib is None:
            raise RuntimeError(NO_KERNEL)
        self._lib1 = qp_kernel.load(1) if self._lib is not None else None
        self.engine = "c" if self._lib is not None else "torch"
        self.threads = int(threads)
        self._pool = self._make_pool()
        cd = self.condenser
        self._chan = np.ascontiguousarray(cd.channel_index.numpy().astype(np.int32))
        self._bound = np.ascontiguousarray(cd.bound.numpy())
        track = problem.track
        # the kernel's copy of the linearisation: table rows, curvature knots (kept alive here)
        self._tables = [
            np.ascontiguousarray(a, dtype=np.float64)
            for a in (
                cd.table.values_np,
                cd.table.slopes_np,
                track.knots_sigma,
                track.knots_kappa,
                cd.kappa_slopes,
            )
        ]
        self._inject: np.ndarray | None = None
        self._set_constants()

    def inject_failure(self, samples: npt.ArrayLike) -> None:
        """Make the next :meth:`solve` fail on ``samples`` (indices or a boolean mask): their QP
        data are poisoned with NaN after the layer's input checks, so the real failure path
        (detection, fallback control, zero gradient, status flags) runs. For tests.

        Args:
            samples: sample indices or a boolean mask over the next batch.
        """
        self._inject = np.atleast_1d(np.asarray(samples))

    def _take_injection(self, bsz: int) -> np.ndarray:
        mask = np.zeros(bsz, bool)
        if self._inject is not None:
            mask[self._inject] = True
            self._inject = None
        return mask

    def build(self, x0: torch.Tensor, theta: torch.Tensor) -> CondensedQP:
        """The condensed QP of a batch with its autograd graph to the inputs (torch engine).

        Args:
            x0: initial states (B, nx).
            theta: cost parameters (B, n_theta).

        Returns:
            The :class:`mpcil.mpc.condense.CondensedQP`.
        """
        return self.condenser(x0, theta)

    # ------------------------------------------------------------------ C engine
    def _set_constants(self) -> None:
        """The kernel's per-problem configuration (:class:`mpcil.mpc.qp_kernel.QPConfig`, one
        with and one without the adjoint), made once (and again after unpickling: the pointer
        fields hold addresses of this copy's arrays)."""
        p, cd, ipm, tab = self.problem, self.condenser, self.ipm, self.condenser.table
        delta_col = p.state_names.index("delta") if p.action == "delta_rate" else -1
        a = qp_kernel.addr
        tables = dict(
            zip(("tab_vals", "tab_slopes", "knots", "kappa", "kslope"), map(a, self._tables))
        )
        self._configs = {
            grad: qp_kernel.QPConfig(
                horizon=p.horizon,
                nx=p.nx,
                n_channels=cd.n_channels,
                max_iter=ipm.max_iter,
                n_theta=p.n_theta,
                need_grad=int(grad),
                n_grid=tab.n,
                n_knots=len(p.track.knots_sigma),
                delta_col=delta_col,
                n_groups=cd.n_channels + 1,
                cost={"weights": 0, "setpoint": 1}[p.cost],
                reserved=0,
                rho1=p.lane_penalty_l1,
                rho2=p.lane_penalty_l2,
                tol=ipm.tol,
                tol_gap=ipm.tol_gap,
                eta=ipm.eta,
                lam_slack0=ipm.lam_slack0,
                s_min=tab.s_min,
                ds=tab.ds,
                v_x=p.v_x,
                step=p.v_x * p.dt,
                gain=steady_state_steer_gain(p),
                chan=a(self._chan),
                bound=a(self._bound),
                **tables,
            )
            for grad in (False, True)
        }
        self._config_refs = {grad: ctypes.byref(c) for grad, c in self._configs.items()}

    def _pieces(self, bsz: int) -> list[tuple[Any, int, int]]:
        """``(library, b0, b1)`` pieces of a batch: blocks of ``LANES`` samples split over the
        threads, and a remainder of 1-2 samples on the one-lane build (a padded SIMD block would
        cost more)."""
        lanes = qp_kernel.LANES
        tail = bsz % lanes if self._lib1 is not None and bsz % lanes <= 2 else 0
        full = bsz - tail
        blocks = -(-full // lanes)
        parts = min(self.threads, blocks)
        pieces = []
        if parts:
            edges = np.minimum(np.linspace(0, blocks, parts + 1).astype(int) * lanes, full).tolist()
            pieces = [(self._lib, b0, b1) for b0, b1 in zip(edges[:-1], edges[1:])]
        if tail:
            pieces.append((self._lib1, full, bsz))
        return pieces

    def _run(self, pieces: list[tuple[Any, int, int]], args: list[Any]) -> None:
        """Solve the pieces, the first on the calling thread and the others in the pool (ctypes
        releases the GIL)."""

        def call(lib: Any, b0: int, b1: int) -> Any:
            return lib.mpcil_qp_solve_blocks(b0, b1, *args)

        futures = (
            [self._pool.submit(call, *p) for p in pieces[1:]] if self._pool is not None else []
        )
        for p in pieces[:1] if self._pool is not None else pieces:
            call(*p)
        for f in futures:
            f.result()

    def _solve_c(self, x0: np.ndarray, theta: np.ndarray, poison: np.ndarray, need_grad: bool):
        """Cost weights, linearisation, condensing, IPM and, with ``need_grad``, the unit-seed
        adjoint ``d u0 / d (x0, theta)`` in the kernel (``u0`` is one scalar per sample, so the
        VJP of any incoming gradient is a multiple of it). The outputs are views of two fresh
        buffers (they live on in the context until the backward)."""
        p = self.problem
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        theta = np.ascontiguousarray(theta, dtype=np.float64)
        if poison.any():
            x0 = x0.copy()
            x0[poison, 3] = np.nan  # non-finite QP data: the kernel's failure path
        bsz, n, nx, nth = x0.shape[0], p.horizon, p.nx, p.n_theta
        m = 2 * self.condenser.nv + n
        widths = {"u": n, "s": n, "t": m, "lam": m, "Jx": nx, "Jth": nth}
        flo = np.zeros(bsz * sum(widths.values()))  # the float outputs, one after the other
        ints = np.zeros((3, bsz), np.int32)  # iterations, status, gradient ok
        base_f, base_i = flo.__array_interface__["data"][0], ints.__array_interface__["data"][0]
        out: dict[str, Any] = {}  # the output arrays, and need_grad
        addr, off = {}, 0
        for k, w in widths.items():
            out[k] = flo[off : off + bsz * w].reshape(bsz, w)
            addr[k] = base_f + 8 * off
            off += bsz * w
        out.update(iters=ints[0], status=ints[1], gok=ints[2])
        io = qp_kernel.QPIO(
            x0=x0.__array_interface__["data"][0],
            theta=theta.__array_interface__["data"][0],
            u=addr["u"],
            s=addr["s"],
            t=addr["t"],
            lam=addr["lam"],
            iters=base_i,
            status=base_i + 4 * bsz,
            jac_x0=addr["Jx"],
            jac_theta=addr["Jth"],
            grad_ok=base_i + 8 * bsz,
        )
        args = [self._config_refs[bool(need_grad)], ctypes.byref(io)]
        self._run(self._pieces(bsz), args)
        out["need_grad"] = need_grad
        return out

    # ------------------------------------------------------------------ interface
    def solve(
        self, x0: np.ndarray, theta: np.ndarray, need_grad: bool = True
    ) -> tuple[np.ndarray, SolveStatus, _QPContext]:
        """Solve the batch; the linearised, condensed QP by the batched interior point (C
        kernel or torch engine), with the KKT adjoint prepared when ``need_grad``.

        Args:
            x0: initial states (B, nx), float64.
            theta: cost parameters (B, n_theta), float64.
            need_grad: False when no backward will follow (see :meth:`Backend.solve`).

        Returns:
            ``(u0, status, ctx)``: first controls (B, nu), per-sample status, the context of
            :meth:`vjp`.
        """
        p = self.problem
        x0 = np.asarray(x0, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        bsz = x0.shape[0]
        poison = self._take_injection(bsz)
        if self.engine == "c":
            arr = self._solve_c(x0, theta, poison, need_grad)
            ok = arr["status"] == 0
            u_all, iters = arr["u"], arr["iters"].astype(int)
            ctx = _QPContext(x0.shape, theta.shape, None, None, ok, arr)
        else:
            x0_t = torch.as_tensor(x0).clone().requires_grad_(True)
            th_t = torch.as_tensor(theta).clone().requires_grad_(True)
            with torch.enable_grad():
                qp = self.build(x0_t, th_t)
            data = qp.detached()
            if poison.any():
                data.y0 = data.y0.clone()
                data.y0[torch.as_tensor(poison)] = float("nan")
            with torch.no_grad():
                res = self.ipm.solve(data)
            ok = res.converged.numpy().copy()
            u_all, iters = res.u.numpy(), res.iterations.numpy().astype(int)
            ctx = _QPContext(x0_t, th_t, qp, res, ok)
        u0 = u_all[:, :1].copy()
        fallback = p.fallback_control(np.asarray(x0))
        u0[~ok] = fallback[~ok]
        u0[~np.isfinite(u0)] = 0.0
        status = SolveStatus(ok.copy(), iters, ~ok)
        return u0, status, ctx

    def vjp(self, ctx: _QPContext, grad_u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``grad_u0^T d u0 / d (x0, theta)``; the KKT adjoint at the IPM solution (paper sec. 3.2).

        Args:
            ctx: the context of :meth:`solve`.
            grad_u0: incoming gradient (B, nu).

        Returns:
            ``(grad_x0, grad_theta)``, (B, nx) and (B, n_theta); zero for fallback samples.
        """
        g = np.asarray(grad_u0, dtype=np.float64).reshape(-1).copy()
        g[~ctx.ok] = 0.0
        if ctx.arrays is not None:
            if not ctx.arrays["need_grad"]:
                raise RuntimeError("vjp after a solve with need_grad=False")
            bad = ~(ctx.ok & (ctx.arrays["gok"] != 0))
            gx, gth = g[:, None] * ctx.arrays["Jx"], g[:, None] * ctx.arrays["Jth"]
            gx[bad] = 0.0
            gth[bad] = 0.0
            return gx, gth
        assert ctx.qp is not None and ctx.result is not None  # the torch engine keeps both
        n = ctx.qp.horizon
        gt = torch.as_tensor(g).reshape(-1, 1)
        grad_u = torch.cat([gt, gt.new_zeros(gt.shape[0], n - 1)], 1)
        with torch.no_grad():
            (g_y, g_y0, g_c, g_tau), ok2 = self.ipm.vjp_data(ctx.qp.detached(), ctx.result, grad_u)
        keep = ok2.unsqueeze(1)
        g_y = torch.where(keep.unsqueeze(2), g_y, 0.0)
        g_y0, g_c, g_tau = (torch.where(keep, t, 0.0) for t in (g_y0, g_c, g_tau))
        qp = ctx.qp
        outs, gr = [], []
        for out, gk in ((qp.Y, g_y), (qp.y0, g_y0), (qp.cost, g_c), (qp.target, g_tau)):
            if out.requires_grad:
                outs.append(out)
                gr.append(gk)
        gx, gth = torch.autograd.grad(
            outs, [ctx.x0, ctx.theta], gr, allow_unused=True, retain_graph=True
        )
        gx = np.zeros(tuple(ctx.x0.shape)) if gx is None else gx.numpy().copy()
        gth = np.zeros(tuple(ctx.theta.shape)) if gth is None else gth.numpy().copy()
        gx[~ctx.ok] = 0.0
        gth[~ctx.ok] = 0.0
        return gx, gth

    def close(self) -> None:
        """Shut down the thread pool; later solves run on the calling thread."""
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

    def __getstate__(self) -> dict[str, Any]:  # the thread pool and the library are per process
        state = self.__dict__.copy()
        state["_pool"] = None
        state["_lib"] = None
        state["_lib1"] = None
        state.pop("_configs", None)  # ctypes structs holding this copy's addresses
        state.pop("_config_refs", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._set_constants()  # addresses of this copy's arrays
        if self.engine == "c":
            self._lib = self._load_kernel()
            if self._lib is None:
                raise RuntimeError(NO_KERNEL)
            self._lib1 = qp_kernel.load(1)
        self._pool = self._make_pool()

    @staticmethod
    def _load_kernel():
        return qp_kernel.load()

    def _make_pool(self) -> ForkSafePool | None:
        """The helper threads (a pool made again in a forked child: :mod:`mpcil.native.forksafe`)."""
        return ForkSafePool(self.threads - 1) if self.threads > 1 and self.engine == "c" else None
