/* mpcil qp kernel: the linearisation, the condensing, the interior point method and the KKT
   adjoint of the qp backend (mpcil/mpc/qp_backend.py, docs/mpc.md), LB samples at once.

   Compiled by mpcil/mpc/qp_kernel.py with the machine's C compiler, once per CPU and flags,
   and cached; built also with -DLB=1 for remainders of 1-2 samples. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "mpcil_qp.h"

/* the kernel's working view of mpcil_qp_config, with the derived sizes */
typedef struct {
  int N, nx, nc, nv, nl, m, max_iter, ntheta, need_grad, P;
  const int *chan;
  double rho1, rho2, tol, tol_gap, eta, lam_slack0;
  /* linearisation about the centreline (mpcil.mpc.condense): table of [A | B | e] rows on a grid
     of step ds from s_min, and the piecewise-linear curvature (knots, values, segment slopes) */
  int n_grid, n_knots, delta_col, n_groups, cost;
  double s_min, ds, v_x, step, gain;
  const double *tab_vals, *tab_slopes, *knots, *kappa, *kslope;
} Dims;

/* Y holds the channel rows only, packed: row (ch, k) has its k + 1 structurally nonzero entries
   j = 0..k, at YROW; the u rows are the identity and are not stored */
#define YROW(d, ch, k) ((size_t)((ch) * (d)->P + (k) * ((k) + 1) / 2) * LB)

static Dims make_dims(const mpcil_qp_config *cfg) {
  Dims d;
  d.N = cfg->horizon; d.nx = cfg->nx; d.nc = cfg->n_channels; d.max_iter = cfg->max_iter;
  d.ntheta = cfg->n_theta; d.need_grad = cfg->need_grad;
  d.nv = (d.nc + 1) * d.N; d.P = d.N * (d.N + 1) / 2; d.nl = d.N; d.m = 2 * d.nv + d.nl; d.chan = cfg->chan;
  d.rho1 = cfg->rho1; d.rho2 = cfg->rho2; d.tol = cfg->tol; d.tol_gap = cfg->tol_gap; d.eta = cfg->eta;
  d.lam_slack0 = cfg->lam_slack0;
  d.n_grid = cfg->n_grid; d.n_knots = cfg->n_knots; d.delta_col = cfg->delta_col;
  d.n_groups = cfg->n_groups; d.cost = cfg->cost;
  d.s_min = cfg->s_min; d.ds = cfg->ds; d.v_x = cfg->v_x; d.step = cfg->step; d.gain = cfg->gain;
  d.tab_vals = cfg->tab_vals; d.tab_slopes = cfg->tab_slopes; d.knots = cfg->knots;
  d.kappa = cfg->kappa; d.kslope = cfg->kslope;
  return d;
}



/* ===================== forward: LB samples at once, SIMD lanes = samples ======================
   Arrays of a block carry a trailing lane index: X[i * LB + l]; every loop over a problem index
   has an inner loop over the LB lanes, which the compiler vectorises. The algorithm is the one
   of BatchedIPM (mpcil/mpc/qp_backend.py, the batched-torch reference the tests compare with);
   a lane that has converged (or failed) is frozen by a select, never by a product. */
#ifndef LB
#define LB 8 /* SIMD lanes = samples solved together; the library is also built with -DLB=1 */
#endif
#define FL _Pragma("omp simd") for (int l = 0; l < LB; l++)

static void condense_v(const Dims *d, const double *A, const double *Bu, const double *e,
                       const double *dx0, const double *ref, double *M, double *Y, double *y0) {
  int N = d->N, nx = d->nx, W = N + 1, nc = d->nc;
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
  for (int ch = 0; ch < nc; ch++) {
    int sidx = d->chan[ch];
    for (int k = 0; k < N; k++) {
      const double *row = M + ((size_t)(k + 1) * nx + sidx) * W * LB;
      double *yr = Y + YROW(d, ch, k);
      for (int j = 0; j <= k; j++) FL yr[j * LB + l] = row[j * LB + l];
      FL y0[(ch * N + k) * LB + l] = row[N * LB + l] + ref[((k + 1) * nx + sidx) * LB + l];
    }
  }
  for (int k = 0; k < N; k++) FL y0[(nc * N + k) * LB + l] = 0.0;
}

static void matvec_v(const Dims *d, const double *Y, const double *y0, const double *u, double *v, int add0) {
  int N = d->N, nc = d->nc;
  for (int ch = 0; ch < nc; ch++)
    for (int k = 0; k < N; k++) {
      const double *yr = Y + YROW(d, ch, k);
      double acc[LB];
      FL acc[l] = add0 ? y0[(ch * N + k) * LB + l] : 0.0;
      for (int j = 0; j <= k; j++) FL acc[l] += yr[j * LB + l] * u[j * LB + l];
      FL v[(ch * N + k) * LB + l] = acc[l];
    }
  for (int k = 0; k < N; k++) FL v[(nc * N + k) * LB + l] = (add0 ? y0[(nc * N + k) * LB + l] : 0.0) + u[k * LB + l];
}

#define NC_MAX 8 /* channels per horizon step (4 or 5 here) */
static void matvecT_v(const Dims *d, const double *Y, const double *x, double *out) {
  /* out = Y^T x, one horizon step k at a time: the nc channel rows of step k share the support
     j <= k, so out (N x LB) stays in L1 while each row is read once */
  int N = d->N, nc = d->nc;
  for (int j = 0; j < N; j++) FL out[j * LB + l] = x[(nc * N + j) * LB + l];
  for (int k = 0; k < N; k++) {
    const double *yr[NC_MAX], *xr[NC_MAX];
    for (int ch = 0; ch < nc; ch++) { yr[ch] = Y + YROW(d, ch, k); xr[ch] = x + (ch * N + k) * LB; }
#define TERM(c) yr[c][j * LB + l] * xr[c][l]
    if (nc == 4)
      for (int j = 0; j <= k; j++) FL out[j * LB + l] += TERM(0) + TERM(1) + TERM(2) + TERM(3);
    else if (nc == 5)
      for (int j = 0; j <= k; j++) FL out[j * LB + l] += TERM(0) + TERM(1) + TERM(2) + TERM(3) + TERM(4);
    else
      for (int ch = 0; ch < nc; ch++)
        for (int j = 0; j <= k; j++) FL out[j * LB + l] += TERM(ch);
#undef TERM
  }
}

static void factor_v(const Dims *d, const double *Y, const double *om, double *K, int *fail) {
  /* K = Y^T diag(om) Y (lower triangle) as N rank-nc updates, one per horizon step k (the channel
     rows of step k have support j <= k): K and the nc rows stay in L1. Then Cholesky in place. */
  int N = d->N, nc = d->nc;
  memset(K, 0, sizeof(double) * (size_t)N * N * LB);
  double z[NC_MAX][LB];
  for (int k = 0; k < N; k++) {
    const double *yr[NC_MAX], *w[NC_MAX];
    for (int ch = 0; ch < nc; ch++) { yr[ch] = Y + YROW(d, ch, k); w[ch] = om + (ch * N + k) * LB; }
    for (int i = 0; i <= k; i++) {
      for (int ch = 0; ch < nc; ch++) FL z[ch][l] = w[ch][l] * yr[ch][i * LB + l];
      double *Ki = K + (size_t)i * N * LB;
      /* the channel count unrolled (4: delta, 5: delta_rate) so the sums stay in registers */
#define TERM(c) z[c][l] * yr[c][j * LB + l]
      if (nc == 4)
        for (int j = 0; j <= i; j++) FL Ki[j * LB + l] += TERM(0) + TERM(1) + TERM(2) + TERM(3);
      else if (nc == 5)
        for (int j = 0; j <= i; j++) FL Ki[j * LB + l] += TERM(0) + TERM(1) + TERM(2) + TERM(3) + TERM(4);
      else
        for (int ch = 0; ch < nc; ch++)
          for (int j = 0; j <= i; j++) FL Ki[j * LB + l] += TERM(ch);
#undef TERM
    }
  }
  for (int k = 0; k < N; k++) FL K[((size_t)k * N + k) * LB + l] += om[(nc * N + k) * LB + l];
  double sv[LB], r[LB];
  for (int j = 0; j < N; j++) {
    double *Kj = K + (size_t)j * N * LB;
    FL sv[l] = Kj[j * LB + l];
    for (int q = 0; q < j; q++) FL sv[l] -= Kj[q * LB + l] * Kj[q * LB + l];
    FL { int bad = !(sv[l] > 0.0); fail[l] |= bad; double rt = sqrt(bad ? 1.0 : sv[l]); Kj[j * LB + l] = rt; r[l] = 1.0 / rt; }
    for (int i = j + 1; i < N; i++) {
      double *Ki = K + (size_t)i * N * LB, tv[LB];
      FL tv[l] = Ki[j * LB + l];
      for (int q = 0; q < j; q++) FL tv[l] -= Ki[q * LB + l] * Kj[q * LB + l];
      FL Ki[j * LB + l] = tv[l] * r[l];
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
  /* (the residual maxima are reset every iteration; zero-initialised here as well, which gcc's
     -Wmaybe-uninitialized cannot see through the lane loop) */
  double ymax[LB], rpmax[LB] = {0}, mu[LB], lmax[LB], rumax[LB] = {0}, rsmax[LB] = {0}, aa[LB], tgt[LB], al[LB];
  int done[LB], fail[LB];
  FL { ymax[l] = 1.0; done[l] = 0; fail[l] = 0; status[l] = 1; iters[l] = 0; }
  for (int i = 0; i < d->nc * d->P; i++) FL { double a = fabs(Y[i * LB + l]); ymax[l] = a > ymax[l] ? a : ymax[l]; fail[l] |= !isfinite(Y[i * LB + l]); }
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
    /* step fraction max(eta, 1 - sqrt(mu)) -> 1 as mu -> 0 (a fixed 0.99 caps the final rate
       at mu / 100 per iteration; 1 - mu was faster still but failed more often far outside
       the lane, where the reduced KKT matrix is worst conditioned) */
    FL { double e = 1.0 - sqrt(mu[l]); e = e > d->eta ? e : d->eta; double a = e * al[l]; al[l] = a > 1.0 ? 1.0 : a; }
    for (int j = 0; j < N; j++) FL u[j * LB + l] += done[l] ? 0.0 : al[l] * W->du[j * LB + l];
    for (int i = 0; i < nl; i++) FL s[i * LB + l] += done[l] ? 0.0 : al[l] * W->ds[i * LB + l];
    for (int i = 0; i < m; i++) FL {
      t[i * LB + l] += done[l] ? 0.0 : al[l] * W->dt[i * LB + l];
      lam[i * LB + l] += done[l] ? 0.0 : al[l] * W->dl[i * LB + l];
    }
  }
  for (int j = 0; j < N; j++) FL if (status[l] == 0 && !isfinite(u[j * LB + l])) status[l] = 2;
}

/* The QP data of a block from x0 and the per-group weights (mpcil.mpc.condense.Condenser, in C):
   sigma_k = sigma_0 + k v_x dt; x_ref(sigma_k); A, B, e interpolated in the table; dx0; c, tau
   per row; and, with need_grad, their derivatives in sigma_0 (A, B, e, ref) and theta (c, tau). */
static void linearise_v(const Dims *d, const double *x0, const double *cg, const double *tg,
                        const double *dcg, const double *dtg, double *A, double *Bu, double *e,
                        double *dx0, double *ref, double *c, double *tau, double *tA, double *tB,
                        double *te, double *tref, double *dc, double *dtau) {
  int N = d->N, nx = d->nx, k2 = nx * nx, wdt = k2 + 2 * nx, nk = d->n_knots, G = d->n_groups;
  double top = d->n_grid - 1.0;
  for (int k = 0; k <= N; k++)
    for (int l = 0; l < LB; l++) {
      double sig = x0[2 * LB + l] + k * d->step;
      int lo = 0, hi = nk;  /* first knot >= sig (numpy searchsorted, side left) */
      while (lo < hi) { int mid = (lo + hi) / 2; if (d->knots[mid] < sig) lo = mid + 1; else hi = mid; }
      double dk = d->kslope[lo], kap;
      if (sig < d->knots[0] || sig > d->knots[nk - 1]) kap = 0.0;
      else if (lo == 0) kap = d->kappa[0];
      else kap = d->kappa[lo - 1] + (sig - d->knots[lo - 1]) * dk;
      double *rk = ref + (size_t)k * nx * LB, *trk = tref + (size_t)k * nx * LB;
      for (int i = 0; i < nx; i++) { rk[i * LB + l] = 0.0; trk[i * LB + l] = 0.0; }
      rk[1 * LB + l] = d->v_x * kap; trk[1 * LB + l] = d->v_x * dk;
      rk[2 * LB + l] = sig; trk[2 * LB + l] = 1.0;
      if (d->delta_col >= 0) { rk[d->delta_col * LB + l] = d->gain * kap; trk[d->delta_col * LB + l] = d->gain * dk; }
      if (k == N) continue;
      double pr = (sig - d->s_min) / d->ds, pos = pr < 0.0 ? 0.0 : (pr > top ? top : pr);
      int id = (int)floor(pos);
      if (id > d->n_grid - 1) id = d->n_grid - 1;
      double fr = pos - id, inside = (pr > 0.0 && pr < top) ? 1.0 / d->ds : 0.0;
      const double *v = d->tab_vals + (size_t)id * wdt, *sl = d->tab_slopes + (size_t)id * wdt;
      for (int q = 0; q < k2; q++) {
        A[((size_t)k * k2 + q) * LB + l] = v[q] + fr * sl[q];
        tA[((size_t)k * k2 + q) * LB + l] = inside * sl[q];
      }
      for (int i = 0; i < nx; i++) {
        Bu[(k * nx + i) * LB + l] = v[k2 + i] + fr * sl[k2 + i];
        tB[(k * nx + i) * LB + l] = inside * sl[k2 + i];
        e[(k * nx + i) * LB + l] = v[k2 + nx + i] + fr * sl[k2 + nx + i];
        te[(k * nx + i) * LB + l] = inside * sl[k2 + nx + i];
      }
    }
  for (int i = 0; i < nx; i++) FL dx0[i * LB + l] = x0[i * LB + l] - ref[i * LB + l];
  for (int g = 0; g < G; g++)
    for (int k = 0; k < N; k++) FL {
      c[(g * N + k) * LB + l] = cg[g * LB + l];
      tau[(g * N + k) * LB + l] = tg[g * LB + l];
    }
  for (int j = 0; j < d->ntheta; j++)
    for (int g = 0; g < G; g++)
      for (int k = 0; k < N; k++) FL {
        dc[((size_t)j * G * N + g * N + k) * LB + l] = dcg[(j * G + g) * LB + l];
        dtau[((size_t)j * G * N + g * N + k) * LB + l] = dtg[(j * G + g) * LB + l];
      }
}

/* cost weight and target per row group (d, phi, boxes..., u) from theta, and their theta
   derivatives (mpcil.mpc.condense.Condenser.weights): cost 0 = "weights", theta = (log W_d,
   log W_phi, log W_u, d_bar); cost 1 = "setpoint", theta = (d_bar, phi_bar, log W_u) */
static void group_weights_v(const Dims *d, const double *th, double *cg, double *tg, double *dcg,
                            double *dtg) {
  int G = d->n_groups, nth = d->ntheta;
  for (int i = 0; i < G; i++) FL { cg[i * LB + l] = 0.0; tg[i * LB + l] = 0.0; }
  for (int i = 0; i < nth * G; i++) FL { dcg[i * LB + l] = 0.0; dtg[i * LB + l] = 0.0; }
#define DC(j, g) dcg[((j) * G + (g)) * LB + l]
#define DT(j, g) dtg[((j) * G + (g)) * LB + l]
  if (d->cost == 0)
    FL {
      double c0 = 2.0 * exp(th[0 * LB + l]), c1 = 2.0 * exp(th[1 * LB + l]), cu = 2.0 * exp(th[2 * LB + l]);
      cg[0 * LB + l] = c0; cg[1 * LB + l] = c1; cg[(G - 1) * LB + l] = cu; tg[0 * LB + l] = th[3 * LB + l];
      DC(0, 0) = c0; DC(1, 1) = c1; DC(2, G - 1) = cu; DT(3, 0) = 1.0;
    }
  else
    FL {
      double cu = 2.0 * exp(th[2 * LB + l]);
      cg[0 * LB + l] = 2.0; cg[1 * LB + l] = 2.0; cg[(G - 1) * LB + l] = cu;
      tg[0 * LB + l] = th[0 * LB + l]; tg[1 * LB + l] = th[1 * LB + l];
      DC(2, G - 1) = cu; DT(0, 0) = 1.0; DT(1, 1) = 1.0;
    }
#undef DC
#undef DT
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

/* Unit-seed adjoint of u0 at the solution, through the condensing and the linearisation point,
   to J_x = d u0 / d x0 (nx) and J_th = d u0 / d theta (ntheta), per lane. u0 is a scalar, so the
   VJP of any incoming gradient g is g * (J_x, J_th): one Cholesky solve per sample, no Jacobian
   of the solution. Tangents: d(A, Bu, e, ref)/d sigma_0 and d(c, tau)/d theta_j. */
static void adjoint_v(const Dims *d, WorkV *W, const double *A, const double *M, const double *Y,
                      const double *y0, const double *c, const double *tau, const double *u,
                      const double *t, const double *lam, const double *tA, const double *tB,
                      const double *te, const double *tref, const double *dc, const double *dtau,
                      double *Jx, double *Jth, int *gok) {
  int N = d->N, nx = d->nx, nv = d->nv, nc = d->nc, Wd = N + 1;
  int fail[LB];
  weights_v(d, c, t, lam, W);
  FL fail[l] = 0;
  factor_v(d, Y, W->om, W->K, fail);
  double *a = W->du, *al = W->dv, *v = W->v, *nu = W->nu, *gc = W->rhov, *gt = W->xi;
  for (int j = 0; j < N; j++) FL a[j * LB + l] = j == 0 ? 1.0 : 0.0;
  chol_solve_v(N, W->K, a);
  matvec_v(d, Y, NULL, a, al, 0);
  matvec_v(d, Y, y0, u, v, 1);
  for (int i = 0; i < nv * LB; i++) {
    double dv = v[i] - tau[i];
    nu[i] = c[i] * dv + lam[i] - lam[nv * LB + i];
    gc[i] = -al[i] * dv;
    gt[i] = al[i] * c[i];
  }
  /* reverse sweep through M_{k+1} = A_k M_k + E_k; cur = dL/dM_{k+1} on its live columns (j <= k
     and the offset column N); the direct part on M_{k+1} (its channel rows) is added on the fly */
  double *cur = W->rcot, *nxt = W->dt, gs[LB];  /* nx * Wd * LB each (fits: m >= nx * (N + 1)) */
  FL gs[l] = 0.0;
  for (int i = 0; i < nx * Wd * LB; i++) cur[i] = 0.0;
  for (int k = N - 1; k >= 0; k--) {
    /* direct gradient on M_{k+1} from rows r = ch * N + k of Y (columns j <= k) and y0 (column N) */
    for (int ch = 0; ch < nc; ch++) {
      int r = ch * N + k, sidx = d->chan[ch];
      double *row = cur + (size_t)sidx * Wd * LB;
      double oa[LB];
      FL { oa[l] = W->om[r * LB + l] * al[r * LB + l]; row[N * LB + l] -= oa[l];
           gs[l] -= oa[l] * tref[((k + 1) * nx + sidx) * LB + l]; }
      for (int j = 0; j <= k; j++) FL row[j * LB + l] -= nu[r * LB + l] * a[j * LB + l] + oa[l] * u[j * LB + l];
    }
    const double *Mk = M + (size_t)k * nx * Wd * LB, *ak = A + (size_t)k * nx * nx * LB;
    for (int i = 0; i < nx; i++) {
      const double *ci = cur + (size_t)i * Wd * LB;
      FL gs[l] += ci[k * LB + l] * tB[(k * nx + i) * LB + l] + ci[N * LB + l] * te[(k * nx + i) * LB + l];
      for (int q = 0; q < nx; q++) {
        const double *mq = Mk + (size_t)q * Wd * LB;
        double acc[LB];
        FL acc[l] = ci[N * LB + l] * mq[N * LB + l];
        for (int j = 0; j < k; j++) FL acc[l] += ci[j * LB + l] * mq[j * LB + l];
        FL gs[l] += acc[l] * tA[((k * nx + i) * nx + q) * LB + l];
      }
    }
    for (int q = 0; q < nx; q++) {
      double *o = nxt + (size_t)q * Wd * LB;
      for (int j = 0; j < k; j++) FL o[j * LB + l] = 0.0;
      FL o[N * LB + l] = 0.0;
      for (int i = 0; i < nx; i++) {
        const double *aiq = ak + (i * nx + q) * LB, *ci = cur + (size_t)i * Wd * LB;
        for (int j = 0; j < k; j++) FL o[j * LB + l] += aiq[l] * ci[j * LB + l];
        FL o[N * LB + l] += aiq[l] * ci[N * LB + l];
      }
      for (int j = k; j < N; j++) FL o[j * LB + l] = 0.0;
    }
    double *sw = cur; cur = nxt; nxt = sw;
  }
  /* dx0 = x0 - ref_0: d/dx0 directly, and -ref_0' through sigma_0; sigma_0 is x0[2] */
  FL {
    double gsl = gs[l];
    for (int q = 0; q < nx; q++) gsl -= cur[((size_t)q * Wd + N) * LB + l] * tref[q * LB + l];
    gs[l] = gsl;
  }
  for (int q = 0; q < nx; q++) FL Jx[q * LB + l] = cur[((size_t)q * Wd + N) * LB + l] + (q == 2 ? gs[l] : 0.0);
  for (int j = 0; j < d->ntheta; j++) {
    double acc[LB];
    FL acc[l] = 0.0;
    for (int i = 0; i < nv; i++) FL acc[l] += dc[((size_t)j * nv + i) * LB + l] * gc[i * LB + l] + dtau[((size_t)j * nv + i) * LB + l] * gt[i * LB + l];
    FL Jth[j * LB + l] = acc[l];
  }
  FL {
    int fin = !fail[l];
    for (int q = 0; q < nx; q++) fin &= isfinite(Jx[q * LB + l]);
    for (int j = 0; j < d->ntheta; j++) fin &= isfinite(Jth[j * LB + l]);
    gok[l] = fin;
  }
}

int mpcil_qp_lanes(void) { return LB; }

int mpcil_qp_layout(size_t *out, int n) {
#define CF(f) offsetof(mpcil_qp_config, f)
#define IO(f) offsetof(mpcil_qp_io, f)
  const size_t v[] = {
      sizeof(mpcil_qp_config), CF(horizon), CF(nx), CF(n_channels), CF(max_iter), CF(n_theta),
      CF(need_grad), CF(n_grid), CF(n_knots), CF(delta_col), CF(n_groups), CF(cost), CF(reserved),
      CF(rho1), CF(rho2), CF(tol), CF(tol_gap), CF(eta), CF(lam_slack0), CF(s_min), CF(ds),
      CF(v_x), CF(step), CF(gain), CF(chan), CF(tab_vals), CF(tab_slopes), CF(knots), CF(kappa),
      CF(kslope), CF(bound),
      sizeof(mpcil_qp_io), IO(x0), IO(theta), IO(u), IO(s), IO(t), IO(lam), IO(iters), IO(status),
      IO(jac_x0), IO(jac_theta), IO(grad_ok)};
#undef CF
#undef IO
  int count = (int)(sizeof(v) / sizeof(v[0]));
  for (int i = 0; i < count && i < n; i++) out[i] = v[i];
  return count < n ? count : n;
}

/* Solve samples [b0, b1) in blocks of LB lanes: cost weights, linearisation, condensing, IPM and
   (need_grad) the adjoint. Inputs per sample: x0 (nx) and theta (ntheta). */
void mpcil_qp_solve_blocks(int b0, int b1, const mpcil_qp_config *cfg, const mpcil_qp_io *io) {
  const double *x0 = io->x0, *theta = io->theta, *bound = cfg->bound;
  double *u = io->u, *s = io->s, *t = io->t, *lam = io->lam, *Jx = io->jac_x0, *Jth = io->jac_theta;
  int *iters = io->iters, *status = io->status, *gok = io->grad_ok;
  Dims d = make_dims(cfg);
  int N = d.N, nx = d.nx, nv = d.nv, m = d.m, W = N + 1, nl = d.nl, nth = d.ntheta, G = d.n_groups;
  int nA = N * nx * nx, nB = N * nx, nR = (N + 1) * nx, nM = (N + 1) * nx * W, nY = d.nc * d.P;
  int nIn = nx + nth + 2 * G + 2 * nth * G;
  size_t blk = (size_t)(nIn + 2 * nA + 4 * nB + nx + 2 * nR + 2 * nv + 2 * nth * nv + nM + nY + nv
                        + N + nl + 2 * m + nx + nth) * LB;
  double *buf = (double *)malloc(blk * sizeof(double)), *p = buf;
#define CARVE(name, n) double *name = p; p += (size_t)(n) * LB;
  CARVE(bx0, nx) CARVE(bth, nth) CARVE(bcg, G) CARVE(btg, G) CARVE(bdcg, nth * G) CARVE(bdtg, nth * G)
  CARVE(bA, nA) CARVE(bB, nB) CARVE(be, nB) CARVE(bdx, nx) CARVE(br, nR) CARVE(bc, nv) CARVE(bt, nv)
  CARVE(btA, nA) CARVE(btB, nB) CARVE(bte, nB) CARVE(btr, nR) CARVE(bdc, nth * nv) CARVE(bdt, nth * nv)
  CARVE(bM, nM) CARVE(bY, nY) CARVE(by0, nv) CARVE(bu, N) CARVE(bs, nl) CARVE(btt, m) CARVE(bl, m)
  CARVE(bJx, nx) CARVE(bJt, nth)
#undef CARVE
  WorkV Wk;
  double *wbuf = alloc_work_v(&d, &Wk);
  int idx[LB], it_l[LB], st_l[LB], gk_l[LB];
  for (int s0 = b0; s0 < b1; s0 += LB) {
    int nreal = b1 - s0 < LB ? b1 - s0 : LB;
    for (int l = 0; l < LB; l++) idx[l] = s0 + (l < nreal ? l : nreal - 1);
    gather(x0, nx, idx, bx0); gather(theta, nth, idx, bth);
    group_weights_v(&d, bth, bcg, btg, bdcg, bdtg);
    linearise_v(&d, bx0, bcg, btg, bdcg, bdtg, bA, bB, be, bdx, br, bc, bt, btA, btB, bte, btr, bdc, bdt);
    condense_v(&d, bA, bB, be, bdx, br, bM, bY, by0);
    ipm_v(&d, &Wk, bY, by0, bc, bt, bound, bu, bs, btt, bl, it_l, st_l);
    scatter(bu, N, idx, nreal, u); scatter(bs, nl, idx, nreal, s); scatter(btt, m, idx, nreal, t);
    scatter(bl, m, idx, nreal, lam);
    for (int l = 0; l < nreal; l++) { iters[idx[l]] = it_l[l]; status[idx[l]] = st_l[l]; }
    if (!d.need_grad) continue;
    adjoint_v(&d, &Wk, bA, bM, bY, by0, bc, bt, bu, btt, bl, btA, btB, bte, btr, bdc, bdt, bJx, bJt, gk_l);
    scatter(bJx, nx, idx, nreal, Jx); scatter(bJt, nth, idx, nreal, Jth);
    for (int l = 0; l < nreal; l++) gok[idx[l]] = gk_l[l] && st_l[l] == 0;
  }
  free(wbuf);
  free(buf);
}
