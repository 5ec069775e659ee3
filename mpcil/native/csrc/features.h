/* The feature vector chi of the NN-MPC policy over a batch (mpcil.features_c).
 *
 * The layout of mpcil_features is mirrored by mpcil.features_c.FeatureSpec (ctypes.Structure);
 * the library reports sizeof and the offsets through mpcil_features_layout so that Python
 * checks them on load.
 */
#ifndef MPCIL_FEATURES_H
#define MPCIL_FEATURES_H

#include <stddef.h>

#define MPCIL_FEATURES_MAX_OFFSETS 16
#define MPCIL_FEATURES_MAX_KNOTS 255 /* torch's sum below is the one for rows of < 256 values */

typedef struct {
  int nx;                  /* columns of a state row; sigma, d, phi are columns 2, 3, 4 */
  int n_offsets;           /* look-ahead offsets; chi has 2 + n_offsets columns */
  int n_knots;             /* curvature knots */
  const double *offsets;   /* (n_offsets) m */
  const double *knots;     /* (n_knots) m */
  const double *jumps;     /* (n_knots) 1/m^2 */
  const double *inv_scale; /* (2 + n_offsets) factors of chi's columns */
} mpcil_features;

/* chi (batch, 2 + n_offsets) of states s (batch, nx), both row-major; terms holds n_knots
 * doubles. Returns 0, or -1 for a bad spec. */
int mpcil_features_eval(const mpcil_features *spec, int batch, const double *s, double *chi,
                        double *terms);

/* The vector-Jacobian product of mpcil_features_eval, as torch's autograd computes it: for the
 * cotangents g_chi (batch, 2 + n_offsets), g_s (batch, 3) receives d/d(sigma, d, phi) of
 * sum(g_chi * chi(s)). terms holds n_knots + n_offsets doubles. Returns 0, or -1. */
int mpcil_features_vjp(const mpcil_features *spec, int batch, const double *s, const double *g_chi,
                       double *g_s, double *terms);

/* sizeof(mpcil_features) and the offsets of its fields, in declaration order (8 values). */
void mpcil_features_layout(size_t *out);

#endif
