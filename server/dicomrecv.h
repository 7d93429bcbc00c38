/* The DICOM C-STORE receiver of voxtetd: AE configuration, series
 * assembly, volumes and jobs.  The network side is dicomscp.h.
 *
 * AE configuration (--dicom-ae-config FILE), JSON:
 *
 *   {"param_sets": {"NAME": {"params": {...job params...},
 *                            "outputs": ["vtu", ...]}},
 *    "calling_aes": {"SCANNER1": {"token": "vtk_...", "param_set": "NAME"},
 *                    "PACS": {"token": "vtk_..."}}}
 *
 * Only the calling AE titles listed are accepted; each stores its series as
 * volumes of its token's tenant and, when it names a parameter set, queues
 * a job with those parameters and outputs for each (validated at start
 * like a POST /v1/jobs body; a bad file stops the daemon with the reason).
 *
 * Assembly: images are spooled per (calling AE, SeriesInstanceUID) in a
 * private directory under DIR/tmp (already stripped of everything but
 * geometry and intensity); a series with no new image for
 * --dicom-idle-seconds is read (vt_dicom_read), stored as a NIfTI volume
 * and its spool removed, whether it was read or refused (the reason is
 * logged, with no header value in it).  At most 64 series are assembled at
 * once; images of more are refused (out of resources).
 */
#ifndef SRV_DICOMRECV_H
#define SRV_DICOMRECV_H

#include "config.h"
#include "error.h"
#include "files.h"
#include "jobstore.h"
#include "log.h"
#include "workers.h"

struct srv_dicom_recv_deps {
    const struct srv_config *cfg;
    struct srv_jobstore *store;
    struct srv_files *files;
    struct srv_workers *workers; /* may be NULL: jobs stay queued */
    struct srv_log *log;
};

struct srv_dicom_recv;

/* Reads the AE configuration, binds cfg->dicom_listen and starts.
 * SRV_EUSAGE for a bad configuration (message says what), SRV_EIO. */
enum srv_status srv_dicom_recv_start(struct srv_dicom_recv **out,
                                     const struct srv_dicom_recv_deps *d,
                                     struct srv_error *err);

/* Stops listening, assembles the series still pending, frees.  NULL ok. */
void srv_dicom_recv_stop(struct srv_dicom_recv *r);

#endif
