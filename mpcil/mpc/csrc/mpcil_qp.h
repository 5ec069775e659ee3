/* mpcil qp kernel: the interface shared with Python (mpcil/mpc/qp_kernel.py mirrors these
   structs as ctypes.Structure; mpcil_qp_layout() exports their sizes and offsets so that the
   loader can refuse a library whose layout differs). */
#ifndef MPCIL_QP_H
#define MPCIL_QP_H

#include <stddef.h>
#include <stdint.h>

/* Problem sizes, solver options and the linearisation tables of one MPC problem: fixed per
   backend, built once in Python. */
typedef struct {
  int32_t horizon;    /* N */
  int32_t nx;         /* states */
  int32_t n_channels; /* output channels per step (4: delta, 5: delta_rate) */
  int32_t max_iter;   /* interior-point iteration budget */
  int32_t n_theta;    /* cost parameters per sample */
  int32_t need_grad;  /* 1: run the unit-seed adjoint after the solve */
  int32_t n_grid;     /* rows of the linearisation table */
  int32_t n_knots;    /* knots of the piecewise-linear curvature */
  int32_t delta_col;  /* column of delta in x (delta_rate action), else -1 */
  int32_t n_groups;   /* cost row groups (channels + u) */
  int32_t cost;       /* 0: "weights", 1: "setpoint" */
  int32_t reserved;   /* padding, keep 0 */
  double rho1, rho2;  /* lane penalty, L1 and quadratic */
  double tol, tol_gap;
  double eta;         /* smallest step fraction */
  double lam_slack0;  /* initial multiplier of s >= 0, in units of rho1 */
  double s_min, ds;   /* the table's grid: first sigma and step */
  double v_x, step;   /* speed, and sigma advance per step (v_x dt) */
  double gain;        /* steady-state steer gain (delta reference = gain * kappa) */
  const int32_t *chan;      /* (n_channels) state index of each output channel */
  const double *tab_vals;   /* (n_grid, nx^2 + 2 nx) rows [A | B | e] */
  const double *tab_slopes; /* (n_grid, nx^2 + 2 nx) their slopes per grid step */
  const double *knots;      /* (n_knots) curvature knots sigma_j */
  const double *kappa;      /* (n_knots) curvature at the knots */
  const double *kslope;     /* (n_knots + 1) curvature slope of each segment */
  const double *bound;      /* (nv) box bound of each output row */
} mpcil_qp_config;

/* Per-call inputs and outputs, one row per sample (C-contiguous). */
typedef struct {
  const double *x0;    /* (B, nx) */
  const double *theta; /* (B, n_theta) */
  double *u;           /* (B, N) */
  double *s;           /* (B, N) lane slacks */
  double *t;           /* (B, m) constraint slacks */
  double *lam;         /* (B, m) multipliers */
  int32_t *iters;      /* (B) */
  int32_t *status;     /* (B) 0 converged, 1 iteration budget, 2 failed */
  double *jac_x0;      /* (B, nx) d u0 / d x0 (need_grad) */
  double *jac_theta;   /* (B, n_theta) d u0 / d theta (need_grad) */
  int32_t *grad_ok;    /* (B) the adjoint is finite (need_grad) */
} mpcil_qp_io;

/* SIMD lanes (samples per block) this library was built with. */
int mpcil_qp_lanes(void);

/* sizeof and offsetof of both structs, field by field in declaration order: out[0] =
   sizeof(mpcil_qp_config), out[1..n_config] its offsets, then sizeof(mpcil_qp_io) and its
   offsets. Returns the number of entries written (at most n). */
int mpcil_qp_layout(size_t *out, int n);

/* Solve samples [b0, b1) (blocks of mpcil_qp_lanes() samples). */
void mpcil_qp_solve_blocks(int b0, int b1, const mpcil_qp_config *cfg, const mpcil_qp_io *io);

#endif
