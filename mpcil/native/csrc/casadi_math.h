/* fmax and fmin as the C library computes them, inline (mpcil.casadi_c.inline_math).
 *
 * CasADi's generated helpers casadi_fmax and casadi_fmin call fmax and fmin from libm through
 * the PLT. With glibc on x86-64 these are its results for every pair of doubles: maxsd / minsd, which
 * return the second argument when the two compare equal (so fmax(0.0, -0.0) is -0.0) or when
 * the first is a NaN, and the first argument when only the second is a NaN. Checked against the
 * library on signed zeros, infinities, NaNs, subnormals and random pairs in
 * tests/test_casadi_inline.py.
 */
#ifndef MPCIL_CASADI_MATH_H
#define MPCIL_CASADI_MATH_H

#include <math.h> /* defines __GLIBC__ with glibc */

#if defined(__GLIBC__) && defined(__x86_64__)
static inline double mpcil_fmax(double x, double y) { return (x > y || y != y) ? x : y; }

static inline double mpcil_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
#else /* elsewhere the library's own (musl and aarch64 order -0.0 below 0.0) */
static inline double mpcil_fmax(double x, double y) { return fmax(x, y); }

static inline double mpcil_fmin(double x, double y) { return fmin(x, y); }
#endif

#endif
