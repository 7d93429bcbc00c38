/* The Hessian spectrum of a volume: what the size of any job on it follows
 * from, without the voxels (ADAPTATION-NOTES.md, "The target: a unit mesh").
 *
 * The metric of a voxel depends on the job's parameters (telm, hmin, hmax,
 * stretch) only through the three eigenvalue magnitudes of the Hessian
 * there (metric.h): lambda'_i = clamp(|lambda_i| 25 / telm^2, 1/hmax^2,
 * 1/hmin^2), raised to max_j lambda'_j / stretch^2.  So the metric
 * complexity C = integral of sqrt(det M) over the volume, which a unit mesh
 * turns into its vertex and tet counts (Loseille & Alauzet's continuous
 * mesh), is a sum over the joint distribution of the sorted magnitudes.
 * That distribution is kept as a histogram: each magnitude is binned on a
 * log scale, four bins an octave, and a cell (one bin per sorted
 * magnitude) holds its voxel count and the sum of each magnitude, so that
 * a cell is evaluated at its own mean.  A job's C then costs one pass over
 * the cells (a few thousand to a few hundred thousand), not over the
 * voxels, and the histogram is computed once per volume and Hessian fit.
 *
 * Error: a bin spans a factor 2^(1/4) and the integrand is a product of
 * square roots of clamped magnitudes, smooth in each piece, so evaluating
 * a cell at its mean is off by well under 1% of C (measured against the
 * field integral, vt_metric_field_complexity: tests/core/spectrum_test.c
 * holds it to VT_SPECTRUM_REL_ERROR).  Magnitudes under the floor, 10^-3
 * / (largest box extent)^2, are counted as zero: exact for any job whose
 * lower clamp 1/hmax^2 lies above floor 25 / telm^2, that is every job
 * with hmax <= extent and telm >= 0.16 voxels.
 *
 * The isotropic metric asks for sizes the mesh does not take where a band
 * of small size is thinner than that size: an edge crossing it gains only
 * the band's thickness over its size in length, and is not split.  The
 * complexity counts the band in full, so its prediction for the
 * isotropic trunk phantom ran from the count (TELM 6.6) to 4 times it
 * (TELM 14.3).  So the spectrum also keeps the sizes an isotropic mesh
 * resolves: with g = sqrt(largest magnitude) and ell = 5 g / telm the
 * wanted length density, an edge of length L at x meets a metric length
 * of L times the mean of ell over the box of side L around x, and the
 * size resolved at x is the L at which that reaches 1: the L solving
 * L mean_L(g)(x) = tau, tau = telm / 5.  Where g is smooth that is
 * 1 / ell exactly; a band thinner than its size no longer counts.  The
 * means are taken over boxes of sides four an octave from the smallest
 * spacing to the extent (the size interpolated linearly in phi_L =
 * L mean_L(g) between them, and from 0 under the smallest), and for each
 * tau of a grid two an octave over telm 0.2 to 1000 the resolved sizes
 * are kept as a histogram, 64 bins an octave (vt_spectrum_resolved
 * applies the clamps, sums, and interpolates in log tau).  Against the
 * definition summed over every box (tests/core/spectrum_test.c), the
 * table is within 4.3% on the test phantoms; it costs about twice the
 * histogram's time (1.8 s against 0.6 s for the 352x352x70 trunk on 2
 * threads), so it is made only when asked for (an isotropic job, and
 * every stored volume).
 */
#ifndef VT_SPECTRUM_H
#define VT_SPECTRUM_H

#include <stdbool.h>
#include <stdint.h>

#include "metric.h"
#include "status.h"
#include "volume.h"

/* The stated bound of |C(histogram) - C(field)| / C(field). */
#define VT_SPECTRUM_REL_ERROR 0.01
/* The stated bound of the resolved complexity from the table against its
 * definition (vt_spectrum_resolved; 4.3% at most measured). */
#define VT_SPECTRUM_SIZES_REL_ERROR 0.05

struct vt_spectrum_cell {
    uint32_t key;   /* bins of the sorted magnitudes: b0 << 16 | b1 << 8 | b2 */
    uint32_t zero;  /* 0 (keeps the file free of padding) */
    uint64_t count; /* voxels */
    double sum[3];  /* sum of each sorted magnitude (largest first), 1/mm^2 */
};

struct vt_spectrum {
    int rings;            /* of the Hessian fit */
    int nx, ny, nz;       /* the volume's grid */
    double spacing_mm[3]; /* and spacing, so the job's automatic sizes follow */
    double floor;         /* magnitudes at most this are counted as 0 */
    int64_t ncells;
    struct vt_spectrum_cell *cells; /* sorted by key */
    /* Resolved isotropic sizes: for tau_j = VT_SPECTRUM_TAU0 2^(j / 2),
     * j < VT_SPECTRUM_NTAU, res[j * nres + b] voxels resolve a size in bin
     * b: octave b / 64 over res0 (a power of two), the 64th b % 64 of it
     * (linear within the octave); bin nres - 1 holds the voxels resolving
     * none (g zero around them, or sizes past 16 extents).  nres 0, res
     * NULL: not computed. */
    int nres;
    double res0;
    uint64_t *res;
};

#define VT_SPECTRUM_TAU0 0.04
#define VT_SPECTRUM_NTAU 26

/* Computes the histogram of vol's Hessian (vt_hessian_grid_rows of the
 * normalised intensity, `rings` 1 or 2) on nthreads threads, and with
 * `sizes` the resolved isotropic sizes too (what an isotropic job's count
 * follows from: about twice the time of the histogram, and 13 bytes a
 * voxel while it runs).  VT_EINVAL, VT_ENOMEM. */
enum vt_status vt_spectrum_create(struct vt_spectrum **out, const struct vt_volume *vol,
                                  int rings, int nthreads, bool sizes);

void vt_spectrum_destroy(struct vt_spectrum *s);

/* C = integral of sqrt(det M) over the voxels (one voxel volume each) for
 * the metric parameters mp; a unit mesh has C / (sqrt(2) / 12) tets. */
double vt_spectrum_complexity(const struct vt_spectrum *s,
                              const struct vt_metric_params *mp);

/* The complexity of the isotropic metric at the sizes a mesh resolves
 * (above): the sum over the voxels of clamp(1 / L*, 1 / hmax, 1 / hmin)^3
 * times the voxel volume, for mp->telm (tau log-interpolated between the
 * grid's), mp->hmin_mm and mp->hmax_mm.  Equal to the complexity of the
 * isotropic metric where g is smooth on the scale of the sizes; smaller
 * where thin bands of small size are not resolved.  Sizes are taken at
 * their bin's centre: within 0.8% each.  0 for a spectrum made without
 * them. */
double vt_spectrum_resolved(const struct vt_spectrum *s,
                            const struct vt_metric_params *mp);

/* A volume header with the histogram's grid and spacing and no data, for
 * the parameter rules that need only the box (vt_params_resolve). */
void vt_spectrum_grid(const struct vt_spectrum *s, struct vt_volume *hdr);

/* Writes / reads the histogram as a small binary file (native byte order,
 * with a magic and a version: a cache next to the volume, rebuilt when it
 * does not read).  Writing goes to a fresh temporary name beside path,
 * then renames.
 * VT_EIO, VT_EFORMAT (with the reason in err), VT_ENOMEM. */
enum vt_status vt_spectrum_write(const struct vt_spectrum *s, const char *path,
                                 struct vt_error *err);
enum vt_status vt_spectrum_read(struct vt_spectrum **out, const char *path,
                                struct vt_error *err);

#endif
