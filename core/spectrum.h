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
 */
#ifndef VT_SPECTRUM_H
#define VT_SPECTRUM_H

#include <stdint.h>

#include "metric.h"
#include "status.h"
#include "volume.h"

/* The stated bound of |C(histogram) - C(field)| / C(field). */
#define VT_SPECTRUM_REL_ERROR 0.01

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
};

/* Computes the histogram of vol's Hessian (vt_hessian_grid_rows of the
 * normalised intensity, `rings` 1 or 2) on nthreads threads.  VT_EINVAL,
 * VT_ENOMEM. */
enum vt_status vt_spectrum_create(struct vt_spectrum **out, const struct vt_volume *vol,
                                  int rings, int nthreads);

void vt_spectrum_destroy(struct vt_spectrum *s);

/* C = integral of sqrt(det M) over the voxels (one voxel volume each) for
 * the metric parameters mp; a unit mesh has C / (sqrt(2) / 12) tets. */
double vt_spectrum_complexity(const struct vt_spectrum *s,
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
