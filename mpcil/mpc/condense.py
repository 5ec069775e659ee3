"""Linearisation of the MPC model f about the centreline reference, and condensing into a QP
in the controls (the QP that the ``qp`` and ``cvxpylayers`` backends solve).

Reference (paper sec. 4.2-4.3 problem, linearised): at arc length ``s`` the car drives the
centreline in steady state,

    x_ref(s) = (0, v_x kappa(s), s, 0, 0 [, delta_ss(s)]),   u_ref(s) = delta_ss(s) (delta) or 0,

with ``delta_ss = kappa (L + m v_x^2 (l_r / c_f - l_f / c_r) / L)`` the linear-tyre steady-state
steering. Along the horizon ``s_k = sigma_0 + k v_x dt`` (``sigma_0`` from ``x0``), and the RK4
step of :class:`mpcil.core.model.MPCModel` is linearised about ``(x_ref(s_k), u_ref(s_k))``:

    dx_{k+1} = A_k dx_k + B_k u_k + e_k,   dx_k = x_k - x_ref(s_k),
    e_k = f(x_ref(s_k), u_ref(s_k)) - x_ref(s_{k+1}) - B_k u_ref(s_k).

``A(s), B(s), e(s)`` depend on the arc length only, so they are tabulated once per problem on a
fine grid along the track (:class:`LinearisationTable`, exact CasADi Jacobians of the RK4 step)
and interpolated linearly. The interpolated data *define* the QP; they are differentiable in
``sigma_0``, so the QP (and its gradient) depends on ``x0`` also through the linearisation point.

Condensing eliminates the states: every output used by the cost or a constraint is affine in
``u = (u_0 .. u_{N-1})``, ``V = Y u + y0``, with the rows of ``V`` ordered by channel (lane rows
first)::

    d_1..d_N | phi_1..phi_N | beta_1..beta_N | yaw_rate_1..yaw_rate_N [| delta_1..delta_N] | u_0..u_{N-1}

and the QP reads (exactly the problem of :mod:`mpcil.mpc.problem`, linearised)::

    min_{u, s}  1/2 sum_i c_i (V_i - tau_i)^2 + sum_k (rho_1 s_k + rho_2 s_k^2)
    s.t.        |V_i| <= b_i + s_i  (lane rows, s >= 0),   |V_i| <= b_i  (all other rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mpcil.mpc.problem import MPCProblem

CHANNELS = {
    "delta": ("d", "phi", "beta", "yaw_rate"),
    "delta_rate": ("d", "phi", "beta", "yaw_rate", "delta"),
}


def steady_state_steer_gain(problem: MPCProblem) -> float:
    """``delta_ss / kappa`` of the linear-tyre bicycle at ``v_x`` (Ackermann plus understeer).

    Args:
        problem: the MPC problem (its nominal vehicle parameters and speed).

    Returns:
        ``L + m v_x^2 (l_r / c_f - l_f / c_r) / L`` (m): the road-wheel angle (rad) per unit
        curvature (1/m) in steady cornering.
    """
    p, v = problem.params, problem.v_x
    wheelbase = p.lf + p.lr
    return wheelbase + p.mass * v**2 * (p.lr / p.cf - p.lf / p.cr) / wheelbase


def reference(problem: MPCProblem, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centreline steady-state reference at arc lengths ``sigma`` (torch, differentiable).

    Args:
        problem: the MPC problem (road, action, vehicle).
        sigma: arc lengths (...,) in m.

    Returns:
        ``(x_ref, u_ref)`` of shapes (..., nx) and (...,): the state driving the centreline in
        steady state, and its input (``delta_ss``, or 0 for ``delta_rate``).
    """
    kappa = problem.track.kappa_torch(sigma)
    delta_ss = steady_state_steer_gain(problem) * kappa
    zero = torch.zeros_like(sigma)
    cols = [zero, problem.v_x * kappa, sigma, zero, zero]
    if problem.action == "delta_rate":
        cols.append(delta_ss)
        u_ref = zero
    else:
        u_ref = delta_ss
    return torch.stack(cols, -1), u_ref


def reference_numpy(problem: MPCProblem, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`reference` on numpy arrays.

    Args:
        problem: the MPC problem.
        sigma: arc lengths (...,) in m.

    Returns:
        ``(x_ref, u_ref)`` as float64 arrays.
    """
    x, u = reference(problem, torch.as_tensor(np.asarray(sigma, dtype=float)))
    return x.numpy(), u.numpy()


class LinearisationTable:
    """``A(s), B(s), e(s)`` of the RK4 step about the reference, on a grid of step ``ds`` (m).

    Outside the grid the road is straight (the track continues straight beyond both ends), so
    the table is extended by a margin and clamped: the clamped values are exact there.
    """

    def __init__(self, problem: MPCProblem, ds: float = 0.25) -> None:
        """Tabulate the linearisation along the whole road plus a margin of three steps.

        Args:
            problem: the MPC problem (its model f, road, speed and step).
            ds: grid step (m).

        Raises:
            ValueError: ``ds`` not positive.
        """
        if not ds > 0:
            raise ValueError(f"table step ds must be positive (m), got {ds!r}")
        self.problem = problem
        self.ds = float(ds)
        model, nx = problem.model, problem.nx
        knots = problem.track.knots_sigma
        step = problem.v_x * problem.dt
        self.s_min = float(knots[0] - 3 * step)
        n = int(np.ceil((knots[-1] + 3 * step - self.s_min) / self.ds)) + 1
        s = self.s_min + self.ds * np.arange(n)
        x_ref, u_ref = reference_numpy(problem, s)
        x_next_ref, _ = reference_numpy(problem, s + step)
        u = u_ref[:, None]
        a, b = model.jacobians(x_ref, u)
        x_next = model.step(x_ref, u)
        e = x_next - x_next_ref - b[:, :, 0] * u_ref[:, None]
        table = np.concatenate([a.reshape(n, nx * nx), b[:, :, 0], e], axis=1)
        self.n = n
        self.width = table.shape[1]
        self.values = torch.as_tensor(table, dtype=torch.float64)
        slopes = np.zeros_like(table)
        slopes[:-1] = table[1:] - table[:-1]
        self.slopes = torch.as_tensor(slopes, dtype=torch.float64)
        self.values_np, self.slopes_np = table, slopes

    def interp(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The linearisation at arc lengths ``s``, interpolated linearly (differentiable in ``s``).

        Args:
            s: arc lengths (...,) in m; values beyond the table are clamped (exact there).

        Returns:
            ``(A, B, e)`` of shapes (..., nx, nx), (..., nx) and (..., nx).
        """
        nx = self.problem.nx
        pos = ((s - self.s_min) / self.ds).clamp(0.0, self.n - 1.0)
        idx = pos.detach().floor().long().clamp(max=self.n - 1)
        frac = (pos - idx).unsqueeze(-1)
        flat = idx.reshape(-1)
        vals = self.values.index_select(0, flat).reshape(*idx.shape, self.width)
        slopes = self.slopes.index_select(0, flat).reshape(*idx.shape, self.width)
        row = vals + frac * slopes
        a = row[..., : nx * nx].reshape(*idx.shape, nx, nx)
        return a, row[..., nx * nx : nx * nx + nx], row[..., nx * nx + nx :]


@dataclass
class CondensedQP:
    """A batch of condensed QPs (see the module docstring); all tensors float64.

    ``Y`` (B, nv, N), ``y0``, ``cost``, ``target`` (B, nv); ``bound`` (nv,); the first
    ``n_lane`` rows are the soft lane rows with penalty ``rho1 s + rho2 s^2``.
    """

    Y: torch.Tensor
    y0: torch.Tensor
    cost: torch.Tensor
    target: torch.Tensor
    bound: torch.Tensor
    n_lane: int
    rho1: float
    rho2: float

    @property
    def batch(self) -> int:
        """Number of QPs B."""
        return self.Y.shape[0]

    @property
    def horizon(self) -> int:
        """Horizon N (controls per QP)."""
        return self.Y.shape[2]

    def detached(self) -> "CondensedQP":
        """The same QPs with no autograd history (for a solver that does not differentiate).

        Returns:
            A new :class:`CondensedQP` whose tensors are detached.
        """
        return CondensedQP(
            self.Y.detach(),
            self.y0.detach(),
            self.cost.detach(),
            self.target.detach(),
            self.bound,
            self.n_lane,
            self.rho1,
            self.rho2,
        )


class Condenser:
    """Builds the :class:`CondensedQP` of a batch ``(x0, theta)``, differentiably (torch
    autograd flows to ``x0`` and ``theta``, including through the linearisation point)."""

    def __init__(self, problem: MPCProblem, table_step: float = 0.25) -> None:
        """Tabulate the linearisation and fix the rows and bounds of the problem's QP.

        Args:
            problem: the MPC problem.
            table_step: grid step of the :class:`LinearisationTable` (m).
        """
        self.problem = problem
        self.table = LinearisationTable(problem, table_step)
        n, nx = problem.horizon, problem.nx
        names = problem.state_names
        self.channels = CHANNELS[problem.action]
        self.channel_index = torch.tensor([names.index(c) for c in self.channels])
        lim = problem.limits
        bounds = {
            "d": problem.half_width,
            "phi": lim.phi,
            "beta": lim.beta,
            "yaw_rate": lim.yaw_rate,
            "delta": lim.delta,
        }
        per_row = [bounds[c] for c in self.channels] + [problem.u_max]
        self.bound = torch.tensor(np.repeat(per_row, n), dtype=torch.float64)
        self.n_channels = len(self.channels)
        self.nv = (self.n_channels + 1) * n
        self.k_steps = torch.arange(n + 1, dtype=torch.float64) * (problem.v_x * problem.dt)
        self.eye = torch.eye(n, dtype=torch.float64)
        self.nx = nx
        kn, kp = problem.track.knots_sigma, problem.track.knots_kappa
        # curvature slope on each segment (knots[i-1], knots[i]]; zero beyond both ends
        self.kappa_slopes = np.concatenate([[0.0], np.diff(kp) / np.diff(kn), [0.0]])

    def row_slices(self) -> dict[str, slice]:
        """The rows of ``V`` of each channel.

        Returns:
            ``{channel: slice}``: ``d``, ``phi``, ``beta``, ``yaw_rate`` (``delta``) and ``u``, N rows
            each, in that order.
        """
        n = self.problem.horizon
        names = list(self.channels) + ["u"]
        return {c: slice(i * n, (i + 1) * n) for i, c in enumerate(names)}

    def weights(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-row cost weights ``c`` and targets ``tau`` from ``theta`` (paper sec. 4.3 cost).

        ``cost="weights"``: ``theta = (log W_d, log W_phi, log W_u, d_bar)``; ``cost="setpoint"``:
        ``theta = (d_bar, phi_bar, log W_u)`` with unit state weights (NN-MPC, paper sec. 3.3).

        Args:
            theta: (B, n_theta) parameters.

        Returns:
            ``(c, tau)``, each (B, nv).
        """
        p, n = self.problem, self.problem.horizon
        b = theta.shape[0]
        ones = theta.new_ones(b, 1)
        zeros = theta.new_zeros(b, 1)
        if p.cost == "weights":
            w_d, w_phi, w_u = (
                torch.exp(theta[:, 0:1]),
                torch.exp(theta[:, 1:2]),
                torch.exp(theta[:, 2:3]),
            )
            d_bar, phi_bar = theta[:, 3:4], zeros
        else:
            w_d, w_phi, w_u = ones, ones, torch.exp(theta[:, 2:3])
            d_bar, phi_bar = theta[:, 0:1], theta[:, 1:2]
        n_box = self.n_channels - 2
        c = torch.cat([2 * w_d, 2 * w_phi] + [zeros] * n_box + [2 * w_u], 1)
        tau = torch.cat([d_bar, phi_bar] + [zeros] * (n_box + 1), 1)
        return c.repeat_interleave(n, 1), tau.repeat_interleave(n, 1)

    def primitives(self, x0: torch.Tensor, theta: torch.Tensor) -> dict[str, torch.Tensor]:
        """The per-sample data that define the QP, differentiable in ``x0`` and ``theta``.

        Args:
            x0: initial states (B, nx).
            theta: cost parameters (B, n_theta).

        Returns:
            ``A`` (B, N, nx, nx), ``Bu``, ``e`` (B, N, nx), ``ref`` (B, N+1, nx) = x_ref(s_k),
            ``dx0`` (B, nx) = x0 - x_ref(sigma_0), ``c``, ``tau`` (B, nv).
        """
        p = self.problem
        sigma = x0[:, 2:3] + self.k_steps  # (B, N+1)
        x_ref, _ = reference(p, sigma)
        a, bu, e = self.table.interp(sigma[:, : p.horizon])
        c, tau = self.weights(theta)
        return {"A": a, "Bu": bu, "e": e, "ref": x_ref, "dx0": x0 - x_ref[:, 0], "c": c, "tau": tau}

    def __call__(self, x0: torch.Tensor, theta: torch.Tensor) -> CondensedQP:
        return self.condense(self.primitives(x0, theta))

    def condense(self, prim: dict[str, torch.Tensor]) -> CondensedQP:
        """Eliminate the states: ``V = Y u + y0`` from :meth:`primitives` (torch, differentiable).

        Args:
            prim: what :meth:`primitives` returned.

        Returns:
            The batch of condensed QPs.
        """
        p = self.problem
        n, nx = p.horizon, self.nx
        a, bu, e, x_ref, dx0 = prim["A"], prim["Bu"], prim["e"], prim["ref"], prim["dx0"]
        b = dx0.shape[0]
        # E_k = [B_k onehot_k | e_k]: the inhomogeneous part of one condensing step
        eb = torch.diag_embed(bu.transpose(1, 2)).permute(0, 2, 1, 3)  # (B, N, nx, N)
        big_e = torch.cat([eb, e.unsqueeze(-1)], -1)  # (B, N, nx, N+1)
        m = torch.cat([dx0.new_zeros(b, nx, n), dx0.unsqueeze(-1)], -1)  # M_0 = [0 | dx0]
        rows = []
        for k in range(n):
            m = torch.baddbmm(big_e[:, k], a[:, k], m)
            rows.append(m)
        ms = torch.stack(rows, 1)  # (B, N, nx, N+1): x_{k+1} - x_ref = Gamma u + offset
        ch = self.channel_index
        gam = ms[:, :, ch, :n].permute(0, 2, 1, 3).reshape(b, self.n_channels * n, n)
        off = (ms[:, :, ch, n] + x_ref[:, 1:, ch]).transpose(1, 2).reshape(b, self.n_channels * n)
        y = torch.cat([gam, self.eye.expand(b, n, n)], 1)
        y0 = torch.cat([off, dx0.new_zeros(b, n)], 1)
        return CondensedQP(
            y, y0, prim["c"], prim["tau"], self.bound, n, p.lane_penalty_l1, p.lane_penalty_l2
        )

    def predict(self, x0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """States of the linearised model under controls ``u`` (the QP's own prediction).

        Args:
            x0: initial states (B, nx).
            u: controls (B, N).

        Returns:
            States ``x_1..x_N`` (B, N, nx).
        """
        p = self.problem
        n = p.horizon
        sigma = x0[:, 2:3] + self.k_steps
        x_ref, _ = reference(p, sigma)
        a, bu, e = self.table.interp(sigma[:, :n])
        dx = x0 - x_ref[:, 0]
        out = []
        for k in range(n):
            dx = (a[:, k] @ dx.unsqueeze(-1)).squeeze(-1) + bu[:, k] * u[:, k : k + 1] + e[:, k]
            out.append(dx + x_ref[:, k + 1])
        return torch.stack(out, 1)
