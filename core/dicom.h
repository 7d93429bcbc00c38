/* DICOM series: a directory of DICOM files read into one vt_volume.
 *
 * The second volume format beside NIfTI (volume.h): the rest of the pipeline
 * sees the same struct vt_volume, so a series meshes exactly like its correct
 * NIfTI conversion.  The implementation is dicom_dcmtk.cc (C++, DCMTK); this
 * header is plain C and is the whole interface.
 *
 * Reading: every regular file of the directory (recursively) is tried; files
 * that are not DICOM, or DICOM without an image (DICOMDIR, reports), are
 * skipped and counted.  Images are grouped by SeriesInstanceUID; one series
 * is taken (the only one, or the one named in opts).  Its slices (files, or
 * the frames of an enhanced multi-frame image) are sorted by their position
 * along the slice normal, d = ImagePositionPatient . (row x column cosines),
 * and checked: one orientation, one size and pixel spacing, positions on a
 * line along the normal (else: tilted gantry), no two at the same d
 * (duplicates), steps equal within 1% of the median step (else: a gap).
 * Each refusal names the slices (0-based positions in the sorted order and
 * their InstanceNumber).  Voxel values are the stored values (signed or
 * unsigned, BitsStored 1..16 in 8- or 16-bit words, or 32-bit) times
 * RescaleSlope plus RescaleIntercept.  Compressed transfer syntaxes are
 * decoded by DCMTK's codecs (JPEG baseline/extended/lossless, JPEG-LS, RLE,
 * deflate); JPEG 2000 is refused with its name (Debian's DCMTK has no codec).
 *
 * Geometry: voxel (i,j,k) is column i, row j of slice k;
 * P = IPP_0 + i*dc*X + j*dr*Y + k*S in the DICOM patient frame (LPS), with X,
 * Y the row and column direction cosines, (dr, dc) the PixelSpacing and S
 * the mean step between sorted slices.  The affine is that map with x and y
 * negated (LPS -> RAS, the NIfTI scanner frame), spacing (dc, dr, |S|); both
 * rounded to float (NIfTI-1 precision) so that a series and its NIfTI
 * conversion are the same volume.
 *
 * Privacy: only the attributes listed in vt_dicom_attributes() are ever
 * read; nothing of the patient, study or institution reaches a volume, an
 * info struct or a message.
 *
 * Threads: calls may run concurrently; DCMTK's codecs are registered and its
 * logger silenced once per process (DCMTK's own global state, not ours).
 */
#ifndef VT_DICOM_H
#define VT_DICOM_H

#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#include "status.h"
#include "volume.h"

/* One series found in a directory. */
struct vt_dicom_series {
    char uid[65];         /* SeriesInstanceUID */
    char modality[17];    /* Modality ("MR", "CT", ...; "" when absent) */
    char description[65]; /* SeriesDescription ("" when absent) */
    int nslices;          /* images (files or frames) of the series */
    int dims[3];          /* Columns, Rows, nslices */
};

/* Options of vt_dicom_read.  Zero-initialised means defaults. */
struct vt_dicom_opts {
    const char *series_uid; /* the series to take; NULL: the only one */
    int64_t max_voxels;     /* refuse larger series with VT_ETOOLARGE; 0: no limit */
    int max_files;          /* refuse directories with more files; 0: 100000 */
};

/* What a read found.  vt_dicom_info_cleanup frees the list. */
struct vt_dicom_info {
    struct vt_dicom_series series; /* the series read (on success) */
    struct vt_dicom_series *list;  /* every series found, by UID */
    int nlist;
    int nfiles;   /* regular files looked at */
    int nskipped; /* of them not DICOM or without an image */
};

/* Reads one series of the DICOM files under dir into *out (see above).
 * info (may be NULL) receives the series read and the list of all series;
 * it is filled on failure too, as far as the scan got.  Returns VT_EIO
 * (unreadable directory), VT_EFORMAT (no image, inconsistent or malformed
 * series: err says which slices), VT_EUNSUPPORTED (RGB, JPEG 2000, a
 * multi-frame image without per-frame positions, ...), VT_EAMBIGUOUS
 * (several series and no opts->series_uid: info->list has them), VT_EPARAM
 * (opts->series_uid not found), VT_ETOOLARGE, VT_ENOMEM.  opts may be NULL. */
enum vt_status vt_dicom_read(struct vt_volume **out, const char *dir,
                             const struct vt_dicom_opts *opts, struct vt_dicom_info *info,
                             struct vt_error *err);

/* Frees info->list; NULL is accepted. */
void vt_dicom_info_cleanup(struct vt_dicom_info *info);

/* The attributes read, as "(gggg,eeee) Keyword" lines, NULL-terminated. */
const char *const *vt_dicom_attributes(void);

#ifdef __cplusplus
}

class DcmDataset;

/* C++ callers (the C-STORE receiver) also get: a new dataset holding only
 * the attributes vt_dicom_attributes() lists, copied from ds (inside the
 * functional group sequences too), so that a received image can be spooled
 * without any patient data.  NULL when out of memory. */
DcmDataset *vt_dicom_strip_dataset(DcmDataset *ds);
#endif

#endif
