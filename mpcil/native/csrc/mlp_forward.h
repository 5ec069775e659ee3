/* Forward pass of a dense ReLU network over a batch (mpcil.mlp_c).
 *
 * The layout of mpcil_mlp is mirrored by mpcil.mlp_c.MLPSpec (ctypes.Structure); the library
 * reports sizeof and the offsets through mpcil_mlp_layout so that Python checks them on load.
 */
#ifndef MPCIL_MLP_FORWARD_H
#define MPCIL_MLP_FORWARD_H

#include <stddef.h>

#define MPCIL_MLP_MAX_LAYERS 8

typedef struct {
  int n_layers;                                /* dense layers; ReLU between them */
  int sizes[MPCIL_MLP_MAX_LAYERS + 1];         /* sizes[0] inputs ... sizes[n_layers] outputs */
  const double *weight[MPCIL_MLP_MAX_LAYERS];  /* (sizes[l+1], sizes[l]), row-major (torch) */
  const double *bias[MPCIL_MLP_MAX_LAYERS];    /* (sizes[l+1]) */
  const double *out_scale;                     /* (sizes[n_layers]) factors of the outputs */
} mpcil_mlp;

/* y (batch, sizes[n_layers]) = out_scale * net(x (batch, sizes[0])), both row-major; work holds
 * sum_l sizes[l] * sizes[l+1] + 2 * max(sizes) doubles. Returns 0, or -1 for a bad spec. */
int mpcil_mlp_forward(const mpcil_mlp *net, int batch, const double *x, double *y, double *work);

/* sizeof(mpcil_mlp) and the offsets of its fields, in declaration order (6 values). */
void mpcil_mlp_layout(size_t *out);

#endif
