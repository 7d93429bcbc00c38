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

#endif
