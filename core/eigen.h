/* Eigen-decomposition of symmetric 3x3 matrices (DESIGN.md section 3; paper
 * Eq. 6, H = R D R^T).
 *
 * Matrices are given as 6 components in the metric order xx xy xz yy yz zz.
 * Both solvers return the eigenvalues in ascending order, w[0] <= w[1] <=
 * w[2], and the eigenvectors as the columns of r, row-major:
 * r[3*i + j] is component i of eigenvector j.  The columns are orthonormal
 * and form a right-handed frame (det r = +1), even when eigenvalues repeat
 * (any orthonormal basis of a repeated eigenspace is then returned).
 *
 * vt_sym3_eigen is cyclic Jacobi: the reference, simple and robust.
 * vt_sym3_eigen_fast is a closed form for the per-voxel hot loop of the
 * metric: it computes the eigenvalue that is best separated from the other
 * two (always one of the extremes, separated from the middle one by at least
 * sqrt(3)/2 of the spread) from the trigonometric solution of the depressed
 * cubic, its eigenvector from a cross product of two rows of A - lambda I,
 * and the remaining pair exactly from the 2x2 restriction of A to the
 * orthogonal plane.  No step divides by a gap between close eigenvalues, so
 * repeated and nearly repeated eigenvalues need no fallback.  Both have a
 * backward error of a few ulps of ||A||; both scale the input by a power of
 * two first so that tiny (1e-300) and huge (1e300) matrices neither
 * underflow nor overflow.
 */
#ifndef VT_EIGEN_H
#define VT_EIGEN_H

/* Cyclic Jacobi.  a: xx xy xz yy yz zz; w: ascending eigenvalues; r: unit
 * eigenvectors as columns (see above).  a must be finite. */
void vt_sym3_eigen(const double a[6], double w[3], double r[9]);

/* Closed form, same contract as vt_sym3_eigen; several times faster. */
void vt_sym3_eigen_fast(const double a[6], double w[3], double r[9]);

/* Spectral decomposition for functions of a matrix, without eigenvectors
 * of the pair: A = w[0] v v^T + w[1] P1 + w[2] P2 with w[0] the eigenvalue
 * separated from the other two (see above), v its unit eigenvector,
 * w[1] >= w[2], and dp = P1 - P2 (0 when w[1] == w[2]).  f(A) is then
 *     f(w0) v v^T + (f(w1) + f(w2))/2 (I - v v^T) + (f(w1) - f(w2))/2 dp,
 * which stays accurate as w[1] -> w[2] for any Lipschitz f (dp is computed
 * with an error ~ eps ||A|| / (w1 - w2), multiplied by f(w1) - f(w2)).
 * Cheaper than vt_sym3_eigen_fast (three square roots and four divisions,
 * no sorting); this is what the metric uses per voxel. */
struct vt_sym3_spectrum {
    double w[3];  /* w[0] isolated; w[1] >= w[2] */
    double v[3];  /* unit eigenvector of w[0] */
    double dp[6]; /* P1 - P2, xx xy xz yy yz zz */
};

void vt_sym3_spectrum(const double a[6], struct vt_sym3_spectrum *s);

/* The same for n matrices (6 components each), bitwise identical to n
 * single calls but faster: independent matrices are interleaved. */
void vt_sym3_spectrum_n(int n, const double *a, struct vt_sym3_spectrum *s);

/* out = g[0] v v^T + g[1] P1 + g[2] P2 (symmetric, 6 components). */
void vt_sym3_spectrum_apply(const struct vt_sym3_spectrum *s, const double g[3],
                            double out[6]);

#endif
