"""CasADi backend: the nonlinear MPC of paper sec. 4.3 with implicit KKT gradients (sec. 3.2).

Forward: a multiple-shooting SQP on the exact problem of :class:`mpcil.mpc.problem.MPCProblem`
(RK4 of f with CasADi-generated derivatives, soft lane with exact L1 + quadratic penalty, hard
boxes). Each QP (linearised dynamics, the cost's exact Hessian) is solved by a Riccati-based
Mehrotra interior point. All of it is C: CasADi generates the model code, the solver is
hand-written (``mpcil/mpc/csrc/mpcil_sqp.c``), both are compiled once and cached
(:mod:`mpcil.mpc.codegen`); the batch is split over ``threads`` threads.

Backward: the implicit function theorem on the KKT conditions at the solution. The exact
Lagrangian Hessian and the final interior-point active set (``Sigma = lambda / t``) give one LQ
problem per sample; its Riccati factorisation yields ``d u0 / d x0 = K_0`` and a single forward
sweep the adjoint for ``theta``. The full Jacobian is never formed.

Without a C compiler (or with ``codegen=False``) the backend solves with CasADi's interpreted
IPOPT and differentiates with a dense reduced-KKT solve in numpy: the same problem and the same
gradients, about two orders of magnitude slower. See docs/mpc_casadi.md.
"""

from __future__ import annotations

import ctypes
import math
import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mpcil.mpc import codegen
from mpcil.mpc.backend import Backend, SolveStatus
from mpcil.mpc.problem import MPCProblem
from mpcil.native.forksafe import ForkSafePool

DEFAULTS: dict[str, Any] = {
    "tol": 1e-8,  # SQP: defects and reduced gradient (or step) at convergence
    "max_iter": 20,  # SQP iterations; 0 makes every solve fail (test hook)
    "qp_tol": None,  # interior point residuals and mu; default tol / 100
    "qp_max_iter": 60,  # interior-point iterations per QP
    "threads": 2,  # threads over the batch (C engine)
    "codegen": True,  # compiled C engine; False: interpreted IPOPT + numpy KKT
    "warm_start": True,  # start from the previous solution (shifted by one step)
    "sigma_cap": 1e9,  # cap on lambda / t in the backward KKT (active constraints)
    "cache_dir": None,  # where compiled libraries live; default $MPCIL_CACHE or ~/.cache/mpcil
}

STATUS_TEXT = {
    0: "converged",
    1: "max_iter",
    2: "qp_failed",
    3: "nan",
    4: "riccati",
    5: "outside_curvature_window",
}

# scales for choosing the warm start: |x0 - guess_0| / scale must be <= 1 per component
_WARM_SCALE = {"beta": 0.05, "yaw_rate": 0.2, "sigma": 3.0, "d": 0.75, "phi": 0.15, "delta": 0.1}


class _Block:
    """Named C-contiguous arrays carved out of one buffer, so that ctypes needs one address
    look-up per call (``addr[name]`` = (address, bytes per sample))."""

    def __init__(self, dtype: Any, **shapes: tuple[int, ...]) -> None:
        sizes = {k: math.prod(v) for k, v in shapes.items()}
        buf = np.empty(sum(sizes.values()), dtype=dtype)
        base, item = buf.ctypes.data, buf.itemsize
        self.views: dict[str, np.ndarray] = {}
        self.addr: dict[str, tuple[int, int]] = {}
        off = 0
        for k, shape in shapes.items():
            self.views[k] = buf[off : off + sizes[k]].reshape(shape)
            self.addr[k] = (base + off * item, sizes[k] // max(shape[0], 1) * item)
            off += sizes[k]


@dataclass
class _Context:
    x0: np.ndarray
    theta: np.ndarray
    ok: np.ndarray
    data: dict[str, Any]  # compiled engine: the arrays and "_addr" (their addresses)


class CasadiBackend(Backend):
    """Nonlinear MPC solved by a code-generated SQP; exact implicit-function VJP.

    Options (see docs/mpc_casadi.md): ``tol``, ``max_iter``, ``qp_tol``, ``qp_max_iter``,
    ``threads``, ``codegen``, ``warm_start``, ``sigma_cap``, ``cache_dir``.
    """

    name = "casadi"

    def __init__(self, problem: MPCProblem, **options: Any) -> None:
        """Validate the options and build the solver for ``problem`` (the compiled SQP, or IPOPT without a compiler).

        Args:
            problem: the MPC problem (paper sec. 4.3).
            **options: see the class docstring.

        Raises:
            ValueError: an unknown option or a bad value (the message lists what is accepted).
        """
        unknown = sorted(set(options) - set(DEFAULTS))
        if unknown:
            raise ValueError(
                f"unknown CasADi backend option(s) {unknown}; accepted: "
                f"{', '.join(DEFAULTS)} (and MPCProblem fields)"
            )
        opts = {**DEFAULTS, **options}
        if not (opts["tol"] > 0):
            raise ValueError(f"tol must be > 0, got {opts['tol']!r}")
        if opts["qp_tol"] is None:
            opts["qp_tol"] = opts["tol"] * 1e-2
        for key in ("max_iter", "qp_max_iter", "threads"):
            if int(opts[key]) != opts[key] or opts[key] < (1 if key == "threads" else 0):
                raise ValueError(
                    f"{key} must be a non-negative integer (threads >= 1), got {opts[key]!r}"
                )
        super().__init__(problem, **opts)
        self.window = codegen.CurvatureWindow.for_problem(problem)
        self._lib = None
        if opts["codegen"]:
            self._lib, self.window = codegen.compiled_solver(problem, opts["cache_dir"])
        self.engine = "c" if self._lib is not None else "ipopt"
        self._ref = _IpoptReference(problem, opts) if self._lib is None else None
        # made again in a forked child (mpcil.native.forksafe): a copied executor would hang it
        self._pool = ForkSafePool(int(opts["threads"])) if int(opts["threads"]) > 1 else None
        self._nis = 5 + 2 * int(np.isfinite(problem.x_max).sum())  # slots per stage (NIS in C)
        if self._lib is not None and self._lib.mpcil_nis() != self._nis:
            raise RuntimeError(
                f"compiled CasADi solver has {self._lib.mpcil_nis()} inequality "
                f"slots per stage, expected {self._nis}: stale library cache?"
            )
        self._opts = self._opts_vector()
        self._warm_scale = np.array([_WARM_SCALE[s] for s in problem.state_names])
        self._prev: dict[str, np.ndarray] | None = None
        self.last_status_codes: np.ndarray | None = None  # per sample, see STATUS_TEXT
        self.last_qp_iterations: np.ndarray | None = None  # interior-point iterations per sample

    # ------------------------------------------------------------------ helpers
    def _opts_vector(self) -> codegen.SQPOptions:
        """The C solver's options (:class:`mpcil.mpc.codegen.SQPOptions`, ``csrc/mpcil_sqp.h``)."""
        p, o = self.problem, self.options
        if p.nx > codegen.MAX_NX:
            raise ValueError(
                f"the compiled CasADi solver takes at most {codegen.MAX_NX} states, got {p.nx}"
            )
        x_max = np.full(codegen.MAX_NX, np.inf)
        x_max[: p.nx] = p.x_max
        return codegen.SQPOptions(
            tol=o["tol"],
            qp_tol=o["qp_tol"],
            max_iter=int(o["max_iter"]),
            qp_max_iter=int(o["qp_max_iter"]),
            u_max=p.u_max,
            half_width=p.half_width,
            rho1=p.lane_penalty_l1,
            rho2=p.lane_penalty_l2,
            cost=0 if p.cost == "weights" else 1,
            n_theta=p.n_theta,
            sigma_cap=o["sigma_cap"],
            x_max=(ctypes.c_double * codegen.MAX_NX)(*x_max),
        )

    def _check_inputs(self, x0: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        x0 = np.ascontiguousarray(np.asarray(x0, dtype=np.float64))
        theta = np.ascontiguousarray(np.asarray(theta, dtype=np.float64))
        if x0.ndim != 2 or x0.shape[1] != p.nx:
            raise ValueError(
                f"x0 must have shape (B, {p.nx}) with columns {p.state_names}, got {x0.shape}"
            )
        if theta.shape != (x0.shape[0], p.n_theta):
            raise ValueError(
                f"theta must have shape (B, {p.n_theta}) with columns {p.theta_names}, "
                f"got {theta.shape}"
            )
        return x0, theta

    def _initial_guess(self, x0: np.ndarray, guess: dict[str, np.ndarray]) -> None:
        """Fill ``guess`` (X, U, S, T, L, init) per sample with the previous solution, primal
        and interior-point duals, unshifted or shifted by one step (whichever starts nearer
        ``x0``), when ``warm_start`` and the batch size matches; otherwise ``init = 0`` (cold:
        the solver rolls f out with ``u = 0``)."""
        guess["init"][:] = 0
        guess["X"][:, 0] = x0
        prev = self._prev
        if not (
            self.options["warm_start"]
            and prev is not None
            and prev["X"].shape[0] == x0.shape[0]
            and prev["ok"].any()
        ):
            return
        d_same = np.max(np.abs(prev["X"][:, 0] - x0) / self._warm_scale, axis=1)
        d_shift = np.max(np.abs(prev["X"][:, 1] - x0) / self._warm_scale, axis=1)
        use_same = prev["ok"] & (d_same <= np.minimum(d_shift, 1.0))
        use_shift = prev["ok"] & ~use_same & (d_shift <= 1.0)
        same_all, shift_all = use_same.all(), use_shift.all()
        for key in ("X", "U", "S", "T", "L"):
            if key not in prev or key not in guess:
                continue
            a, out = prev[key], guess[key]
            if same_all:
                out[...] = a
            elif shift_all:
                out[:, :-1], out[:, -1] = a[:, 1:], a[:, -1]
            else:
                out[use_same] = a[use_same]
                out[use_shift, :-1] = a[use_shift, 1:]
                out[use_shift, -1] = a[use_shift, -1]
        guess["init"][use_same | use_shift] = 2 if "T" in prev else 1
        guess["X"][:, 0] = x0

    def _run(self, fn: Any, base: list[tuple[int, int]], b: int) -> None:
        """Call ``fn(n, *addresses)`` on contiguous chunks of the batch, one per thread;
        ``base`` holds (address, bytes per sample) of C-contiguous batch-first arrays."""
        t = min(int(self.options["threads"]), b)
        bounds = [(i * b) // t for i in range(t + 1)]

        def chunk(i: int) -> None:
            lo, hi = bounds[i], bounds[i + 1]
            if hi > lo:
                fn(hi - lo, *[addr + lo * stride for addr, stride in base])

        if self._pool is None or t == 1:
            for i in range(t):
                chunk(i)
        else:
            list(self._pool.map(chunk, range(t)))

    # ------------------------------------------------------------------ solve
    def solve(
        self, x0: np.ndarray, theta: np.ndarray, need_grad: bool = True
    ) -> tuple[np.ndarray, SolveStatus, Any]:
        """Solve the batch; the nonlinear problem by the compiled SQP (or IPOPT without a
        compiler), warm-started from the last solution when ``warm_start``.

        Args:
            x0: initial states (B, nx), float64.
            theta: cost parameters (B, n_theta), float64.
            need_grad: False when no backward will follow (see :meth:`Backend.solve`).

        Returns:
            ``(u0, status, ctx)``: first controls (B, nu), per-sample status, the context of
            :meth:`vjp`.
        """
        x0, theta = self._check_inputs(x0, theta)
        if self._ref is not None:  # no compiled solver: the IPOPT reference
            b, n, nx = x0.shape[0], self.problem.horizon, self.problem.nx
            guess: dict[str, np.ndarray] = {
                "X": np.zeros((b, n + 1, nx)),
                "U": np.zeros((b, n)),
                "init": np.zeros(b, dtype=np.int32),
            }
            self._initial_guess(x0, guess)
            u0, status, ctx, codes, sol = self._ref.solve(
                x0, theta, guess["X"], guess["U"], guess["init"] == 0
            )
        else:
            u0, status, ctx, codes, sol = self._solve_c(x0, theta)
        self.last_status_codes = codes
        self._prev = {**sol, "ok": ~status.fallback}  # warm start (if enabled), last_solution()
        return u0, status, ctx

    def _solve_c(self, x0: np.ndarray, theta: np.ndarray) -> tuple[Any, ...]:
        p = self.problem
        b, n, nis = x0.shape[0], p.horizon, self._nis
        fb = _Block(
            np.float64,
            x0=(b, p.nx),
            th=(b, p.n_theta),
            kp=(b, self.window.n_params),
            X=(b, n + 1, p.nx),
            U=(b, n),
            S=(b, n + 1),
            T=(b, n + 1, nis),
            L=(b, n + 1, nis),
        )
        ib = _Block(np.int32, init=(b,), code=(b,), iters=(b,), qpit=(b,))
        v = {**fb.views, **ib.views}
        v["x0"][...], v["th"][...] = x0, theta
        v["kp"][...] = self.window.coefficients(x0[:, 2])
        v["X"][...], v["U"][...], v["S"][...], v["T"][...], v["L"][...] = 0.0, 0.0, 0.0, 1.0, 0.0
        v["code"][...] = 0
        self._initial_guess(x0, v)
        opts = ctypes.byref(self._opts)
        lib = self._lib
        assert lib is not None  # only called with a compiled solver

        def work(m: int, x0p, thp, kpp, initp, Xp, Up, Sp, Tp, Lp, codep, itp, qpp) -> None:
            lib.mpcil_solve(m, opts, x0p, thp, kpp, initp, Xp, Up, Sp, Tp, Lp, codep, itp, qpp)

        addr = {**fb.addr, **ib.addr}
        self._run(
            work,
            [
                addr[k]
                for k in (
                    "x0",
                    "th",
                    "kp",
                    "init",
                    "X",
                    "U",
                    "S",
                    "T",
                    "L",
                    "code",
                    "iters",
                    "qpit",
                )
            ],
            b,
        )
        X, U, code = v["X"], v["U"], v["code"]
        bad = ~(np.isfinite(X).all(axis=(1, 2)) & np.isfinite(U).all(axis=1))
        code[(code == 0) & bad] = 3
        code[(code == 0) & ~self.window.contains(x0[:, 2], X[:, :, 2])] = 5
        ok = code == 0
        self.last_qp_iterations = v["qpit"]
        u0 = U[:, :1].copy()
        if not ok.all():
            u0[~ok] = p.fallback_control(x0[~ok])
        status = SolveStatus(converged=ok, iterations=v["iters"].astype(int), fallback=~ok)
        ctx = _Context(v["x0"], v["th"], ok, {**v, "_addr": fb.addr})
        return u0, status, ctx, code, {k: v[k] for k in ("X", "U", "S", "T", "L")}

    def last_solution(self) -> dict[str, np.ndarray] | None:
        """Predicted trajectories of the last call and its active set (compiled engine):
        ``x`` (B, N+1, nx), ``u`` (B, N), ``u_bound`` (B, N), ``state_box`` (B, N+1, nx) and
        ``lane`` (B, N+1) (``|d_k| >= w/2``: held at the edge or penalised beyond it).

        Returns:
            Those arrays, or None before the first solve.
        """
        prev = self._prev
        if prev is None or "T" not in prev:
            return None
        p = self.problem
        act = prev["L"] > prev["T"]  # multiplier larger than its slack
        boxed = np.flatnonzero(np.isfinite(p.x_max))
        lane_slot = 2 + 2 * boxed.size
        box = np.zeros(prev["X"].shape, dtype=bool)
        for i, j in enumerate(boxed):
            box[:, 1:, j] = act[:, 1:, 2 + 2 * i] | act[:, 1:, 3 + 2 * i]
        return {
            "x": prev["X"],
            "u": prev["U"],
            "u_bound": act[:, :-1, 0] | act[:, :-1, 1],
            "state_box": box,
            "lane": np.concatenate(
                [
                    np.zeros((act.shape[0], 1), bool),
                    act[:, 1:, lane_slot] | act[:, 1:, lane_slot + 1],
                ],
                axis=1,
            ),
        }

    # ------------------------------------------------------------------ vjp
    def vjp(self, ctx: Any, grad_u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``grad_u0^T d u0 / d (x0, theta)``; exact implicit-function VJP at the NLP's KKT point (paper
        sec. 3.2).

        Args:
            ctx: the context of :meth:`solve`.
            grad_u0: incoming gradient (B, nu).

        Returns:
            ``(grad_x0, grad_theta)``, (B, nx) and (B, n_theta); zero for fallback samples.
        """
        p = self.problem
        g = np.asarray(grad_u0, dtype=np.float64).reshape(ctx.x0.shape[0], p.nu)
        b = ctx.x0.shape[0]
        gx = np.zeros((b, p.nx))
        gth = np.zeros((b, p.n_theta))
        idx = np.flatnonzero(ctx.ok & np.isfinite(g[:, 0]) & (g[:, 0] != 0.0))
        if idx.size == 0:
            return gx, gth
        if self._ref is not None:
            gx[idx], gth[idx] = self._ref.vjp(ctx, idx, g[idx, 0])
            return gx, gth
        d = ctx.data
        ob = _Block(np.float64, gu=(idx.size,), gx=(idx.size, p.nx), gth=(idx.size, p.n_theta))
        cb = _Block(np.int32, code=(idx.size,))
        ob.views["gu"][...] = g[idx, 0]
        keys = ("x0", "th", "kp", "X", "U", "T", "L")
        if idx.size == b:
            src = [d["_addr"][k] for k in keys]
        else:
            sb = _Block(np.float64, **{k: (idx.size, *d[k].shape[1:]) for k in keys})
            for k in keys:
                sb.views[k][...] = d[k][idx]
            src = [sb.addr[k] for k in keys]
        opts = ctypes.byref(self._opts)
        lib = self._lib
        assert lib is not None  # only reached with a compiled solver

        def work(m: int, x0p, thp, kpp, Xp, Up, Tp, Lp, gup, gxp, gthp, codep) -> None:
            lib.mpcil_vjp(m, opts, x0p, thp, kpp, Xp, Up, Tp, Lp, gup, gxp, gthp, codep)

        self._run(
            work, src + [ob.addr["gu"], ob.addr["gx"], ob.addr["gth"], cb.addr["code"]], idx.size
        )
        code, ogx, ogth = cb.views["code"], ob.views["gx"], ob.views["gth"]
        bad = code != 0
        if bad.any():
            warnings.warn(
                f"CasADi backend: implicit gradient failed for {int(bad.sum())} sample(s) "
                "(KKT matrix not positive definite on the active set); their gradient "
                "is zero",
                RuntimeWarning,
                stacklevel=2,
            )
            ogx[bad], ogth[bad] = 0.0, 0.0
        gx[idx], gth[idx] = ogx, ogth
        return gx, gth

    def __getstate__(self) -> dict[str, Any]:
        """Pickle/deepcopy without the loaded library and the thread pool (rebuilt on load)."""
        state = dict(self.__dict__)
        state.update(_lib=None, _pool=None, _ref=None, _prev=None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self.engine == "c":
            self._lib, self.window = codegen.compiled_solver(
                self.problem, self.options["cache_dir"]
            )
        if self._lib is None:
            self.engine = "ipopt"
            self._ref = _IpoptReference(self.problem, self.options)
        threads = int(self.options["threads"])
        self._pool = ForkSafePool(threads) if threads > 1 else None

    def close(self) -> None:
        """Shut down the thread pool; later solves run on the calling thread."""
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:  # noqa: BLE001 - nothing to report to at interpreter shutdown
            pass


# ====================================================================== interpreted engine
class _IpoptReference:
    """The same NLP through CasADi's interpreted IPOPT, and the IFT by a dense reduced-KKT solve.

    Decision variables ``w = (u_0..u_{N-1}, x_1..x_N, s_1..s_N)``, parameters ``p = (x0, theta)``.
    Used when no C compiler is available (and as an independent reference in the tests).
    """

    def __init__(self, problem: MPCProblem, opts: dict[str, Any]) -> None:
        self.problem = problem
        pb = problem
        n, nx, nth = pb.horizon, pb.nx, pb.n_theta
        f = pb.model.step_function()
        u = ca.SX.sym("u", n)
        xs = ca.SX.sym("x", nx, n)
        s = ca.SX.sym("s", n)
        x0 = ca.SX.sym("x0", nx)
        th = ca.SX.sym("th", nth)
        obj, dyn, lane = 0, [], []
        xk = x0
        for k in range(n):
            xn = xs[:, k]
            dyn.append(xn - f(xk, u[k]))
            obj += pb.stage_cost(xn, u[k], th) + pb.lane_penalty(s[k])
            lane += [xn[3] - s[k], -xn[3] - s[k]]
            xk = xn
        w = ca.vertcat(u, ca.vec(xs), s)
        p = ca.vertcat(x0, th)
        g = ca.vertcat(*dyn, *lane)
        self.n_w, self.n_dyn = w.numel(), n * nx
        self.nlp: dict[str, Any] = {"x": w, "p": p, "f": obj, "g": g}
        ipopt: dict[str, float | int | str] = {
            "tol": float(opts["tol"]) * 1e-2,
            "acceptable_tol": float(opts["tol"]),
            "max_iter": int(opts["max_iter"]) * 10,
            "print_level": 0,
            "bound_relax_factor": 0.0,
            "honor_original_bounds": "yes",
            "mu_strategy": "adaptive",
        }
        self.solver = ca.nlpsol("mpc", "ipopt", self.nlp, {"ipopt": ipopt, "print_time": False})
        lam = ca.SX.sym("lam", g.numel())
        lag = obj + ca.dot(lam, g)
        grad_w = ca.gradient(lag, w)
        self.g_fn = ca.Function("g", [w, p], [g])
        self.kkt_fn = ca.Function(
            "kkt",
            [w, p, lam],
            [ca.hessian(lag, w)[0], ca.jacobian(grad_w, p), ca.jacobian(g, w), ca.jacobian(g, p)],
        )
        inf = np.inf
        xmax = np.tile(pb.x_max, n)
        self.lbw = np.concatenate([-pb.u_max * np.ones(n), -xmax, np.zeros(n)])
        self.ubw = np.concatenate([pb.u_max * np.ones(n), xmax, inf * np.ones(n)])
        self.lbg = np.concatenate([np.zeros(n * nx), -inf * np.ones(2 * n)])
        self.ubg = np.concatenate([np.zeros(n * nx), pb.half_width * np.ones(2 * n)])
        self.max_iter = int(opts["max_iter"])

    def _pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        pb = self.problem
        s = np.maximum(np.abs(X[1:, 3]) - pb.half_width, 0.0)
        return np.concatenate([U, X[1:].reshape(-1), s])

    def solve(
        self, x0: np.ndarray, theta: np.ndarray, xg: np.ndarray, ug: np.ndarray, cold: np.ndarray
    ) -> tuple[Any, ...]:
        pb = self.problem
        n, nx = pb.horizon, pb.nx
        b = x0.shape[0]
        code = np.zeros(b, dtype=np.int32)
        iters = np.zeros(b, dtype=int)
        X = np.repeat(x0[:, None, :], n + 1, axis=1)
        U = np.zeros((b, n))
        W = np.zeros((b, self.n_w))
        LG = np.zeros((b, self.lbg.size))
        LX = np.zeros((b, self.n_w))
        for i in range(b):
            if self.max_iter == 0:
                code[i] = 1
                continue
            if cold[i]:  # cold: roll out with u = 0
                for k in range(n):
                    xg[i, k + 1] = np.asarray(pb.model.step_function()(xg[i, k], 0.0)).ravel()
            sol = self.solver(
                x0=self._pack(xg[i], ug[i]),
                p=np.concatenate([x0[i], theta[i]]),
                lbx=self.lbw,
                ubx=self.ubw,
                lbg=self.lbg,
                ubg=self.ubg,
            )
            st = self.solver.stats()
            iters[i] = st.get("iter_count", 0)
            w = np.asarray(sol["x"]).ravel()
            if not st["success"] or not np.all(np.isfinite(w)):
                code[i] = 1
                continue
            W[i], LG[i], LX[i] = (
                w,
                np.asarray(sol["lam_g"]).ravel(),
                np.asarray(sol["lam_x"]).ravel(),
            )
            U[i] = w[:n]
            X[i, 1:] = w[n : n + n * nx].reshape(n, nx)
        ok = code == 0
        u0 = np.where(ok[:, None], U[:, :1], pb.fallback_control(x0))
        status = SolveStatus(converged=ok.copy(), iterations=iters, fallback=~ok)
        ctx = _Context(x0, theta, ok, {"W": W, "LG": LG, "LX": LX})
        return u0, status, ctx, code, {"X": X, "U": U}

    def vjp(self, ctx: _Context, idx: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pb = self.problem
        nx = pb.nx
        gx = np.zeros((idx.size, nx))
        gth = np.zeros((idx.size, pb.n_theta))
        for j, i in enumerate(idx):
            w, lg, lx = ctx.data["W"][i], ctx.data["LG"][i], ctx.data["LX"][i]
            p = np.concatenate([ctx.x0[i], ctx.theta[i]])
            h, hwp, jw, jp = (np.asarray(m) for m in self.kkt_fn(w, p, lg))
            gval = np.asarray(self.g_fn(w, p)).ravel()
            dist_b = np.minimum(w - self.lbw, self.ubw - w)
            free = ~(np.abs(lx) > np.maximum(dist_b, 1e-12))
            rows = np.arange(self.lbg.size)
            active_g = (rows < self.n_dyn) | (np.abs(lg) > np.maximum(self.ubg - gval, 1e-12))
            hf = h[np.ix_(free, free)]
            jf = jw[np.ix_(active_g, free)]
            m = jf.shape[0]
            kkt = np.block([[hf, jf.T], [jf, np.zeros((m, m))]])
            rhs = np.zeros(kkt.shape[0])
            if not free[0]:
                continue  # u0 at its bound: zero gradient
            rhs[int(np.sum(free[:0]))] = g[j]
            z = np.linalg.solve(kkt, rhs)
            fp = np.vstack([hwp[free], jp[active_g]])
            grad_p = -fp.T @ z
            gx[j], gth[j] = grad_p[:nx], grad_p[nx:]
        return gx, gth
