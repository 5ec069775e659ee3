/* mpcil CasADi backend solver: the interface shared with Python (mpcil/mpc/codegen.py mirrors
   mpcil_sqp_options as a ctypes.Structure; mpcil_sqp_layout() exports its size and offsets so
   that the loader can refuse a library whose layout differs). */
#ifndef MPCIL_SQP_H
#define MPCIL_SQP_H

#include <stddef.h>
#include <stdint.h>

#define MPCIL_SQP_MAX_NX 8 /* capacity of x_max (the library's NX is at most this) */

/* Scalar options of one MPC problem (fixed per backend). */
typedef struct {
  double tol;         /* SQP: defects and reduced gradient (or step) at convergence */
  double qp_tol;      /* interior point residuals and mu */
  int32_t max_iter;   /* SQP iterations */
  int32_t qp_max_iter;/* interior-point iterations per QP */
  double u_max;       /* |u| bound */
  double half_width;  /* lane half width w / 2 */
  double rho1, rho2;  /* lane penalty, L1 and quadratic */
  int32_t cost;       /* 0: "weights", 1: "setpoint" */
  int32_t n_theta;    /* cost parameters per sample */
  double sigma_cap;   /* cap of the interior point's Sigma in the adjoint */
  double x_max[MPCIL_SQP_MAX_NX]; /* state boxes (inf: none), first NX entries used */
} mpcil_sqp_options;

/* out[0] = sizeof(mpcil_sqp_options), out[1..] the offsets of its fields in declaration
   order. Returns the number of entries written (at most n). */
int mpcil_sqp_layout(size_t *out, int n);

/* Sizes the library was generated for. */
int mpcil_nx(void);
int mpcil_nh(void);
int mpcil_nis(void);
int mpcil_nkp(void);

/* Solve nb samples (arrays batch-first, C-contiguous; see mpcil/mpc/casadi_backend.py). */
void mpcil_solve(int nb, const mpcil_sqp_options *opts, const double *x0, const double *th,
                 const double *kp, const int *init, double *X, double *U, double *S, double *T,
                 double *Lm, int *status, int *iters, int *qpiters);

/* Implicit-function-theorem VJP of u0 for nb solved samples. */
void mpcil_vjp(int nb, const mpcil_sqp_options *opts, const double *x0, const double *th,
               const double *kp, const double *X, const double *U, const double *T,
               const double *Lm, const double *gu, double *gx0, double *gth, int *status);

#endif
