/* DICOM series into the volume store: what the upload route and the
 * C-STORE receiver share.
 *
 * A series becomes an ordinary stored volume: NIfTI-1 float32 (.nii.gz)
 * with the series' affine and intensities and nothing else (vt_volume_write
 * writes no name, date or identifier), so workers read it like any upload.
 * The DICOM files themselves are only ever in a private directory under
 * DIR/tmp/ (mode 0700) while the series is read, and removed after; a
 * crash leaves them to srv_files_clean_tmp() at the next start.
 */
#ifndef SRV_DICOMSTORE_H
#define SRV_DICOMSTORE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "files.h"
#include "jobstore.h"
#include "volume.h"

/* Makes a fresh private directory DIR/tmp/dicom-XXXXXX into out. */
enum srv_status srv_dicom_tempdir(const char *data_dir, char *out, size_t cap,
                                  struct srv_error *err);

/* Removes the files of dir, then dir (one level: what the extractor and
 * the receiver write).  Missing is fine. */
void srv_dicom_rmdir(const char *dir);

/* Limits of an archive's extraction. */
struct srv_dicom_limits {
    int64_t max_bytes; /* total of the extracted files */
    int max_entries;   /* regular files */
};

/* Extracts the regular files of the zip (zip) or tar (optionally gzip, bzip2
 * or xz compressed) archive at path into dir as 000000.dcm, 000001.dcm ...
 * in archive order: member names are never used (no path traversal, and
 * names often carry the patient's).  SRV_EINVAL with a client-safe message
 * for a damaged or foreign archive or one over the limits; SRV_EIO, with
 * the reason, when the disk fails (SRV_EIO and *no_space for a full disk). */
enum srv_status srv_dicom_extract(const char *path, bool zip, const char *dir,
                                  const struct srv_dicom_limits *lim, bool *no_space,
                                  struct srv_error *err);

/* Writes vol as a new volume of tenant: a temporary .nii.gz, committed to
 * DIR/volumes/ID.nii.gz, recorded in the store.  rec brings the
 * caller's external_id and labels (both "" for none) and receives the
 * record (a fresh id; bytes and sha256 of the stored file).  SRV_EIO (with
 * *no_space for a full disk), SRV_EDB, SRV_ECONFLICT (external_id taken). */
enum srv_status srv_dicom_store(struct srv_files *files, struct srv_jobstore *store,
                                const struct vt_volume *vol, int64_t tenant,
                                struct srv_volume_rec *rec, bool *no_space,
                                struct srv_error *err);

#endif
