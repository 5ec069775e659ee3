/* mpcil CasADi backend solver: SQP + Riccati interior point + IFT adjoint (paper sec. 3.2 and
   4.3; the algorithm is described in mpcil/mpc/casadi_backend.py and docs/mpc_casadi.md).

   Not compiled on its own: mpcil/mpc/codegen.py generates a translation unit with the
   CasADi model functions (mpc_f, mpc_jac, mpc_jh, their MPC_*_SZ_* sizes) and the problem sizes
   (NX, NH = horizon, NBX = boxed states, NKP = curvature window parameters), which then
   includes this file. */
#include <math.h>
#include <string.h>

#include "mpcil_sqp.h"

#if NX > MPCIL_SQP_MAX_NX
#error "NX exceeds MPCIL_SQP_MAX_NX (mpcil_sqp.h)"
#endif

#define NU1 (NX + 1)
#define NIS (5 + 2 * NBX) /* inequality slots per stage: u up/lo, 2 per boxed state, lane x3 */
#define ID 3             /* index of d in x */
#define IPHI 4           /* index of phi in x */
#ifndef COLD_TMIN
#define COLD_TMIN 1.0
#endif
#ifndef COLD_MU0
#define COLD_MU0 1.0
#endif
#ifndef QPTOL_COLD
#define QPTOL_COLD 1e-5
#endif

enum { INIT_COLD = 0, INIT_WARM = 1, INIT_WARM_DUAL = 2 }; /* initial guess of a sample */
enum { ST_OK = 0, ST_MAXITER = 1, ST_QPFAIL = 2, ST_NAN = 3, ST_RICCATI = 4 };

typedef struct {
    double tol, qptol, umax, hw, rho1, rho2, sigcap;
    int maxit, qpmaxit, cost, nbx, bidx[NX];
    double xmax[NX];
    double wd, wphi, wu, dbar, phibar; /* cost weights of this sample */
} prob_t;

typedef struct {
    double A[NH][NX][NX], B[NH][NX], c[NH][NX];          /* linearisation, defects */
    double Q[NH + 1][NX][NX], S[NH][NX], R[NH];          /* LQ Hessian (Newton matrix) */
    double q[NH + 1][NX], r[NH];                         /* LQ linear terms */
    double P[NH + 1][NX][NX], K[NH][NX], Rb[NH];         /* Riccati factors */
    double p[NH + 1][NX], kff[NH];
    double hss[NH + 1], hds[NH + 1], qs[NH + 1];         /* slack Schur complement */
    double dx[NH + 1][NX], du[NH], ds[NH + 1];           /* QP iterate */
    double ddx[NH + 1][NX], ddu[NH], dds[NH + 1];        /* Newton direction */
    double e[NH][NX];                                    /* linear dynamics residual */
    double b[NH + 1][NIS], rp[NH + 1][NIS], sg[NH + 1][NIS], w[NH + 1][NIS];
    double dt[NH + 1][NIS], dl[NH + 1][NIS];
    double it[NH + 1][NIS], il[NH + 1][NIS];             /* 1 / t, 1 / lambda (interior point) */
    int upin[NH];                                        /* u_k at a bound (backward only) */
} work_t;

/* ------------------------------------------------------------------ model wrappers */
static int eval_jac(const double *x, double u, const double *kp, double *xn, double *jac) {
    const double *arg[MPC_JAC_SZ_ARG]; double *res[MPC_JAC_SZ_RES];
    casadi_int iw[MPC_JAC_SZ_IW + 1]; double wk[MPC_JAC_SZ_W + 1];
    arg[0] = x; arg[1] = &u; arg[2] = kp; res[0] = xn; res[1] = jac;
    return mpc_jac(arg, res, iw, wk, 0);
}

static int eval_f(const double *x, double u, const double *kp, double *xn) {
    const double *arg[MPC_F_SZ_ARG]; double *res[MPC_F_SZ_RES];
    casadi_int iw[MPC_F_SZ_IW + 1]; double wk[MPC_F_SZ_W + 1];
    arg[0] = x; arg[1] = &u; arg[2] = kp; res[0] = xn;
    return mpc_f(arg, res, iw, wk, 0);
}

static int eval_jh(const double *x, double u, const double *lam, const double *kp,
                   double *xn, double *jac, double *hes) {
    const double *arg[MPC_JH_SZ_ARG]; double *res[MPC_JH_SZ_RES];
    casadi_int iw[MPC_JH_SZ_IW + 1]; double wk[MPC_JH_SZ_W + 1];
    arg[0] = x; arg[1] = &u; arg[2] = lam; arg[3] = kp; res[0] = xn; res[1] = jac; res[2] = hes;
    return mpc_jh(arg, res, iw, wk, 0);
}

static void set_problem(prob_t *pb, const mpcil_sqp_options *opts, const double *th) {
    int j;
    pb->tol = opts->tol; pb->qptol = opts->qp_tol;
    pb->maxit = opts->max_iter; pb->qpmaxit = opts->qp_max_iter;
    pb->umax = opts->u_max; pb->hw = opts->half_width;
    pb->rho1 = opts->rho1; pb->rho2 = opts->rho2;
    pb->cost = opts->cost; pb->sigcap = opts->sigma_cap;
    pb->nbx = 0;
    for (j = 0; j < NX; j++) {
        pb->xmax[j] = opts->x_max[j];
        if (isfinite(pb->xmax[j]) && pb->nbx < NBX) pb->bidx[pb->nbx++] = j;
    }
    if (pb->cost == 0) { /* weights: (log W_d, log W_phi, log W_u, d_bar) */
        pb->wd = exp(th[0]); pb->wphi = exp(th[1]); pb->wu = exp(th[2]);
        pb->dbar = th[3]; pb->phibar = 0.0;
    } else { /* setpoint: (d_bar, phi_bar, log W_u) */
        pb->wd = 1.0; pb->wphi = 1.0; pb->wu = exp(th[2]);
        pb->dbar = th[0]; pb->phibar = th[1];
    }
}

/* ------------------------------------------------------------------ inequalities
   slot layout of stage k (contiguous valid range [slot_lo(k), slot_hi(k))):
   0 u<=umax, 1 -u<=umax (k<N); 2+2i / 3+2i box of state bidx[i] (k>=1);
   2+2nbx: d-s<=hw, 3+2nbx: -d-s<=hw, 4+2nbx: -s<=0 (k>=1). */
static int slot_lo(int k) { return k < NH ? 0 : 2; }
static int slot_hi(const prob_t *pb, int k) { (void)pb; return k >= 1 ? NIS : 2; }
static int slot_valid(const prob_t *pb, int k, int i) { return i >= slot_lo(k) && i < slot_hi(pb, k); }

/* right-hand sides b (constraint a^T z <= b in the QP's delta variables) */
static void set_rhs(const prob_t *pb, work_t *W, double X[][NX], const double *U) {
    int k, i, L = 2 + 2 * pb->nbx;
    for (k = 0; k <= NH; k++) {
        if (k < NH) { W->b[k][0] = pb->umax - U[k]; W->b[k][1] = pb->umax + U[k]; }
        if (k == 0) continue;
        for (i = 0; i < pb->nbx; i++) {
            int j = pb->bidx[i];
            W->b[k][2 + 2 * i] = pb->xmax[j] - X[k][j];
            W->b[k][3 + 2 * i] = pb->xmax[j] + X[k][j];
        }
        W->b[k][L] = pb->hw - X[k][ID];
        W->b[k][L + 1] = pb->hw + X[k][ID];
        W->b[k][L + 2] = 0.0;
    }
}

/* a_i^T z for every slot of stage k given (dx_k, du_k, s_k) */
static void stage_az(const prob_t *pb, const double *dxk, double duk, double sk, double *az) {
    int i, L = 2 + 2 * pb->nbx;
    az[0] = duk; az[1] = -duk;
    for (i = 0; i < pb->nbx; i++) { double v = dxk[pb->bidx[i]]; az[2 + 2 * i] = v; az[3 + 2 * i] = -v; }
    az[L] = dxk[ID] - sk; az[L + 1] = -dxk[ID] - sk; az[L + 2] = -sk;
}

/* sum_i a_i v_i projected on x_k (added to gx), u_k (returned in *gu) and s_k (in *gs) */
static void stage_at(const prob_t *pb, int k, const double *v, double *gxk, double *gu, double *gs) {
    int i, L = 2 + 2 * pb->nbx;
    *gu = 0.0; *gs = 0.0;
    if (k < NH) *gu = v[0] - v[1];
    if (k == 0) return;
    for (i = 0; i < pb->nbx; i++) gxk[pb->bidx[i]] += v[2 + 2 * i] - v[3 + 2 * i];
    gxk[ID] += v[L] - v[L + 1];
    *gs = -v[L] - v[L + 1] - v[L + 2];
}

/* ------------------------------------------------------------------ Riccati (nu = 1) */
/* factorise: Q[1..N], S[0..N-1], R[0..N-1], A, B -> P, K, Rb. Returns 0 or ST_RICCATI. */
static int riccati_factor(work_t *W) {
    int k, i, j, l;
    double PB[NX], PA[NX][NX], Sb[NX];
    memcpy(W->P[NH], W->Q[NH], sizeof(W->P[NH]));
    for (k = NH - 1; k >= 0; k--) {
        double (*P1)[NX] = W->P[k + 1];
        double rb = W->R[k];
        if (W->upin[k]) { /* control fixed at its bound: a stage without control */
            W->Rb[k] = 1.0;
            for (j = 0; j < NX; j++) { W->K[k][j] = 0.0; Sb[j] = 0.0; }
            rb = 1.0;
            goto propagate;
        }
        /* P1 is symmetric: PB = P1 B as a sum of rows */
        for (j = 0; j < NX; j++) PB[j] = 0.0;
        for (i = 0; i < NX; i++) {
            double bi = W->B[k][i];
            for (j = 0; j < NX; j++) PB[j] += bi * P1[i][j];
        }
        for (i = 0; i < NX; i++) rb += W->B[k][i] * PB[i];
        if (!(rb > 0.0) || !isfinite(rb)) return ST_RICCATI;
        W->Rb[k] = rb;
        for (j = 0; j < NX; j++) Sb[j] = W->S[k][j];
        for (i = 0; i < NX; i++) {
            double pbi = PB[i];
            for (j = 0; j < NX; j++) Sb[j] += pbi * W->A[k][i][j];
        }
        for (j = 0; j < NX; j++) W->K[k][j] = -Sb[j] / rb;
    propagate:
        if (k == 0) break;
        {
            double (*Pk)[NX] = W->P[k], irb = 1.0 / rb;
            for (i = 0; i < NX; i++) {          /* PA = P1 A */
                for (j = 0; j < NX; j++) PA[i][j] = 0.0;
                for (l = 0; l < NX; l++) {
                    double pil = P1[i][l];
                    for (j = 0; j < NX; j++) PA[i][j] += pil * W->A[k][l][j];
                }
            }
            for (i = 0; i < NX; i++) {          /* P = Q - Sb Sb^T / rb + A^T P1 A */
                double sbi = Sb[i] * irb;
                for (j = 0; j < NX; j++) Pk[i][j] = W->Q[k][i][j] - sbi * Sb[j];
                for (l = 0; l < NX; l++) {
                    double ali = W->A[k][l][i];
                    for (j = 0; j < NX; j++) Pk[i][j] += ali * PA[l][j];
                }
            }
            for (i = 0; i < NX; i++)            /* exactly symmetric */
                for (j = i + 1; j < NX; j++) Pk[j][i] = Pk[i][j];
        }
    }
    return ST_OK;
}

/* solve with linear terms q, r and defects e; dx0 given in W->ddx[0]; writes ddx, ddu */
static void riccati_solve(work_t *W) {
    int k, i, j;
    double v[NX];
    memcpy(W->p[NH], W->q[NH], sizeof(W->p[NH]));
    for (k = NH - 1; k >= 0; k--) {
        double rb = W->r[k], skff;
        for (i = 0; i < NX; i++) v[i] = W->p[k + 1][i];
        for (j = 0; j < NX; j++) { /* v = p + P e (P symmetric: a sum of rows) */
            double ej = W->e[k][j];
            for (i = 0; i < NX; i++) v[i] += ej * W->P[k + 1][j][i];
        }
        for (i = 0; i < NX; i++) rb += W->B[k][i] * v[i];
        W->kff[k] = W->upin[k] ? 0.0 : -rb / W->Rb[k];
        if (k == 0) break;
        skff = W->Rb[k] * W->kff[k];
        for (j = 0; j < NX; j++) W->p[k][j] = W->q[k][j] - W->K[k][j] * skff; /* Sb^T kff */
        for (i = 0; i < NX; i++) {
            double vi = v[i];
            for (j = 0; j < NX; j++) W->p[k][j] += vi * W->A[k][i][j];
        }
    }
    for (k = 0; k < NH; k++) {
        double u = W->kff[k];
        for (j = 0; j < NX; j++) u += W->K[k][j] * W->ddx[k][j];
        W->ddu[k] = u;
        for (i = 0; i < NX; i++) {
            double s = W->e[k][i] + W->B[k][i] * u;
            for (j = 0; j < NX; j++) s += W->A[k][i][j] * W->ddx[k][j];
            W->ddx[k + 1][i] = s;
        }
    }
}

/* ------------------------------------------------------------------ Newton matrix
   Cost Hessian (+ optional exact Hf handled by the caller) plus A^T Sigma A with the lane slack
   eliminated. Requires W->sg (Sigma per slot). */
static void build_newton_matrix(const prob_t *pb, work_t *W) {
    int k, i, L = 2 + 2 * pb->nbx;
    for (k = 0; k <= NH; k++) {
        if (k < NH) W->R[k] += W->sg[k][0] + W->sg[k][1];
        if (k == 0) continue;
        for (i = 0; i < pb->nbx; i++) {
            int j = pb->bidx[i];
            W->Q[k][j][j] += W->sg[k][2 + 2 * i] + W->sg[k][3 + 2 * i];
        }
        {
            double s1 = W->sg[k][L], s2 = W->sg[k][L + 1], s3 = W->sg[k][L + 2];
            double hss = 2.0 * pb->rho2 + s1 + s2 + s3, hds = -s1 + s2;
            W->hss[k] = hss; W->hds[k] = hds;
            /* (s1 + s2) - hds^2 / hss without cancellation */
            W->Q[k][ID][ID] += ((s1 + s2) * (2.0 * pb->rho2 + s3) + 4.0 * s1 * s2) / hss;
        }
    }
}

static void cost_hessian(const prob_t *pb, work_t *W) {
    int k;
    memset(W->Q, 0, sizeof(W->Q)); memset(W->S, 0, sizeof(W->S));
    for (k = 0; k <= NH; k++) {
        if (k < NH) W->R[k] = 2.0 * pb->wu;
        if (k == 0) continue;
        W->Q[k][ID][ID] = 2.0 * pb->wd;
        W->Q[k][IPHI][IPHI] = 2.0 * pb->wphi;
    }
}

/* gradient of the cost at the linearisation point (X, U) */
static void cost_gradient(const prob_t *pb, double X[][NX], const double *U, double gx[][NX],
                          double *gu) {
    int k;
    memset(gx, 0, sizeof(double) * (NH + 1) * NX);
    for (k = 0; k <= NH; k++) {
        if (k < NH) gu[k] = 2.0 * pb->wu * U[k];
        if (k == 0) continue;
        gx[k][ID] = 2.0 * pb->wd * (X[k][ID] - pb->dbar);
        gx[k][IPHI] = 2.0 * pb->wphi * (X[k][IPHI] - pb->phibar);
    }
}

/* ------------------------------------------------------------------ QP interior point */
/* Dual residual of the QP (or, at dx = du = 0, of the NLP with the QP's multipliers): the
   costates solve the x rows exactly; returns max |u row|, |s row| relative to the gradients. */
static double dual_residual(const prob_t *pb, work_t *W, double gx[][NX], const double *gu,
                            double Lm[][NIS]) {
    int k, i, j;
    /* lamn is set at k = NH before it is read (zero-initialised for -Wmaybe-uninitialized) */
    double lam[NX], lamn[NX] = {0}, res = 0.0, sc = 1.0;
    for (k = NH; k >= 0; k--) {
        double gxa[NX], au, as;
        for (j = 0; j < NX; j++) gxa[j] = 0.0;
        if (k >= 1) {
            gxa[ID] = 2.0 * pb->wd * W->dx[k][ID] + gx[k][ID];
            gxa[IPHI] = 2.0 * pb->wphi * W->dx[k][IPHI] + gx[k][IPHI];
            for (j = 0; j < NX; j++) if (fabs(gx[k][j]) > sc) sc = fabs(gx[k][j]);
        }
        stage_at(pb, k, Lm[k], gxa, &au, &as);
        if (k >= 1) {
            double rs = pb->rho1 + 2.0 * pb->rho2 * W->ds[k] + as;
            if (fabs(rs) > res) res = fabs(rs);
        }
        if (k < NH) {
            double ru = 2.0 * pb->wu * W->du[k] + gu[k] + au;
            if (fabs(gu[k]) > sc) sc = fabs(gu[k]);
            for (j = 0; j < NX; j++) ru += W->B[k][j] * lamn[j];
            if (fabs(ru) > res) res = fabs(ru);
            for (j = 0; j < NX; j++) lam[j] = gxa[j];
            for (i = 0; i < NX; i++) {
                double li = lamn[i];
                for (j = 0; j < NX; j++) lam[j] += li * W->A[k][i][j];
            }
        } else {
            for (j = 0; j < NX; j++) lam[j] = gxa[j];
        }
        memcpy(lamn, lam, sizeof(lam));
    }
    return res / sc;
}

/* QP in deltas (dx, du) around (X, U) and absolute slacks s, with the linearised dynamics
   A, B, c. warm != 0: start from the previous QP's (s, t, lambda), moved into the interior. */
static int qp_solve(const prob_t *pb, work_t *W, double X[][NX], const double *U,
                    double gx[][NX], const double *gu, double T[][NIS], double Lm[][NIS],
                    int warm, double qptol, int *nit) {
    int k, i, j, it, m = 0, best_ok = 0;
    double mu, az[NIS];
    memset(W->dx, 0, sizeof(W->dx)); memset(W->du, 0, sizeof(W->du));
    set_rhs(pb, W, X, U);
    for (k = 1; k <= NH; k++) {
        if (!warm) {
            double ex = fabs(X[k][ID]) - pb->hw;
            W->ds[k] = (ex > 0.0 ? ex : 0.0) + 1.0;
        } else if (W->ds[k] < 1e-3) W->ds[k] = 1e-3;
    }
    W->ds[0] = 0.0;
    for (k = 0; k <= NH; k++) {
        stage_az(pb, W->dx[k], k < NH ? W->du[k] : 0.0, W->ds[k], az);
        for (i = slot_lo(k); i < slot_hi(pb, k); i++) {
            double sl = W->b[k][i] - az[i];
            m++;
            if (warm) {
                T[k][i] = sl > 1e-3 ? sl : 1e-3;
                if (Lm[k][i] < 1e-3) Lm[k][i] = 1e-3;
            } else {
                T[k][i] = sl > COLD_TMIN ? sl : COLD_TMIN;
                Lm[k][i] = COLD_MU0 / T[k][i];
            }
        }
    }
    for (it = 0; it < pb->qpmaxit; it++) {
        double res_p = 0.0, res_d, res_e = 0.0;
        mu = 0.0;
        for (k = 0; k <= NH; k++) {
            stage_az(pb, W->dx[k], k < NH ? W->du[k] : 0.0, W->ds[k], az);
            for (i = slot_lo(k); i < slot_hi(pb, k); i++) {
                double r = az[i] + T[k][i] - W->b[k][i];
                W->rp[k][i] = r;
                if (fabs(r) > res_p) res_p = fabs(r);
                mu += T[k][i] * Lm[k][i];
            }
        }
        mu /= m;
        for (k = 0; k < NH; k++)
            for (i = 0; i < NX; i++) {
                double s = W->c[k][i] + W->B[k][i] * W->du[k] - W->dx[k + 1][i];
                for (j = 0; j < NX; j++) s += W->A[k][i][j] * W->dx[k][j];
                W->e[k][i] = s;
                if (fabs(s) > res_e) res_e = fabs(s);
            }
        res_d = dual_residual(pb, W, gx, gu, Lm);
        if (!(isfinite(res_p) && isfinite(res_d) && isfinite(res_e) && isfinite(mu))) {
            *nit = it; return ST_NAN;
        }
        if (res_p <= qptol && res_e <= qptol && res_d <= qptol && mu <= qptol) {
            *nit = it; return ST_OK;
        }
        best_ok = (res_p <= 100.0 * qptol && res_e <= 100.0 * qptol && res_d <= 100.0 * qptol
                   && mu <= 100.0 * qptol);
        /* Newton matrix */
        for (k = 0; k <= NH; k++) {
            int lo = slot_lo(k), hi = slot_hi(pb, k);
            for (i = lo; i < hi; i++) { W->it[k][i] = 1.0 / T[k][i]; W->il[k][i] = 1.0 / Lm[k][i]; }
            for (i = lo; i < hi; i++) W->sg[k][i] = Lm[k][i] * W->it[k][i];
        }
        cost_hessian(pb, W);
        build_newton_matrix(pb, W);
        memset(W->upin, 0, sizeof(W->upin));
        if (riccati_factor(W) != ST_OK) { *nit = it; return best_ok ? ST_OK : ST_RICCATI; }
        {
            double alpha = 1.0, target = 0.0, tau;
            int pass;
            for (pass = 0; pass < 2; pass++) {
                /* w_i: predictor Sigma r_p ; corrector + (target - dt dl) / t */
                for (k = 0; k <= NH; k++) {
                    double au, as;
                    {
                        int lo = slot_lo(k), hi = slot_hi(pb, k);
                        for (i = lo; i < hi; i++) W->w[k][i] = W->sg[k][i] * W->rp[k][i];
                        if (pass == 1)
                            for (i = lo; i < hi; i++)
                                W->w[k][i] += (target - W->dt[k][i] * W->dl[k][i]) * W->it[k][i];
                    }
                    for (j = 0; j < NX; j++) W->q[k][j] = 0.0;
                    if (k >= 1) {
                        W->q[k][ID] = 2.0 * pb->wd * W->dx[k][ID] + gx[k][ID];
                        W->q[k][IPHI] = 2.0 * pb->wphi * W->dx[k][IPHI] + gx[k][IPHI];
                    }
                    stage_at(pb, k, W->w[k], W->q[k], &au, &as);
                    if (k < NH) W->r[k] = 2.0 * pb->wu * W->du[k] + gu[k] + au;
                    if (k >= 1) {
                        W->qs[k] = pb->rho1 + 2.0 * pb->rho2 * W->ds[k] + as;
                        W->q[k][ID] -= W->hds[k] * W->qs[k] / W->hss[k];
                    }
                }
                for (j = 0; j < NX; j++) W->ddx[0][j] = 0.0;
                riccati_solve(W);
                W->dds[0] = 0.0;
                for (k = 1; k <= NH; k++)
                    W->dds[k] = -(W->qs[k] + W->hds[k] * W->ddx[k][ID]) / W->hss[k];
                /* dt, dl and the largest step to the boundary: alpha = min(1, 1 / max ratio) */
                {
                    double rmax = 0.0;
                    for (k = 0; k <= NH; k++) {
                        int lo = slot_lo(k), hi = slot_hi(pb, k);
                        stage_az(pb, W->ddx[k], k < NH ? W->ddu[k] : 0.0, W->dds[k], az);
                        for (i = lo; i < hi; i++) {
                            double dt = -W->rp[k][i] - az[i];
                            double dl = W->sg[k][i] * az[i] + W->w[k][i] - Lm[k][i];
                            double r1 = -dt * W->it[k][i], r2 = -dl * W->il[k][i];
                            W->dt[k][i] = dt; W->dl[k][i] = dl;
                            rmax = r1 > rmax ? r1 : rmax;
                            rmax = r2 > rmax ? r2 : rmax;
                        }
                    }
                    alpha = rmax > 1.0 ? 1.0 / rmax : 1.0;
                }
                if (pass == 0) {
                    double mua = 0.0, sigma;
                    for (k = 0; k <= NH; k++)
                        for (i = slot_lo(k); i < slot_hi(pb, k); i++)
                            mua += (T[k][i] + alpha * W->dt[k][i]) * (Lm[k][i] + alpha * W->dl[k][i]);
                    mua /= m;
                    sigma = mua / mu;
                    sigma = sigma * sigma * sigma;
                    if (sigma > 1.0) sigma = 1.0;
                    target = sigma * mu;
                    if (target < 0.1 * qptol) target = 0.1 * qptol; /* mu floor */
                }
            }
            tau = 1.0 - mu;
            if (tau < 0.99) tau = 0.99;
            alpha = alpha < 1.0 ? tau * alpha : 1.0;
            for (k = 0; k <= NH; k++) {
                for (j = 0; j < NX; j++) W->dx[k][j] += alpha * W->ddx[k][j];
                if (k < NH) W->du[k] += alpha * W->ddu[k];
                W->ds[k] += alpha * W->dds[k];
                for (i = slot_lo(k); i < slot_hi(pb, k); i++) {
                    double t = T[k][i] + alpha * W->dt[k][i], l = Lm[k][i] + alpha * W->dl[k][i];
                    T[k][i] = t < 1e-30 ? 1e-30 : t;   /* NaN stays NaN (caught above) */
                    Lm[k][i] = l < 1e-30 ? 1e-30 : l;
                }
            }
        }
    }
    *nit = it;
    return best_ok ? ST_OK : ST_QPFAIL;
}

/* ------------------------------------------------------------------ one sample */
static int linearise(const prob_t *pb, work_t *W, double X[][NX], const double *U,
                     const double *kp, double *defect) {
    int k, i, j;
    double xn[NX], jac[NX * NU1];
    *defect = 0.0;
    for (k = 0; k < NH; k++) {
        if (eval_jac(X[k], U[k], kp, xn, jac)) return ST_NAN;
        for (i = 0; i < NX; i++) {
            W->c[k][i] = xn[i] - X[k + 1][i];
            if (fabs(W->c[k][i]) > *defect) *defect = fabs(W->c[k][i]);
            for (j = 0; j < NX; j++) W->A[k][i][j] = jac[j * NX + i];
            W->B[k][i] = jac[NX * NX + i];
        }
    }
    (void)pb;
    return ST_OK;
}

/* sum of |defects| */
static double violation(double c[][NX]) {
    int k, j;
    double v = 0.0;
    for (k = 0; k < NH; k++) for (j = 0; j < NX; j++) v += fabs(c[k][j]);
    return v;
}

static int solve_one(const mpcil_sqp_options *opts, const double *x0, const double *th, const double *kp,
                     double *Xf, double *U, double *Sl, double *Tf, double *Lf, int init,
                     int *iters, int *qpiters) {
    prob_t pb;
    work_t W;
    double (*X)[NX] = (double (*)[NX])Xf;
    double (*T)[NIS] = (double (*)[NIS])Tf;
    double (*Lm)[NIS] = (double (*)[NIS])Lf;
    double gx[NH + 1][NX], gu[NH], Xt[NH + 1][NX], Ut[NH], defect;
    int k, j, it, st = ST_MAXITER, nit;
    set_problem(&pb, opts, th);
    *iters = 0; *qpiters = 0;
    memcpy(X[0], x0, sizeof(double) * NX);
    if (init == INIT_COLD) { /* cheap initial guess: roll f out with u = 0 */
        for (k = 0; k < NH; k++) {
            U[k] = 0.0;
            if (eval_f(X[k], U[k], kp, X[k + 1])) return ST_NAN;
        }
    }
    if (init == INIT_WARM_DUAL) for (k = 0; k <= NH; k++) W.ds[k] = Sl[k];
    if (pb.maxit > 0 && linearise(&pb, &W, X, U, kp, &defect)) return ST_NAN;
    for (it = 0; it < pb.maxit; it++) {
        double step = 0.0, alpha = 1.0, viol0;
        int warm = it > 0 || init == INIT_WARM_DUAL;
        cost_gradient(&pb, X, U, gx, gu);
        if (it > 0) { /* KKT of the NLP at the new point with the last QP's multipliers */
            memset(W.dx, 0, sizeof(W.dx)); memset(W.du, 0, sizeof(W.du));
            if (defect <= pb.tol && dual_residual(&pb, &W, gx, gu, Lm) <= pb.tol) return ST_OK;
        }
        /* inexact SQP: the first QP of a cold start (far from the solution) is solved loosely */
        st = qp_solve(&pb, &W, X, U, gx, gu, T, Lm, warm,
                      warm ? pb.qptol : (pb.qptol > QPTOL_COLD ? pb.qptol : QPTOL_COLD), &nit);
        *qpiters += nit;
        if (st != ST_OK && warm) { /* warm interior point stalled: restart it cold */
            st = qp_solve(&pb, &W, X, U, gx, gu, T, Lm, 0, pb.qptol, &nit);
            *qpiters += nit;
        }
        *iters = it + 1;
        if (st != ST_OK) return st;
        for (k = 0; k <= NH; k++) {
            for (j = 0; j < NX; j++) if (fabs(W.dx[k][j]) > step) step = fabs(W.dx[k][j]);
            if (k < NH && fabs(W.du[k]) > step) step = fabs(W.du[k]);
        }
        if (!isfinite(step)) return ST_NAN;
        /* full steps, halved only while the defects of the new point blow up (a guard for
           far-off linearisations; near the solution every step is a full step) */
        viol0 = violation(W.c);
        for (;;) {
            double viol1;
            for (k = 0; k <= NH; k++) {
                for (j = 0; j < NX; j++) Xt[k][j] = X[k][j] + alpha * W.dx[k][j];
                if (k < NH) Ut[k] = U[k] + alpha * W.du[k];
            }
            if (linearise(&pb, &W, Xt, Ut, kp, &defect)) return ST_NAN;
            viol1 = violation(W.c);
            if (viol1 <= 10.0 * viol0 + 2.0 || alpha < 1.0 / 16.0) break;
            alpha *= 0.5;
        }
        memcpy(X, Xt, sizeof(Xt));
        memcpy(U, Ut, sizeof(Ut));
        for (k = 0; k <= NH; k++) Sl[k] = W.ds[k];
        if (alpha == 1.0 && step <= pb.tol && defect <= pb.tol) return ST_OK;
        st = ST_MAXITER;
    }
    return st;
}

/* ------------------------------------------------------------------ IFT adjoint, one sample */
static int vjp_one(const mpcil_sqp_options *opts, const double *x0, const double *th, const double *kp,
                   const double *Xf, const double *U, const double *Tf, const double *Lf,
                   double gbar, double *gx0, double *gth, int nth) {
    prob_t pb;
    work_t W;
    const double (*X)[NX] = (const double (*)[NX])Xf;
    const double (*T)[NIS] = (const double (*)[NIS])Tf;
    const double (*Lm)[NIS] = (const double (*)[NIS])Lf;
    double lamn[NX], lam[NX], gxk[NX], xn[NX], jac[NX * NU1], hes[NU1 * NU1], xk[NX];
    int k, i, j, L;
    set_problem(&pb, opts, th);
    L = 2 + 2 * pb.nbx;
    for (k = 0; k <= NH; k++)
        for (i = 0; i < NIS; i++) {
            double s = slot_valid(&pb, k, i) ? Lm[k][i] / T[k][i] : 0.0;
            W.sg[k][i] = s < pb.sigcap ? s : pb.sigcap;
        }
    cost_hessian(&pb, &W);
    /* costates lambda_k = grad_x (cost + mu^T g) + A_k^T lambda_{k+1}; stage Hessians of
       lambda_{k+1}^T f(x_k, u_k) at the solution, backwards */
    for (k = NH; k >= 0; k--) {
        for (j = 0; j < NX; j++) gxk[j] = 0.0;
        if (k >= 1) {
            gxk[ID] = 2.0 * pb.wd * (X[k][ID] - pb.dbar) + Lm[k][L] - Lm[k][L + 1];
            gxk[IPHI] = 2.0 * pb.wphi * (X[k][IPHI] - pb.phibar);
            for (i = 0; i < pb.nbx; i++) gxk[pb.bidx[i]] += Lm[k][2 + 2 * i] - Lm[k][3 + 2 * i];
        }
        if (k == NH) { memcpy(lamn, gxk, sizeof(gxk)); continue; }
        memcpy(xk, k == 0 ? x0 : X[k], sizeof(xk));
        if (eval_jh(xk, U[k], lamn, kp, xn, jac, hes)) return ST_NAN;
        for (i = 0; i < NX; i++) {
            for (j = 0; j < NX; j++) W.A[k][i][j] = jac[j * NX + i];
            W.B[k][i] = jac[NX * NX + i];
        }
        for (i = 0; i < NX; i++) {
            if (k >= 1) for (j = 0; j < NX; j++) W.Q[k][i][j] += hes[j * NU1 + i];
            W.S[k][i] = hes[i * NU1 + NX];
        }
        W.R[k] += hes[NX * NU1 + NX];
        for (j = 0; j < NX; j++) {
            double s = gxk[j];
            for (i = 0; i < NX; i++) s += W.A[k][i][j] * lamn[i];
            lam[j] = s;
        }
        memcpy(lamn, lam, sizeof(lam));
    }
    build_newton_matrix(&pb, &W);
    for (k = 0; k < NH; k++) /* active bound: multiplier larger than its slack */
        W.upin[k] = (Lm[k][0] > T[k][0]) || (Lm[k][1] > T[k][1]);
    if (riccati_factor(&W) != ST_OK) return ST_RICCATI;
    /* d u0 / d x0 = K_0 */
    for (j = 0; j < NX; j++) gx0[j] = gbar * W.K[0][j];
    /* adjoint w: LQ solution with linear term -gbar on u_0 (zero elsewhere) */
    memset(W.q, 0, sizeof(W.q)); memset(W.r, 0, sizeof(W.r)); memset(W.e, 0, sizeof(W.e));
    W.r[0] = -gbar;
    for (j = 0; j < NX; j++) W.ddx[0][j] = 0.0;
    riccati_solve(&W);
    for (i = 0; i < nth; i++) gth[i] = 0.0;
    for (k = 0; k <= NH; k++) {
        if (k < NH) gth[2] -= 2.0 * pb.wu * U[k] * W.ddu[k];
        if (k == 0) continue;
        if (pb.cost == 0) {
            gth[0] -= 2.0 * pb.wd * (X[k][ID] - pb.dbar) * W.ddx[k][ID];
            gth[1] -= 2.0 * pb.wphi * (X[k][IPHI] - pb.phibar) * W.ddx[k][IPHI];
            gth[3] += 2.0 * pb.wd * W.ddx[k][ID];
        } else {
            gth[0] += 2.0 * W.ddx[k][ID];
            gth[1] += 2.0 * W.ddx[k][IPHI];
        }
    }
    for (j = 0; j < NX; j++) if (!isfinite(gx0[j])) return ST_NAN;
    for (i = 0; i < nth; i++) if (!isfinite(gth[i])) return ST_NAN;
    return ST_OK;
}

/* ------------------------------------------------------------------ batch entry points */
#define NKP_ NKP
int mpcil_nx(void) { return NX; }
int mpcil_nh(void) { return NH; }
int mpcil_nis(void) { return NIS; }
int mpcil_nkp(void) { return NKP_; }

int mpcil_sqp_layout(size_t *out, int n) {
#define OF(f) offsetof(mpcil_sqp_options, f)
    const size_t v[] = {sizeof(mpcil_sqp_options), OF(tol), OF(qp_tol), OF(max_iter),
                        OF(qp_max_iter), OF(u_max), OF(half_width), OF(rho1), OF(rho2), OF(cost),
                        OF(n_theta), OF(sigma_cap), OF(x_max)};
#undef OF
    int count = (int)(sizeof(v) / sizeof(v[0])), i;
    for (i = 0; i < count && i < n; i++) out[i] = v[i];
    return count < n ? count : n;
}

void mpcil_solve(int nb, const mpcil_sqp_options *opts, const double *x0, const double *th,
                 const double *kp, const int *init, double *X, double *U, double *S, double *T,
                 double *Lm, int *status, int *iters, int *qpiters) {
    int b, nth = opts->n_theta;
    for (b = 0; b < nb; b++)
        status[b] = solve_one(opts, x0 + b * NX, th + b * nth, kp + b * NKP_,
                              X + b * (NH + 1) * NX, U + b * NH, S + b * (NH + 1),
                              T + b * (NH + 1) * NIS, Lm + b * (NH + 1) * NIS, init[b],
                              iters + b, qpiters + b);
}

void mpcil_vjp(int nb, const mpcil_sqp_options *opts, const double *x0, const double *th,
               const double *kp, const double *X, const double *U, const double *T,
               const double *Lm, const double *gu, double *gx0, double *gth, int *status) {
    int b, nth = opts->n_theta;
    for (b = 0; b < nb; b++)
        status[b] = vjp_one(opts, x0 + b * NX, th + b * nth, kp + b * NKP_,
                            X + b * (NH + 1) * NX, U + b * NH, T + b * (NH + 1) * NIS,
                            Lm + b * (NH + 1) * NIS, gu[b], gx0 + b * NX, gth + b * nth, nth);
}
