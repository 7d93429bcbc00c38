/* Hessian recovery by quadratic fitting, QF (DESIGN.md section 2; paper
 * Eqs. 2-5).
 *
 * At a sample point v, F(x) ~ sum_l a_l s_l(x) with the ten monomials
 * {1, x, y, z, x^2, xy, xz, y^2, yz, z^2} in coordinates relative to v,
 * fitted by least squares; H = [[2a_xx, a_xy, a_xz], [a_xy, 2a_yy, a_yz],
 * [a_xz, a_yz, 2a_zz]], stored xx xy xz yy yz zz, in units of F per mm^2.
 * The fit reproduces every quadratic field exactly.
 *
 * Grid version.  The neighbourhood of voxel v with `rings` r is the block of
 * (2r+1)^3 voxels centred on v, v itself included (DESIGN.md lists the
 * neighbours only; with v the sample set is a full tensor-product block,
 * which makes the weights separable, and v's own value is the most relevant
 * sample there is).  Near the border the block is cut to its in-grid part;
 * when that leaves only two samples along an axis (1 ring, first or last
 * voxel of the axis), too few for the x^2 term, the block is shifted inward
 * to the three samples nearest the border on that axis.  An axis with fewer
 * than three voxels has no second derivative along it (H_aa = 0) and, with a
 * single voxel, no mixed derivative across it either: the fit then drops the
 * monomials the samples cannot determine.
 *
 * The block is always a tensor product of one window per axis, so with the
 * discrete orthogonal polynomials p0 = 1, p1, p2 of each axis window the
 * products p_a(x) p_b(y) p_c(z), a+b+c <= 2, are an orthogonal basis of the
 * quadratics on the block, and each coefficient of the fit is one separable
 * filter: with per-axis kernels S = p0/|p0|^2, D = p1/|p1|^2 and
 * L = 2 p2/|p2|^2,
 *     H_xx = L_x S_y S_z F,  H_xy = D_x D_y S_z F,  H_xz = D_x S_y D_z F,
 *     H_yy = S_x L_y S_z F,  H_yz = S_x D_y D_z F,  H_zz = S_x S_y L_z F.
 * Interior and border voxels use the same code; only the per-axis windows
 * and kernels (precomputed per index) differ.  The cost is 15 (2r+1)
 * multiply-adds per voxel, computed in three passes (x, y, z) on a ring of
 * 2r+1 slabs, so the scratch is O(nx ny), not O(voxels).
 *
 * Unstructured version: the same fit over any point set, by Givens QR.
 */
#ifndef VT_HESSIAN_H
#define VT_HESSIAN_H

#include <stddef.h>

#include "status.h"
#include "volume.h"

/* Per-axis windows and kernels for one grid and ring count; read-only once
 * made, so threads may share it. */
struct vt_hessian_plan;

/* Plan for an nx*ny*nz grid with the given spacing (mm) and rings (1 or 2).
 * VT_EINVAL for non-positive sizes or spacing or other rings; VT_ENOMEM. */
enum vt_status vt_hessian_plan_create(struct vt_hessian_plan **out, int nx, int ny,
                                      int nz, const double spacing_mm[3], int rings);

void vt_hessian_plan_destroy(struct vt_hessian_plan *plan);

/* Bytes of scratch one vt_hessian_grid_rows call allocates. */
size_t vt_hessian_scratch_bytes(const struct vt_hessian_plan *plan);

/* Receives the Hessian of row (j, k): h[c][i] is component c (xx xy xz yy yz
 * zz) at voxel (i, j, k), i = 0..nx-1.  The arrays are valid only during the
 * call. */
typedef void (*vt_hessian_row_fn)(void *ctx, int j, int k, const double *const h[6]);

/* Hessian of F = (data - offset) * scale (data indexed as a vt_volume's) at
 * every voxel of slabs k0 <= k < k1, delivered row by row in increasing
 * (k, j) order.  The values do not depend on k0, k1, so slab ranges can be
 * processed by different threads with bitwise identical results.
 * Allocates vt_hessian_scratch_bytes(plan) for the call.  VT_EINVAL when
 * 0 <= k0 <= k1 <= nz fails; VT_ENOMEM. */
enum vt_status vt_hessian_grid_rows(const struct vt_hessian_plan *plan, const float *data,
                                    double offset, double scale, int k0, int k1,
                                    vt_hessian_row_fn fn, void *ctx);

/* The same Hessian at one voxel, summed directly over its block (O((2r+1)^3),
 * no scratch).  Agrees with vt_hessian_grid_rows up to summation order. */
void vt_hessian_grid_voxel(const struct vt_hessian_plan *plan, const float *data,
                           double offset, double scale, int i, int j, int k, double h[6]);

/* Hessian of vol's normalised intensity (vt_volume_norm, computed in double)
 * at every voxel: h receives 6 doubles per voxel, voxel order as vol->data.
 * VT_EINVAL, VT_ENOMEM. */
enum vt_status vt_hessian_volume(const struct vt_volume *vol, int rings, double *h);

/* Quadratic fit at centre c over n points pts (3 per point, mm) with values
 * vals; writes H (xx xy xz yy yz zz) on success.  Coordinates are taken
 * relative to c and scaled by the largest offset, then the n x 10 system is
 * reduced by Givens rotations (no normal equations, no allocation).
 * VT_EINVAL when n < 10, an input is not finite, or the points do not
 * determine a quadratic (a diagonal entry of R below 1e-10 of the largest,
 * e.g. all points on a plane or a quadric through c). */
enum vt_status vt_hessian_fit_points(const double c[3], const double *pts,
                                     const double *vals, int n, double h[6]);

#endif
