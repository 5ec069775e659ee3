/* Batch driver of a function written lane-parallel by mpcil.casadi_simd.
 *
 * mpcil.casadi_simd writes, before this file, the width MPCIL_W, MPCIL_LANES_OF(c) (an
 * initialiser of MPCIL_W copies of c), the input and output sizes; after it the kernel
 * (MPCIL_KERNEL { ... }, the vector math prototypes it calls first): x holds every input's
 * values (MPCIL_IN_TOTAL vectors, lane l = sample l of the block),
 * y receives every output's. The driver has the signature of casadi_batch.c's
 * mpcil_batch_eval_rows (iw, w, tmp unused: the kernel's work variables are its locals): rows
 * b0 <= b < b1 of a row-major batch (input j of sample b at in[j] + b * in_stride[j], stride 0
 * broadcasts), in blocks of MPCIL_W rows; the lanes past the batch's end repeat the block's last
 * row and are not written back. With iterate > 1 output 0 feeds input 0 (n0 values) iterate
 * times. Returns 0, or -1 when the argument counts do not match the kernel's.
 */
#include <math.h>
#include <string.h>

typedef double mv __attribute__((vector_size(MPCIL_W * 8)));    /* MPCIL_W samples */
typedef long long mvi __attribute__((vector_size(MPCIL_W * 8))); /* lane masks, bits */

static const mv ZERO = MPCIL_LANES_OF(0.0);
static const mv TWO = MPCIL_LANES_OF(2.0);
static const mv MINUS_ONE = MPCIL_LANES_OF(-1.0);
static const mvi ONE_BITS = MPCIL_LANES_OF(0x3FF0000000000000LL); /* the bits of 1.0 */
static const mvi ABS_MASK = MPCIL_LANES_OF(0x7FFFFFFFFFFFFFFFLL);
#define MV_BOOL(m) ((mv)((m) & ONE_BITS)) /* a lane mask (-1 / 0) as 1.0 / +0.0 */

/* CasADi's sign: x < 0 ? -1 : x > 0 ? 1 : x (so +-0 and nan are kept) */
static inline mv mv_sign(mv x) {
  mvi neg = x < ZERO, pos = x > ZERO;
  return (mv)((neg & (mvi)MINUS_ONE) | (pos & ONE_BITS) | (~(neg | pos) & (mvi)x));
}

#define MPCIL_KERNEL static void mpcil_kernel(const mv *x, mv *y, int nact)
MPCIL_KERNEL;

int mpcil_batch_eval_rows(int b0, int b1, int iterate, int n0, const double **in,
                          const int *in_stride, double **out, const int *out_stride, int n_in,
                          int n_out, long long *iw, double *w, double *tmp) {
  mv x[MPCIL_IN_TOTAL], y[MPCIL_OUT_TOTAL];
  int b, j, e, l, k, off, nact, row;
  (void)iw;
  (void)w;
  (void)tmp;
  if (n_in != MPCIL_N_IN || n_out != MPCIL_N_OUT) return -1;
  if (iterate > 1 && (n0 != mpcil_in_size[0] || n0 != mpcil_out_size[0])) return -1;
  memset(x, 0, sizeof(x));
  memset(y, 0, sizeof(y));
  for (b = b0; b < b1; b += MPCIL_W) {
    nact = b1 - b < MPCIL_W ? b1 - b : MPCIL_W;
    for (j = 0, off = 0; j < n_in; off += mpcil_in_size[j++]) {
      for (l = 0; l < MPCIL_W; ++l) {
        const double *src;
        row = b + (l < nact ? l : nact - 1);
        src = in[j] + (long)row * in_stride[j];
        for (e = 0; e < mpcil_in_size[j]; ++e) x[off + e][l] = src[e];
      }
    }
    for (k = 0; k < (iterate > 1 ? iterate : 1); ++k) {
      mpcil_kernel(x, y, nact);
      if (k + 1 < iterate) memcpy(x, y, sizeof(mv) * n0); /* input 0 and output 0 come first */
    }
    for (j = 0, off = 0; j < n_out; off += mpcil_out_size[j++]) {
      for (l = 0; l < nact; ++l) {
        double *dst = out[j] + (long)(b + l) * out_stride[j];
        for (e = 0; e < mpcil_out_size[j]; ++e) dst[e] = y[off + e][l];
      }
    }
  }
  return 0;
}
