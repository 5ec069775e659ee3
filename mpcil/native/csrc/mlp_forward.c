/* Forward pass of a dense ReLU network over a batch, rounded as torch rounds it (mpcil.mlp_c).
 *
 * Each output of a layer is the fused multiply-add chain over the inputs in index order, from
 * zero, then plus the bias: y_j = (((0 + x_0 w_j0) + x_1 w_j1) + ...) + b_j with one rounding
 * per step (fma). That is how MKL's dgemm evaluates torch's F.linear (addmm) for the batch
 * sizes it is used with here; mpcil.mlp_c checks it against torch for every batch size before
 * using it. The weights are transposed into the work buffer so that the loop over a layer's
 * outputs is the inner, vectorisable one; each output keeps its own chain in order over k.
 * Build with -ffp-contract=off (no other contraction than the explicit fma).
 */
#include "mlp_forward.h"

#include <math.h>

static double relu(double v) { return v > 0.0 ? v : (v != v ? v : 0.0); }

int mpcil_mlp_forward(const mpcil_mlp *net, int batch, const double *x, double *y, double *work) {
  int l, j, k, b, widest = 0;
  size_t n_weights = 0;
  double *wt, *h0, *h1;
  if (net->n_layers < 1 || net->n_layers > MPCIL_MLP_MAX_LAYERS || batch < 0) return -1;
  for (l = 0; l <= net->n_layers; ++l) {
    if (net->sizes[l] < 1) return -1;
    if (net->sizes[l] > widest) widest = net->sizes[l];
    if (l < net->n_layers) n_weights += (size_t)net->sizes[l] * (size_t)net->sizes[l + 1];
  }
  /* work: the transposed weights (k, j) of every layer, then two activation rows */
  wt = work;
  h0 = work + n_weights;
  h1 = h0 + widest;
  {
    double *dst = wt;
    for (l = 0; l < net->n_layers; ++l) {
      const int n_in = net->sizes[l], n_out = net->sizes[l + 1];
      for (k = 0; k < n_in; ++k)
        for (j = 0; j < n_out; ++j) dst[(size_t)k * n_out + j] = net->weight[l][(size_t)j * n_in + k];
      dst += (size_t)n_in * n_out;
    }
  }
  for (b = 0; b < batch; ++b) {
    const double *in = x + (size_t)b * net->sizes[0];
    const double *w = wt;
    double *out = h0;
    for (l = 0; l < net->n_layers; ++l) {
      const int n_in = net->sizes[l], n_out = net->sizes[l + 1], last = l + 1 == net->n_layers;
      const double *bias = net->bias[l];
      for (j = 0; j < n_out; ++j) out[j] = 0.0;
      for (k = 0; k < n_in; ++k) { /* output j: the fma chain over k in order */
        const double xk = in[k];
        const double *wk = w + (size_t)k * n_out;
        for (j = 0; j < n_out; ++j) out[j] = fma(xk, wk[j], out[j]);
      }
      for (j = 0; j < n_out; ++j) {
        const double v = out[j] + bias[j];
        out[j] = last ? v * net->out_scale[j] : relu(v);
      }
      w += (size_t)n_in * n_out;
      in = out;
      out = out == h0 ? h1 : h0;
    }
    for (j = 0; j < net->sizes[net->n_layers]; ++j)
      y[(size_t)b * net->sizes[net->n_layers] + j] = in[j];
  }
  return 0;
}

void mpcil_mlp_layout(size_t *out) {
  out[0] = sizeof(mpcil_mlp);
  out[1] = offsetof(mpcil_mlp, n_layers);
  out[2] = offsetof(mpcil_mlp, sizes);
  out[3] = offsetof(mpcil_mlp, weight);
  out[4] = offsetof(mpcil_mlp, bias);
  out[5] = offsetof(mpcil_mlp, out_scale);
}
