/* The NN-MPC policy's features chi (paper sec. 4.5) over a batch, rounded as torch rounds them
 * (mpcil.features_c; the torch definition is mpcil.features.features):
 *
 *   chi = (d, phi, kappa(sigma + o_1), ..., kappa(sigma + o_n)) * inv_scale,
 *   kappa(x) = sum_j relu(x - knot_j) * jump_j.
 *
 * The element-wise operations are single IEEE operations in torch's order. The sum over the
 * knots is the one of torch's CPU sum over a contiguous last dimension of doubles
 * (aten/src/ATen/native/cpu/SumKernel.cpp, vectorized_inner_sum): the row read as vectors of
 * 4 values summed lane by lane into 4 interleaved accumulators (ilp), those added, then the
 * tail values added to zero one by one, then the 4 lanes in order. That is a property of
 * torch's kernel, not a promise: mpcil.features_c checks it against torch before it is used.
 * Build with -ffp-contract=off and without -ffast-math (no contraction, no reassociation).
 */
#include "features.h"

#define LANES 4
#define ILP 4

static double relu(double v) { return v > 0.0 ? v : (v != v ? v : 0.0); }

/* torch's sum of x[0..n) for n < 256 (one level of its cascade). */
static double torch_row_sum(const double *x, int n) {
  double acc[ILP][LANES] = {{0.0}};
  double total = 0.0;
  const int n_vec = n / LANES, n_ilp = n_vec / ILP;
  int i, k, l;
  for (i = 0; i < n_ilp; ++i)
    for (k = 0; k < ILP; ++k)
      for (l = 0; l < LANES; ++l) acc[k][l] += x[(i * ILP + k) * LANES + l];
  for (i = n_ilp * ILP; i < n_vec; ++i)
    for (l = 0; l < LANES; ++l) acc[0][l] += x[i * LANES + l];
  for (k = 1; k < ILP; ++k)
    for (l = 0; l < LANES; ++l) acc[0][l] += acc[k][l];
  for (i = n_vec * LANES; i < n; ++i) total += x[i];
  for (l = 0; l < LANES; ++l) total += acc[0][l];
  return total;
}

/* Are the sizes within features.h's limits (and the batch not negative)? */
static inline int valid(const mpcil_features *spec, int batch) {
  return spec->nx >= 5 && spec->n_offsets >= 0 && spec->n_offsets <= MPCIL_FEATURES_MAX_OFFSETS &&
         spec->n_knots >= 0 && spec->n_knots <= MPCIL_FEATURES_MAX_KNOTS && batch >= 0;
}

/* The curvature's terms at offset o of a state's sigma, one per knot j, into terms, from the
 * ramp r_j = relu(sigma + o - knot_j): forward (eval) r_j * jump_j; backward (vjp, given the
 * cotangent g_o of the offset's kappa) as mpcil_features_vjp says. Inlined with a constant
 * `backward`, each caller keeps its own single loop (as fast as the loops written out). */
static inline void knot_terms(const mpcil_features *spec, const double *row, int o, int backward,
                              double g_o, double *terms) {
  const double sigma = row[2] + spec->offsets[o];
  int j;
  for (j = 0; j < spec->n_knots; ++j) {
    const double r = relu(sigma - spec->knots[j]);
    terms[j] = backward ? (r <= 0.0 ? 0.0 : g_o * spec->jumps[j]) : r * spec->jumps[j];
  }
}

int mpcil_features_eval(const mpcil_features *spec, int batch, const double *s, double *chi,
                        double *terms) {
  const int n_chi = 2 + spec->n_offsets;
  int b, o;
  if (!valid(spec, batch)) return -1;
  for (b = 0; b < batch; ++b) {
    const double *row = s + (size_t)b * spec->nx;
    double *out = chi + (size_t)b * n_chi;
    out[0] = row[3] * spec->inv_scale[0];
    out[1] = row[4] * spec->inv_scale[1];
    for (o = 0; o < spec->n_offsets; ++o) {
      knot_terms(spec, row, o, 0, 0.0, terms);
      out[2 + o] = torch_row_sum(terms, spec->n_knots) * spec->inv_scale[2 + o];
    }
  }
  return 0;
}

/* Autograd's backward of mpcil_features_eval's operations, in its order: the cotangent of chi
 * times inv_scale (the normalisation), d and phi as they are; for the curvature, each term's
 * cotangent g_o * jump_j where relu(sigma + o - knot_j) > 0 (threshold_backward keeps it
 * unless the relu's output is <= 0) and zero elsewhere, summed over the knots (the broadcast
 * of sigma, torch's sum) and then over the offsets (the broadcast of sigma over them, torch's
 * sum again). */
int mpcil_features_vjp(const mpcil_features *spec, int batch, const double *s, const double *g_chi,
                       double *g_s, double *terms) {
  const int n_chi = 2 + spec->n_offsets;
  double *g_kappa = terms + spec->n_knots;
  int b, o;
  if (!valid(spec, batch)) return -1;
  for (b = 0; b < batch; ++b) {
    const double *row = s + (size_t)b * spec->nx;
    const double *g = g_chi + (size_t)b * n_chi;
    double *out = g_s + (size_t)b * 3;
    for (o = 0; o < spec->n_offsets; ++o) {
      const double g_o = g[2 + o] * spec->inv_scale[2 + o];
      knot_terms(spec, row, o, 1, g_o, terms);
      g_kappa[o] = torch_row_sum(terms, spec->n_knots);
    }
    out[0] = torch_row_sum(g_kappa, spec->n_offsets);
    out[1] = g[0] * spec->inv_scale[0];
    out[2] = g[1] * spec->inv_scale[1];
  }
  return 0;
}

void mpcil_features_layout(size_t *out) {
  out[0] = sizeof(mpcil_features);
  out[1] = offsetof(mpcil_features, nx);
  out[2] = offsetof(mpcil_features, n_offsets);
  out[3] = offsetof(mpcil_features, n_knots);
  out[4] = offsetof(mpcil_features, offsets);
  out[5] = offsetof(mpcil_features, knots);
  out[6] = offsetof(mpcil_features, jumps);
  out[7] = offsetof(mpcil_features, inv_scale);
}
