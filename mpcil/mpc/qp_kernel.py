"""Compiled engine of the ``qp`` backend: condensing, the interior point method and the KKT
adjoint (through the condensing) in C, the batch split over threads.

It runs exactly the algorithm of :class:`mpcil.mpc.qp_backend.BatchedIPM` (same starting point,
Mehrotra steps, stopping rule and adjoint) on the data of :mod:`mpcil.mpc.condense`, but
exploits the structure that batched torch cannot: the output rows at step ``k`` depend on
``u_0..u_{k-1}`` only (lower-triangular condensed matrix), the ``u`` rows are the identity, each
sample stops at its own convergence, and the working set stays in cache. The forward pass runs
8 samples at once in SIMD lanes; the backward pass one sample at a time. The library is compiled
once with the machine's C compiler and cached in ``$MPCIL_CACHE`` (default ``~/.cache/mpcil``)
``/qp``; without a compiler the backend uses the torch engine.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from mpcil.mpc.cbuild import build_shared_library, cpu_signature, find_compiler
from mpcil.mpc.cbuild import cache_dir as _cache_dir

C_SOURCE = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
  int N, nx, nc, nv, nl, m, max_iter;
  const int *chan;
  double rho1, rho2, tol, tol_gap, eta, lam_slack0;
} Dims;


/* v = Y u + y0 (triangular state rows, identity u rows) */
static void matvec(const Dims *d, const double *Y, const double *y0, const double *u, double *v, int add0) {
  int N = d->N;
  for (int ch = 0; ch < d->nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N;
      double acc = add0 ? y0[ch * N + k] : 0.0;
      for (int j = 0; j <= k; j++) acc += yr[j] * u[j];
      v[ch * N + k] = acc;
    }
  for (int k = 0; k < N; k++) v[d->nc * N + k] = (add0 ? y0[d->nc * N + k] : 0.0) + u[k];
}

/* out = Y^T x */
static void matvecT(const Dims *d, const double *Y, const double *x, double *out) {
  int N = d->N;
  for (int j = 0; j < N; j++) out[j] = x[d->nc * N + j];
  for (int ch = 0; ch < d->nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N;
      double xr = x[ch * N + k];
      for (int j = 0; j <= k; j++) out[j] += yr[j] * xr;
    }
}

/* K = Y^T diag(om) Y (lower triangle), then Cholesky in place. Returns 0 on success. */
static int factor(const Dims *d, const double *Y, const double *om, double *K) {
  int N = d->N;
  memset(K, 0, sizeof(double) * N * N);
  for (int ch = 0; ch < d->nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N;
      double w = om[ch * N + k];
      for (int i = 0; i <= k; i++) {
        double yi = w * yr[i];
        double *Ki = K + i * N;
        for (int j = 0; j <= i; j++) Ki[j] += yi * yr[j];
      }
    }
  for (int k = 0; k < N; k++) K[k * N + k] += om[d->nc * N + k];
  for (int j = 0; j < N; j++) {
    double s = K[j * N + j];
    for (int l = 0; l < j; l++) s -= K[j * N + l] * K[j * N + l];
    if (!(s > 0.0)) return 1;
    double r = sqrt(s);
    K[j * N + j] = r;
    for (int i = j + 1; i < N; i++) {
      double t = K[i * N + j];
      for (int l = 0; l < j; l++) t -= K[i * N + l] * K[j * N + l];
      K[i * N + j] = t / r;
    }
  }
  return 0;
}

static void chol_solve(int N, const double *L, double *x) {
  for (int i = 0; i < N; i++) {
    double s = x[i];
    for (int l = 0; l < i; l++) s -= L[i * N + l] * x[l];
    x[i] = s / L[i * N + i];
  }
  for (int i = N - 1; i >= 0; i--) {
    double s = x[i];
    for (int l = i + 1; l < N; l++) s -= L[l * N + i] * x[l];
    x[i] = s / L[i * N + i];
  }
}


/* reduced weights: w = lam/t, omega, and the lane-slack terms */
static void weights(const Dims *d, const double *c, const double *t, const double *lam, double *w,
                    double *om, double *invk, double *beta, double *gp, double *gm, double *invt,
                    double *invl) {
  int nv = d->nv, nl = d->nl;
  for (int i = 0; i < d->m; i++) { invt[i] = 1.0 / t[i]; invl[i] = 1.0 / lam[i]; w[i] = lam[i] * invt[i]; }
  for (int i = 0; i < nv; i++) om[i] = c[i] + w[i] + w[nv + i];
  for (int i = 0; i < nl; i++) {
    double wp = w[i], wm = w[nv + i], q = 2 * d->rho2 + w[2 * nv + i];
    double ik = 1.0 / (q + wp + wm);
    invk[i] = ik; beta[i] = (wm - wp) * ik; gp[i] = (q + 2 * wm) * ik; gm[i] = (q + 2 * wp) * ik;
    om[i] = c[i] + (q * (wp + wm) + 4 * wp * wm) * ik;
  }
}

typedef struct {
  double *v, *rp, *nu, *ru, *rs, *w, *om, *invk, *beta, *gp, *gm, *K, *rhov, *du, *dv, *ds, *dt,
      *dl, *rcot, *h, *tmp, *invt, *invl, *rowmax2;
} Work;



static Work alloc_work(const Dims *d, double **buf) {
  int nv = d->nv, m = d->m, N = d->N, nl = d->nl;
  size_t sz = (size_t)nv * 5 + m * 10 + N * 4 + nl * 7 + N * N;
  double *p = (double *)calloc(sz, sizeof(double));
  *buf = p;
  Work W;
  W.v = p; p += nv; W.rp = p; p += m; W.nu = p; p += nv; W.ru = p; p += N; W.rs = p; p += nl;
  W.w = p; p += m; W.om = p; p += nv; W.invk = p; p += nl; W.beta = p; p += nl; W.gp = p; p += nl;
  W.gm = p; p += nl; W.K = p; p += N * N; W.rhov = p; p += nv; W.du = p; p += N; W.dv = p; p += nv;
  W.ds = p; p += nl; W.dt = p; p += m; W.dl = p; p += m; W.rcot = p; p += m; W.h = p; p += m;
  W.tmp = p; p += m; W.invt = p; p += m; W.invl = p; p += m; W.rowmax2 = p; p += nv; (void)p;
  return W;
}


static Dims make_dims(const int *ip, const double *dp, const int *chan) {
  Dims d;
  d.N = ip[0]; d.nx = ip[1]; d.nc = ip[2]; d.max_iter = ip[3];
  d.nv = (d.nc + 1) * d.N; d.nl = d.N; d.m = 2 * d.nv + d.nl; d.chan = chan;
  d.rho1 = dp[0]; d.rho2 = dp[1]; d.tol = dp[2]; d.tol_gap = dp[3]; d.eta = dp[4]; d.lam_slack0 = dp[5];
  return d;
}



/* ===================== forward: LB samples at once, SIMD lanes = samples ======================
   Arrays of a block carry a trailing lane index: X[i * LB + l]; every loop over a problem index
   has an inner loop over the LB lanes, which the compiler vectorises. Each lane runs the
   arithmetic of BatchedIPM (the torch engine) in the same order, so the engines agree to
   rounding; a lane that has converged (or failed) is frozen by a select, never by a product. */
#define LB 8
#define FL for (int l = 0; l < LB; l++)

static void condense_v(const Dims *d, const double *A, const double *Bu, const double *e,
                       const double *dx0, const double *ref, double *M, double *Y, double *y0) {
  int N = d->N, nx = d->nx, W = N + 1, nv = d->nv, nc = d->nc;
  memset(M, 0, sizeof(double) * (size_t)(N + 1) * nx * W * LB);
  for (int i = 0; i < nx; i++) FL M[((size_t)i * W + N) * LB + l] = dx0[i * LB + l];
  for (int k = 0; k < N; k++)
    for (int i = 0; i < nx; i++) {
      double *row = M + ((size_t)(k + 1) * nx + i) * W * LB;
      for (int q = 0; q < nx; q++) {
        const double *a = A + ((size_t)(k * nx + i) * nx + q) * LB;
        const double *src = M + ((size_t)k * nx + q) * W * LB;
        for (int j = 0; j < k; j++) FL row[j * LB + l] += a[l] * src[j * LB + l];
        FL row[N * LB + l] += a[l] * src[N * LB + l];
      }
      FL row[k * LB + l] += Bu[(k * nx + i) * LB + l];
      FL row[N * LB + l] += e[(k * nx + i) * LB + l];
    }
  memset(Y, 0, sizeof(double) * (size_t)nv * N * LB);
  for (int ch = 0; ch < nc; ch++) {
    int sidx = d->chan[ch];
    for (int k = 0; k < N; k++) {
      const double *row = M + ((size_t)(k + 1) * nx + sidx) * W * LB;
      double *yr = Y + (size_t)(ch * N + k) * N * LB;
      for (int j = 0; j <= k; j++) FL yr[j * LB + l] = row[j * LB + l];
      FL y0[(ch * N + k) * LB + l] = row[N * LB + l] + ref[((k + 1) * nx + sidx) * LB + l];
    }
  }
  for (int k = 0; k < N; k++) FL { Y[((size_t)(nc * N + k) * N + k) * LB + l] = 1.0; y0[(nc * N + k) * LB + l] = 0.0; }
}

static void matvec_v(const Dims *d, const double *Y, const double *y0, const double *u, double *v, int add0) {
  int N = d->N, nc = d->nc;
  for (int ch = 0; ch < nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N * LB;
      double acc[LB];
      FL acc[l] = add0 ? y0[(ch * N + k) * LB + l] : 0.0;
      for (int j = 0; j <= k; j++) FL acc[l] += yr[j * LB + l] * u[j * LB + l];
      FL v[(ch * N + k) * LB + l] = acc[l];
    }
  for (int k = 0; k < N; k++) FL v[(nc * N + k) * LB + l] = (add0 ? y0[(nc * N + k) * LB + l] : 0.0) + u[k * LB + l];
}

static void matvecT_v(const Dims *d, const double *Y, const double *x, double *out) {
  int N = d->N, nc = d->nc;
  for (int j = 0; j < N; j++) FL out[j * LB + l] = x[(nc * N + j) * LB + l];
  for (int ch = 0; ch < nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N * LB;
      const double *xr = x + (ch * N + k) * LB;
      for (int j = 0; j <= k; j++) FL out[j * LB + l] += yr[j * LB + l] * xr[l];
    }
}

static void factor_v(const Dims *d, const double *Y, const double *om, double *K, int *fail) {
  int N = d->N, nc = d->nc;
  memset(K, 0, sizeof(double) * (size_t)N * N * LB);
  double yi[LB];
  for (int ch = 0; ch < nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + (size_t)(ch * N + k) * N * LB;
      const double *w = om + (ch * N + k) * LB;
      for (int i = 0; i <= k; i++) {
        FL yi[l] = w[l] * yr[i * LB + l];
        double *Ki = K + (size_t)i * N * LB;
        for (int j = 0; j <= i; j++) FL Ki[j * LB + l] += yi[l] * yr[j * LB + l];
      }
    }
  for (int k = 0; k < N; k++) FL K[((size_t)k * N + k) * LB + l] += om[(nc * N + k) * LB + l];
  double sv[LB], r[LB];
  for (int j = 0; j < N; j++) {
    double *Kj = K + (size_t)j * N * LB;
    FL sv[l] = Kj[j * LB + l];
    for (int q = 0; q < j; q++) FL sv[l] -= Kj[q * LB + l] * Kj[q * LB + l];
    FL { int bad = !(sv[l] > 0.0); fail[l] |= bad; r[l] = sqrt(bad ? 1.0 : sv[l]); Kj[j * LB + l] = r[l]; }
    for (int i = j + 1; i < N; i++) {
      double *Ki = K + (size_t)i * N * LB, tv[LB];
      FL tv[l] = Ki[j * LB + l];
      for (int q = 0; q < j; q++) FL tv[l] -= Ki[q * LB + l] * Kj[q * LB + l];
      FL Ki[j * LB + l] = tv[l] / r[l];
    }
  }
}

static void chol_solve_v(int N, const double *Lm, double *x) {
  for (int i = 0; i < N; i++) {
    double sv[LB];
    FL sv[l] = x[i * LB + l];
    for (int q = 0; q < i; q++) FL sv[l] -= Lm[((size_t)i * N + q) * LB + l] * x[q * LB + l];
    FL x[i * LB + l] = sv[l] / Lm[((size_t)i * N + i) * LB + l];
  }
  for (int i = N - 1; i >= 0; i--) {
    double sv[LB];
    FL sv[l] = x[i * LB + l];
    for (int q = i + 1; q < N; q++) FL sv[l] -= Lm[((size_t)q * N + i) * LB + l] * x[q * LB + l];
    FL x[i * LB + l] = sv[l] / Lm[((size_t)i * N + i) * LB + l];
  }
}

static void gz_v(const Dims *d, const double *v, const double *s, double *out) {
  int nv = d->nv, nl = d->nl;
  for (int i = 0; i < nv; i++) FL {
    double S = i < nl ? s[i * LB + l] : 0.0;
    out[i * LB + l] = v[i * LB + l] - S;
    out[(nv + i) * LB + l] = -v[i * LB + l] - S;
  }
  for (int i = 0; i < nl; i++) FL out[(2 * nv + i) * LB + l] = -s[i * LB + l];
}

typedef struct {
  double *v, *rp, *nu, *ru, *rs, *w, *om, *invk, *beta, *gp, *gm, *K, *rhov, *du, *dv, *ds, *dt,
      *dl, *rcot, *h, *xi, *invt, *invl;
} WorkV;

static double *alloc_work_v(const Dims *d, WorkV *W) {
  int nv = d->nv, m = d->m, N = d->N, nl = d->nl;
  size_t sz = ((size_t)nv * 4 + m * 9 + N * 3 + nl * 7 + (size_t)N * N) * LB + (size_t)m;
  double *p = (double *)calloc(sz, sizeof(double)), *p0 = p;
  W->v = p; p += nv * LB; W->rp = p; p += m * LB; W->nu = p; p += nv * LB; W->ru = p; p += N * LB;
  W->rs = p; p += nl * LB; W->w = p; p += m * LB; W->om = p; p += nv * LB; W->invk = p; p += nl * LB;
  W->beta = p; p += nl * LB; W->gp = p; p += nl * LB; W->gm = p; p += nl * LB; W->K = p; p += (size_t)N * N * LB;
  W->rhov = p; p += nv * LB; W->du = p; p += N * LB; W->dv = p; p += nv * LB; W->ds = p; p += nl * LB;
  W->dt = p; p += m * LB; W->dl = p; p += m * LB; W->rcot = p; p += m * LB; W->xi = p; p += m * LB;
  W->invt = p; p += m * LB; W->invl = p; p += m * LB; W->h = p; p += m; (void)p;
  return p0;
}

static void weights_v(const Dims *d, const double *c, const double *t, const double *lam, WorkV *W) {
  int nv = d->nv, nl = d->nl, m = d->m;
  for (int i = 0; i < m * LB; i++) { W->invt[i] = 1.0 / t[i]; W->invl[i] = 1.0 / lam[i]; W->w[i] = lam[i] * W->invt[i]; }
  for (int i = 0; i < nv * LB; i++) W->om[i] = c[i] + W->w[i] + W->w[nv * LB + i];
  for (int i = 0; i < nl * LB; i++) {
    double wp = W->w[i], wm = W->w[nv * LB + i], q = 2 * d->rho2 + W->w[2 * nv * LB + i];
    double ik = 1.0 / (q + wp + wm);
    W->invk[i] = ik; W->beta[i] = (wm - wp) * ik; W->gp[i] = (q + 2 * wm) * ik; W->gm[i] = (q + 2 * wp) * ik;
    W->om[i] = c[i] + (q * (wp + wm) + 4 * wp * wm) * ik;
  }
}

static void direction_v(const Dims *d, const double *Y, WorkV *W) {
  int nv = d->nv, nl = d->nl, m = d->m, N = d->N;
  double *xi = W->xi;
  for (int i = 0; i < m * LB; i++) xi[i] = W->w[i] * W->rp[i] - W->rcot[i];
  for (int i = 0; i < nv * LB; i++) W->rhov[i] = xi[nv * LB + i] - xi[i] - W->nu[i];
  for (int i = 0; i < nl * LB; i++)
    W->rhov[i] = W->beta[i] * (W->rs[i] - xi[2 * nv * LB + i]) - W->gp[i] * xi[i] + W->gm[i] * xi[nv * LB + i] - W->nu[i];
  matvecT_v(d, Y, W->rhov, W->du);
  chol_solve_v(N, W->K, W->du);
  matvec_v(d, Y, NULL, W->du, W->dv, 0);
  for (int i = 0; i < nl * LB; i++)
    W->ds[i] = (xi[i] + xi[nv * LB + i] + xi[2 * nv * LB + i] - W->rs[i]) * W->invk[i] - W->beta[i] * W->dv[i];
  gz_v(d, W->dv, W->ds, W->dt);
  for (int i = 0; i < m * LB; i++) { W->dt[i] = -W->rp[i] - W->dt[i]; W->dl[i] = -W->rcot[i] - W->w[i] * W->dt[i]; }
}

static void max_step_v(int m, const WorkV *W, double *alpha) {
  double r[LB];
  FL r[l] = 0.0;
  for (int i = 0; i < m; i++) FL {
    double a = W->dt[i * LB + l] * W->invt[i * LB + l], b = W->dl[i * LB + l] * W->invl[i * LB + l];
    double mn = a < b ? a : b;
    r[l] = mn < r[l] ? mn : r[l];
  }
  FL alpha[l] = 1.0 / (-r[l] > 1.0 ? -r[l] : 1.0);
}

/* the block IPM: Y, y0, c, tau in block layout; u, s, t, lam out; status / iters per lane */
static void ipm_v(const Dims *d, WorkV *W, const double *Y, const double *y0, const double *c,
                  const double *tau, const double *bound, double *u, double *s, double *t,
                  double *lam, int *iters, int *status) {
  int nv = d->nv, nl = d->nl, m = d->m, N = d->N;
  double ymax[LB], rpmax[LB], mu[LB], lmax[LB], rumax[LB], rsmax[LB], aa[LB], tgt[LB], al[LB];
  int done[LB], fail[LB];
  FL { ymax[l] = 0.0; done[l] = 0; fail[l] = 0; status[l] = 1; iters[l] = 0; }
  for (int i = 0; i < nv * N; i++) FL { double a = fabs(Y[i * LB + l]); ymax[l] = a > ymax[l] ? a : ymax[l]; fail[l] |= !isfinite(Y[i * LB + l]); }
  for (int i = 0; i < nv; i++) FL fail[l] |= !(isfinite(y0[i * LB + l]) && isfinite(c[i * LB + l]) && isfinite(tau[i * LB + l]));
  FL if (fail[l]) { status[l] = 2; done[l] = 1; }
  for (int i = 0; i < nv; i++) { W->h[i] = bound[i]; W->h[nv + i] = bound[i]; }
  for (int i = 0; i < nl; i++) W->h[2 * nv + i] = 0.0;
  for (int j = 0; j < N * LB; j++) u[j] = 0.0;
  for (int i = 0; i < nl; i++) FL { double a = fabs(y0[i * LB + l]) - bound[i]; s[i * LB + l] = (a > 0 ? a : 0.0) + 1.0; }
  gz_v(d, y0, s, W->rp);
  for (int i = 0; i < m; i++) FL { double a = W->h[i] - W->rp[i * LB + l]; t[i * LB + l] = a > 1.0 ? a : 1.0; lam[i * LB + l] = 1.0; }
  for (int i = 0; i < nl; i++) FL lam[(2 * nv + i) * LB + l] = d->lam_slack0 * d->rho1;
  double mu_floor = 0.1 * d->tol_gap;
  for (int it = 0; it <= d->max_iter; it++) {
    matvec_v(d, Y, y0, u, W->v, 1);
    gz_v(d, W->v, s, W->rp);
    FL { rpmax[l] = 0.0; mu[l] = 0.0; lmax[l] = 0.0; rumax[l] = 0.0; rsmax[l] = 0.0; }
    for (int i = 0; i < m; i++) FL {
      double r = W->rp[i * LB + l] + t[i * LB + l] - W->h[i];
      W->rp[i * LB + l] = r;
      double a = fabs(r); rpmax[l] = a > rpmax[l] ? a : rpmax[l];
      mu[l] += t[i * LB + l] * lam[i * LB + l];
      lmax[l] = lam[i * LB + l] > lmax[l] ? lam[i * LB + l] : lmax[l];
    }
    FL mu[l] /= m;
    for (int i = 0; i < nv * LB; i++) W->nu[i] = c[i] * (W->v[i] - tau[i]) + lam[i] - lam[nv * LB + i];
    matvecT_v(d, Y, W->nu, W->ru);
    for (int j = 0; j < N; j++) FL { double a = fabs(W->ru[j * LB + l]); rumax[l] = a > rumax[l] ? a : rumax[l]; }
    for (int i = 0; i < nl; i++) FL {
      double r = 2 * d->rho2 * s[i * LB + l] + d->rho1 - lam[i * LB + l] - lam[(nv + i) * LB + l] - lam[(2 * nv + i) * LB + l];
      W->rs[i * LB + l] = r;
      double a = fabs(r); rsmax[l] = a > rsmax[l] ? a : rsmax[l];
    }
    int all_done = 1;
    FL {
      if (!done[l]) {
        if (!isfinite(mu[l]) || !isfinite(rpmax[l] + rumax[l] + rsmax[l])) { status[l] = 2; done[l] = 1; }
        else if (rpmax[l] <= d->tol && rumax[l] <= d->tol * (1.0 + lmax[l] * ymax[l])
                 && rsmax[l] <= d->tol * (1.0 + lmax[l]) && mu[l] <= d->tol_gap) { status[l] = 0; done[l] = 1; }
      }
      all_done &= done[l];
    }
    if (all_done || it == d->max_iter) break;
    FL iters[l] += !done[l];
    weights_v(d, c, t, lam, W);
    FL fail[l] = 0;
    factor_v(d, Y, W->om, W->K, fail);
    FL if (fail[l] && !done[l]) { status[l] = 2; done[l] = 1; }
    for (int i = 0; i < m * LB; i++) W->rcot[i] = lam[i];
    direction_v(d, Y, W);
    max_step_v(m, W, aa);
    double muaff[LB];
    FL muaff[l] = 0.0;
    for (int i = 0; i < m; i++) FL muaff[l] += (t[i * LB + l] + aa[l] * W->dt[i * LB + l]) * (lam[i * LB + l] + aa[l] * W->dl[i * LB + l]);
    FL {
      muaff[l] /= m;
      double sig = muaff[l] / mu[l]; sig = sig > 1.0 ? 1.0 : sig; sig = sig * sig * sig;
      double g = sig * mu[l]; tgt[l] = g < mu_floor ? mu_floor : g;
    }
    for (int i = 0; i < m; i++) FL W->rcot[i * LB + l] = lam[i * LB + l] + (W->dt[i * LB + l] * W->dl[i * LB + l] - tgt[l]) * W->invt[i * LB + l];
    direction_v(d, Y, W);
    max_step_v(m, W, al);
    FL { double a = d->eta * al[l]; al[l] = a > 1.0 ? 1.0 : a; }
    for (int j = 0; j < N; j++) FL u[j * LB + l] += done[l] ? 0.0 : al[l] * W->du[j * LB + l];
    for (int i = 0; i < nl; i++) FL s[i * LB + l] += done[l] ? 0.0 : al[l] * W->ds[i * LB + l];
    for (int i = 0; i < m; i++) FL {
      t[i * LB + l] += done[l] ? 0.0 : al[l] * W->dt[i * LB + l];
      lam[i * LB + l] += done[l] ? 0.0 : al[l] * W->dl[i * LB + l];
    }
  }
  for (int j = 0; j < N; j++) FL if (status[l] == 0 && !isfinite(u[j * LB + l])) status[l] = 2;
}

/* gather sample b's block (n doubles per sample, contiguous) into lane l of a block array */
static void gather(const double *src, int n, const int *idx, double *dst) {
  for (int l = 0; l < LB; l++) {
    const double *p = src + (size_t)idx[l] * n;
    for (int i = 0; i < n; i++) dst[(size_t)i * LB + l] = p[i];
  }
}

static void scatter(const double *src, int n, const int *idx, int nreal, double *dst) {
  for (int l = 0; l < nreal; l++) {
    double *p = dst + (size_t)idx[l] * n;
    for (int i = 0; i < n; i++) p[i] = src[(size_t)i * LB + l];
  }
}

void mpcil_qp_solve_blocks(int b0, int b1, const int *ip, const double *dp, const int *chan,
                           const double *A, const double *Bu, const double *e, const double *dx0,
                           const double *ref, const double *c, const double *tau, const double *bound,
                           double *M, double *Y, double *y0, double *u, double *s, double *t, double *lam,
                           int *iters, int *status) {
  Dims d = make_dims(ip, dp, chan);
  int N = d.N, nx = d.nx, nv = d.nv, m = d.m, W = N + 1, nl = d.nl;
  int nA = N * nx * nx, nB = N * nx, nX = nx, nR = (N + 1) * nx, nM = (N + 1) * nx * W, nY = nv * N;
  size_t blk = (size_t)(nA + 2 * nB + nX + nR + 2 * nv + nM + nY + nv + N + nl + 2 * m) * LB;
  double *buf = (double *)malloc(blk * sizeof(double));
  double *bA = buf, *bB = bA + (size_t)nA * LB, *be = bB + (size_t)nB * LB, *bx = be + (size_t)nB * LB;
  double *br = bx + (size_t)nX * LB, *bc = br + (size_t)nR * LB, *bt = bc + (size_t)nv * LB;
  double *bM = bt + (size_t)nv * LB, *bY = bM + (size_t)nM * LB, *by0 = bY + (size_t)nY * LB;
  double *bu = by0 + (size_t)nv * LB, *bs = bu + (size_t)N * LB, *btt = bs + (size_t)nl * LB;
  double *bl = btt + (size_t)m * LB;
  WorkV Wk;
  double *wbuf = alloc_work_v(&d, &Wk);
  int idx[LB], it_l[LB], st_l[LB];
  for (int s0 = b0; s0 < b1; s0 += LB) {
    int nreal = b1 - s0 < LB ? b1 - s0 : LB;
    for (int l = 0; l < LB; l++) idx[l] = s0 + (l < nreal ? l : nreal - 1);
    gather(A, nA, idx, bA); gather(Bu, nB, idx, bB); gather(e, nB, idx, be); gather(dx0, nX, idx, bx);
    gather(ref, nR, idx, br); gather(c, nv, idx, bc); gather(tau, nv, idx, bt);
    condense_v(&d, bA, bB, be, bx, br, bM, bY, by0);
    ipm_v(&d, &Wk, bY, by0, bc, bt, bound, bu, bs, btt, bl, it_l, st_l);
    scatter(bM, nM, idx, nreal, M); scatter(bY, nY, idx, nreal, Y); scatter(by0, nv, idx, nreal, y0);
    scatter(bu, N, idx, nreal, u); scatter(bs, nl, idx, nreal, s); scatter(btt, m, idx, nreal, t);
    scatter(bl, m, idx, nreal, lam);
    for (int l = 0; l < nreal; l++) { iters[idx[l]] = it_l[l]; status[idx[l]] = st_l[l]; }
  }
  free(wbuf);
  free(buf);
}

/* Adjoint of u0 (incoming gradient g[b]) to A, Bu, e, dx0, ref, c, tau. Returns per-sample ok. */
void mpcil_qp_vjp(int b0, int b1, const int *ip, const double *dp, const int *chan,
                  const double *A, const double *c, const double *tau, const double *M,
                  const double *Y, const double *y0, const double *u, const double *t,
                  const double *lam, const double *g, double *gA, double *gB, double *ge,
                  double *gdx0, double *gref, double *gc, double *gtau, int *ok) {
  Dims d = make_dims(ip, dp, chan);
  int N = d.N, nx = d.nx, nv = d.nv, m = d.m, nl = d.nl, W = N + 1;
  double *buf;
  Work Wk = alloc_work(&d, &buf);
  double *gM = (double *)calloc((size_t)(N + 1) * nx * W + 2 * nx * W, sizeof(double));
  double *cur = gM + (size_t)(N + 1) * nx * W, *nxt = cur + nx * W;
  for (int b = b0; b < b1; b++) {
    const double *Yb = Y + (size_t)b * nv * N, *y0b = y0 + (size_t)b * nv, *cb = c + (size_t)b * nv;
    const double *taub = tau + (size_t)b * nv, *ub = u + (size_t)b * N, *Mb = M + (size_t)b * (N + 1) * nx * W;
    const double *Ab = A + (size_t)b * N * nx * nx;
    double *gAb = gA + (size_t)b * N * nx * nx, *gBb = gB + (size_t)b * N * nx, *geb = ge + (size_t)b * N * nx;
    double *grefb = gref + (size_t)b * (N + 1) * nx, *gcb = gc + (size_t)b * nv, *gtb = gtau + (size_t)b * nv;
    memset(gAb, 0, sizeof(double) * N * nx * nx); memset(gBb, 0, sizeof(double) * N * nx);
    memset(geb, 0, sizeof(double) * N * nx); memset(grefb, 0, sizeof(double) * (N + 1) * nx);
    memset(gcb, 0, sizeof(double) * nv); memset(gtb, 0, sizeof(double) * nv);
    memset(gdx0 + (size_t)b * nx, 0, sizeof(double) * nx);
    ok[b] = 0;
    if (g[b] == 0.0) { ok[b] = 1; continue; }
    weights(&d, cb, t + (size_t)b * m, lam + (size_t)b * m, Wk.w, Wk.om, Wk.invk, Wk.beta, Wk.gp, Wk.gm,
            Wk.invt, Wk.invl);
    if (factor(&d, Yb, Wk.om, Wk.K)) continue;
    double *a = Wk.du, *al = Wk.dv;
    for (int j = 0; j < N; j++) a[j] = 0.0;
    a[0] = g[b];
    chol_solve(N, Wk.K, a);
    matvec(&d, Yb, NULL, a, al, 0);
    matvec(&d, Yb, y0b, ub, Wk.v, 1);
    const double *lb = lam + (size_t)b * m;
    int fin = 1;
    for (int i = 0; i < nv; i++) {
      Wk.nu[i] = cb[i] * (Wk.v[i] - taub[i]) + lb[i] - lb[nv + i];
      gcb[i] = -al[i] * (Wk.v[i] - taub[i]);
      gtb[i] = al[i] * cb[i];
      if (!isfinite(al[i])) fin = 0;
    }
    if (!fin) { memset(gcb, 0, sizeof(double) * nv); memset(gtb, 0, sizeof(double) * nv); continue; }
    /* direct gradients on M_{k+1}: state rows of Y (columns j <= k) and of y0 (column N) */
    memset(gM, 0, sizeof(double) * (size_t)(N + 1) * nx * W);
    for (int ch = 0; ch < d.nc; ch++) {
      int sidx = d.chan[ch];
      for (int k = 0; k < N; k++) {
        int r = ch * N + k;
        double oa = Wk.om[r] * al[r];
        double *row = gM + (size_t)(k + 1) * nx * W + sidx * W;
        for (int j = 0; j <= k; j++) row[j] = -(Wk.nu[r] * a[j] + oa * ub[j]);
        row[N] = -oa;
        grefb[(k + 1) * nx + sidx] = -oa;
      }
    }
    /* reverse sweep through M_{k+1} = A_k M_k + E_k */
    memcpy(cur, gM + (size_t)N * nx * W, sizeof(double) * nx * W);
    for (int k = N - 1; k >= 0; k--) {
      const double *Mk = Mb + (size_t)k * nx * W, *ak = Ab + (size_t)k * nx * nx;
      for (int i = 0; i < nx; i++) {
        gBb[k * nx + i] = cur[i * W + k];
        geb[k * nx + i] = cur[i * W + N];
        for (int l = 0; l < nx; l++) {
          double acc = cur[i * W + N] * Mk[l * W + N];
          for (int j = 0; j < k; j++) acc += cur[i * W + j] * Mk[l * W + j];
          gAb[(k * nx + i) * nx + l] = acc;
        }
      }
      /* only the columns of M_k that are not structurally zero (j < k, and N) matter */
      const double *direct = gM + (size_t)k * nx * W;
      for (int l = 0; l < nx; l++) {
        double *o = nxt + l * W;
        const double *dr = direct + l * W;
        for (int j = 0; j < k; j++) o[j] = dr[j];
        o[N] = dr[N];
        for (int i = 0; i < nx; i++) {
          double a = ak[i * nx + l];
          const double *ci = cur + i * W;
          for (int j = 0; j < k; j++) o[j] += a * ci[j];
          o[N] += a * ci[N];
        }
      }
      double *sw = cur; cur = nxt; nxt = sw;
    }
    for (int l = 0; l < nx; l++) gdx0[(size_t)b * nx + l] = cur[l * W + N];
    (void)nl;
    ok[b] = 1;
  }
  free(gM);
  free(buf);
}
"""

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared", "-std=c99", "-fno-math-errno", "-fno-trapping-math",
          "-fassociative-math", "-fno-signed-zeros")


def cache_dir() -> Path:
    """``$MPCIL_CACHE`` or ``~/.cache/mpcil``, plus ``qp``."""
    return _cache_dir("qp")


_LIB: ctypes.CDLL | None = None
_TRIED = False


def load() -> ctypes.CDLL | None:
    """The compiled kernel (built on first use, cached), or ``None`` with a warning."""
    global _LIB, _TRIED
    if _TRIED:
        return _LIB
    _TRIED = True
    lib = build_shared_library(C_SOURCE, "mpcil_qp", CFLAGS, extra_key=(cpu_signature(),),
                               directory=cache_dir(), compiler=find_compiler(),
                               what="the qp kernel", fallback="the qp backend uses its torch engine",
                               stacklevel=3)
    if lib is None:
        return None
    dll = ctypes.CDLL(str(lib))
    ptr, c_int = ctypes.c_void_p, ctypes.c_int
    dll.mpcil_qp_solve_blocks.argtypes = [c_int, c_int] + [ptr] * 20
    dll.mpcil_qp_solve_blocks.restype = None
    dll.mpcil_qp_vjp.argtypes = [c_int, c_int] + [ptr] * 21
    dll.mpcil_qp_vjp.restype = None
    _LIB = dll
    return dll


def addr(a: np.ndarray) -> int:
    """Address of a C-contiguous float64 / int32 buffer (cheaper than ``a.ctypes.data``)."""
    if not a.flags.c_contiguous or a.dtype not in (np.float64, np.int32):
        raise TypeError(f"internal error: kernel buffers must be C-contiguous float64/int32, "
                        f"got {a.dtype} {a.shape}")
    return a.__array_interface__["data"][0]
