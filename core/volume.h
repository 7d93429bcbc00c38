/* Volumes: the image grid that drives everything.
 *
 * A vt_volume is a 3D scalar image on a regular grid, read from NIfTI-1/2
 * (.nii, .nii.gz) or made by a phantom.  Intensities are stored as float in
 * original units (scl_slope/scl_inter applied); vmin/vmax give their range,
 * and the normalised intensity used by the metric is (v - vmin)/(vmax - vmin).
 *
 * Frames (DESIGN.md section 1): the mesh lives in the image frame, voxel
 * centre (i,j,k) at x = i*dx, y = j*dy, z = k*dz (mm), so the domain is the
 * box [0,(nx-1)dx] x [0,(ny-1)dy] x [0,(nz-1)dz].  `affine` maps voxel
 * indices (i,j,k,1) to scanner coordinates (sform when set, else qform,
 * else the spacing alone); writers apply it on output.
 *
 * Voxel (i,j,k) is data[i + nx*(j + ny*k)].
 */
#ifndef VT_VOLUME_H
#define VT_VOLUME_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "status.h"

struct vt_volume {
    int nx, ny, nz;
    double spacing_mm[3];
    double affine[3][4]; /* voxel index -> scanner mm (rows x, y, z) */
    float *data;         /* nx*ny*nz intensities, original units */
    float vmin, vmax;    /* range of data */
    int datatype;        /* NIfTI datatype code of the source (0 for phantoms) */
    int nifti_version;   /* 1 or 2 (0 for phantoms) */
};

/* Options of vt_volume_read.  Zero-initialised means defaults. */
struct vt_volume_read_opts {
    int t_index;        /* volume to take from a 4D file; -1: refuse 4D (default 0
                           only applies when allow_4d is set) */
    bool allow_4d;      /* take volume t_index of a 4D file instead of refusing */
    int64_t max_voxels; /* refuse larger volumes with VT_ETOOLARGE; 0: no limit */
};

/* Allocates a volume of nx*ny*nz zero voxels with the given spacing and the
 * affine diag(spacing).  Returns VT_EINVAL for non-positive sizes or
 * spacing, VT_ENOMEM. */
enum vt_status vt_volume_create(struct vt_volume **out, int nx, int ny, int nz,
                                const double spacing_mm[3]);

/* Frees the volume; NULL is accepted. */
void vt_volume_destroy(struct vt_volume *vol);

/* Reads a NIfTI-1 or NIfTI-2 file (.nii or .nii.gz).  The header is
 * validated field by field before anything is trusted; every malformed file
 * gives VT_EFORMAT / VT_EUNSUPPORTED / VT_ETOOLARGE with a precise message in
 * err.  NaN/Inf voxels are refused (VT_EFORMAT naming the first bad voxel).
 * opts may be NULL. */
enum vt_status vt_volume_read(struct vt_volume **out, const char *path,
                              const struct vt_volume_read_opts *opts,
                              struct vt_error *err);

/* Writes vol as NIfTI-1 float32 (.nii or .nii.gz by the extension), with its
 * affine as sform and qform. */
enum vt_status vt_volume_write(const struct vt_volume *vol, const char *path,
                               struct vt_error *err);

/* Recomputes vmin/vmax from data. */
void vt_volume_update_range(struct vt_volume *vol);

/* Normalised intensity in [0,1] (0 when the volume is constant). */
static inline float vt_volume_norm(const struct vt_volume *vol, float v)
{
    float r = vol->vmax - vol->vmin;
    return r > 0 ? (v - vol->vmin) / r : 0.0f;
}

/* Extent of the domain box in mm: hi[d] = (n_d - 1) * spacing[d]; lo = 0. */
void vt_volume_box(const struct vt_volume *vol, double hi[3]);

/* Trilinear intensity (original units) at image-frame point p (mm), clamped
 * to the box.  O(1). */
float vt_volume_sample(const struct vt_volume *vol, const double p[3]);

/* Scanner coordinates of image-frame point p (mm): affine applied to p/spacing. */
void vt_volume_to_scanner(const struct vt_volume *vol, const double p[3], double out[3]);

#endif
