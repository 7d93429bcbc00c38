/* The image metric (DESIGN.md section 3; paper Eqs. 6-9).
 *
 * Metric tensors are symmetric 3x3, stored as 6 components in the order
 * xx xy xz yy yz zz (the Medit order m11 m12 m22 m13 m23 m33 is the writers'
 * business).  The background metric is a field on the voxel grid, 6 floats
 * per voxel (24 bytes), sampled by component-wise trilinear interpolation:
 * a convex combination of SPD tensors is SPD, so samples stay SPD and a
 * query is O(1).
 *
 * Normalisation: lambda'_i = clamp(|lambda_i| * s / telm^2, 1/hmax^2,
 * 1/hmin^2) with s = VT_METRIC_SCALE, then lambda'_i >= max_j lambda'_j /
 * stretch^2.  Intensities are normalised to [0,1] and the Hessian is in
 * physical units (1/mm^2), so a step edge of one voxel h has |lambda| ~ 1/h^2
 * and a target size ~ telm * h / sqrt(s): telm is in voxels.
 */
#ifndef VT_METRIC_H
#define VT_METRIC_H

#include <stdbool.h>
#include <stddef.h>
#include <string.h>

#include "status.h"
#include "volume.h"

#define VT_METRIC_SCALE 25.0

struct vt_metric_params {
    double telm;    /* target edge length in the metric, > 0 */
    double hmin_mm; /* smallest target size, > 0 */
    double hmax_mm; /* largest target size, >= hmin_mm */
    double stretch; /* largest anisotropy ratio, >= 1; 1 = isotropic */
};

/* Background metric on the grid of vol. */
struct vt_metric_field {
    const struct vt_volume *vol; /* borrowed; outlives the field */
    float *m;                    /* 6 per voxel, same indexing as vol->data */
    /* Integrated lengths (edgelength.h) may step this many cells at once
     * where the metric is smooth along the edge; 0 or 1: every cell.  An
     * image field keeps 1, so a band one voxel thin is never stepped over. */
    int walk_cells;
};

/* Metric tensor from a Hessian (both xx xy xz yy yz zz) per the rules above.
 * The result is SPD for any finite h. */
void vt_metric_from_hessian(const double h[6], const struct vt_metric_params *mp,
                            double m[6]);

/* Computes the Hessian of vol's normalised intensity (quadratic fit over
 * `rings` = 1 or 2 rings) and the metric at every voxel, with `nthreads`
 * threads (result independent of nthreads).  VT_EINVAL, VT_ENOMEM. */
enum vt_status vt_metric_field_create(struct vt_metric_field **out,
                                      const struct vt_volume *vol, int rings,
                                      const struct vt_metric_params *mp, int nthreads);

void vt_metric_field_destroy(struct vt_metric_field *f);

/* The metric complexity of the field: the sum over the voxels of
 * sqrt(det M) times the voxel volume (the integral a unit mesh's size
 * follows from).  One pass over the field. */
double vt_metric_field_complexity(const struct vt_metric_field *f);

/* Metric at image-frame point p (mm), trilinear, clamped to the box.  O(1). */
void vt_metric_field_sample(const struct vt_metric_field *f, const double p[3],
                            double m[6]);

/* The band [1/sqrt2, sqrt2] of metric lengths that the statistics count
 * ("in band"; the shape phase keeps it, optimise.h). */
#define VT_BAND_LO 0.70710678118654752
#define VT_BAND_HI 1.41421356237309505
static inline bool vt_metric_in_band(double len)
{
    return len >= VT_BAND_LO && len <= VT_BAND_HI;
}

/* e^T M e.  Inline: every quality, length and move evaluates it. */
static inline double vt_metric_dot(const double m[6], const double e[3])
{
    return m[0] * e[0] * e[0] + m[3] * e[1] * e[1] + m[5] * e[2] * e[2] +
           2.0 * (m[1] * e[0] * e[1] + m[2] * e[0] * e[2] + m[4] * e[1] * e[2]);
}

/* Metric length of segment ab from the endpoint metrics alone: the closed
 * form for a geometric variation, (la - lb) / ln(la / lb), la == lb -> la. */
double vt_metric_length_endpoints(const double ma[6], const double mb[6],
                                  const double a[3], const double b[3]);
/* The same from the two point lengths la = sqrt(e^T Ma e) and lb, without
 * cancellation; 0 when either is 0. */
double vt_metric_length_geometric(double la, double lb);

/* Metric length of segment ab integrated against the background field
 * (paper Eq. 8): the closed form on sub-segments of about one voxel, the
 * metric sampled from the field at each sub-segment end.  When t_half is not
 * NULL it receives the parameter t in [0,1] where the length is halved. */
double vt_metric_length_field(const struct vt_metric_field *f, const double a[3],
                              const double b[3], double *t_half);

/* Metric quality of tet (p0..p3) in metric m:
 * 12 (3 V_M)^(2/3) / sum of the six squared metric edge lengths, with
 * V_M = V sqrt(det m).  1 for a regular tet, -> 0 when flat, <= 0 when
 * inverted (signed volume). */
double vt_metric_tet_quality(const double p[4][3], const double m[6]);

/* The same with the four points apart, as a mesh holds them. */
double vt_metric_tet_quality_pts(const double *p0, const double *p1, const double *p2,
                                 const double *p3, const double m[6]);

/* Two doubles side by side (a GCC and Clang vector extension).  Each lane
 * does exactly the scalar operations, so code written with it gives the
 * same bits as the scalar code it stands for. */
typedef double vt_v2d __attribute__((vector_size(16)));

/* Mean of four metrics (component-wise); SPD when the inputs are.  Two
 * components at a time: 0.25 * (m0 + m1 + m2 + m3) in each lane. */
static inline void vt_metric_mean4(const double *m0, const double *m1, const double *m2,
                                   const double *m3, double out[6])
{
    const vt_v2d quarter = {0.25, 0.25};
    for (int q = 0; q < 6; q += 2) {
        vt_v2d a, b, c, d;
        memcpy(&a, m0 + q, sizeof a);
        memcpy(&b, m1 + q, sizeof b);
        memcpy(&c, m2 + q, sizeof c);
        memcpy(&d, m3 + q, sizeof d);
        vt_v2d r = quarter * (a + b + c + d);
        memcpy(out + q, &r, sizeof r);
    }
}

/* Non-conformity of a tet (paper Eq. 9): M_K is the metric in which the tet
 * is regular with unit edges (a 6x6 linear solve), ms the target metric;
 * eps = || ms^-1 M_K + M_K^-1 ms - 2 I ||_F.  0 is perfect.  Returns
 * INFINITY for a degenerate tet. */
double vt_metric_nonconformity(const double p[4][3], const double ms[6]);

/* Determinant and inverse of a symmetric 3x3 (6 components); inverse returns
 * false when singular. */
double vt_sym3_det(const double a[6]);
bool vt_sym3_inverse(const double a[6], double inv[6]);

#endif
