/* Batch driver for one CasADi-generated function (mpcil.casadi_c).
 *
 * Appended to the code CasADi generates for a Function named MPCIL_FN (-DMPCIL_FN=...), it
 * evaluates that function sample by sample over the rows b0 <= b < b1 of a batch stored row by
 * row: input j of sample b starts at in[j] + b * in_stride[j] (stride 0 broadcasts one value to
 * every sample), output j at out[j] + b * out_stride[j]. With iterate > 1 the function is applied iterate times per
 * sample, output 0 feeding input 0 (they must have the same size, n0 values): the substeps of
 * a plant step. The arithmetic is CasADi's own, in its order; the library is built with
 * -ffp-contract=off so that the results equal CasADi's virtual machine bit for bit.
 *
 * Threads that each own their work arrays (iw, w, tmp) evaluate disjoint row ranges of one batch
 * concurrently (the pointer and stride tables are only read); a sample's arithmetic does not
 * depend on the range it is evaluated in. Returns 0, -1 for too many arguments, or 1 + the row
 * whose evaluation failed.
 */
#include <string.h>

#define MPCIL_MAX_ARGS 64

int mpcil_batch_eval_rows(int b0, int b1, int iterate, int n0, const casadi_real **in,
                          const int *in_stride, casadi_real **out, const int *out_stride, int n_in,
                          int n_out, casadi_int *iw, casadi_real *w, casadi_real *tmp) {
  const casadi_real *arg[MPCIL_MAX_ARGS];
  casadi_real *res[MPCIL_MAX_ARGS];
  int b, j, k;
  if (n_in > MPCIL_MAX_ARGS || n_out > MPCIL_MAX_ARGS) return -1;
  for (j = 0; j < MPCIL_MAX_ARGS; ++j) {
    arg[j] = 0;
    res[j] = 0;
  }
  for (b = b0; b < b1; ++b) {
    for (j = 0; j < n_in; ++j) arg[j] = in[j] + (long)b * in_stride[j];
    for (j = 0; j < n_out; ++j) res[j] = out[j] + (long)b * out_stride[j];
    if (iterate <= 1) {
      if (MPCIL_FN(arg, res, iw, w, 0)) return b + 1;
      continue;
    }
    /* x <- f(x) iterate times: tmp holds the running state, the last pass writes out[0] */
    memcpy(tmp, arg[0], sizeof(casadi_real) * n0);
    arg[0] = tmp;
    for (k = 0; k < iterate; ++k) {
      casadi_real *dest = out[0] + (long)b * out_stride[0];
      res[0] = dest;
      if (MPCIL_FN(arg, res, iw, w, 0)) return b + 1;
      if (k + 1 < iterate) {
        memcpy(tmp, dest, sizeof(casadi_real) * n0);
      }
    }
  }
  return 0;
}
