/* The Hessian spectra of a stored volume (core/spectrum.h), cached next to
 * it as DIR/volumes/ID.spectrum1 and ID.spectrum2 (one per Hessian fit):
 * computed once at upload, read at job creation, where the estimate, the
 * size limits and the target_tets solve need nothing else, so creating a
 * job never reads the voxels.  A cache only: a missing or unreadable file
 * (a volume stored by an older version) is rebuilt from the volume once.
 */
#ifndef SRV_SPECTRA_H
#define SRV_SPECTRA_H

#include <stdbool.h>
#include <stdint.h>

#include "error.h"
#include "files.h"
#include "spectrum.h"
#include "volume.h"

/* Threads a spectrum is computed with: the online cores, at most 4. */
int srv_spectra_threads(void);

/* Computes both spectra of vol and writes them for volume id. */
enum srv_status srv_spectra_store(const struct srv_files *f, const char *id,
                                  const struct vt_volume *vol, struct srv_error *err);

/* The spectrum for `rings` of the stored volume id (gz: its file's
 * spelling): read from its file, or rebuilt from the volume (read with
 * max_voxels) and written when the file is missing or does not read. */
enum srv_status srv_spectra_load(const struct srv_files *f, const char *id, bool gz,
                                 int rings, int64_t max_voxels, struct vt_spectrum **out,
                                 struct srv_error *err);

#endif
