/* The DICOM network side of the C-STORE receiver (DCMTK's dcmnet), behind
 * a C interface; the implementation is dicomscp.cc.
 *
 * One thread accepts TCP connections on HOST:PORT (bound to that address
 * only, unlike DCMTK's own listener, which binds every interface); each
 * connection gets a thread that runs one association: the called AE title
 * must be ours and the calling one allowed by hooks->ae_allowed, else the
 * association is rejected (reason: calling / called AE title not
 * recognised).  At most max_assoc associations run at once (more
 * connections are closed at once); ACSE and DIMSE wait at most timeout_s.
 * Accepted: C-ECHO, and C-STORE of MR, enhanced MR, CT and enhanced CT
 * images in the uncompressed, deflated, JPEG, JPEG-LS and RLE syntaxes.
 * Each received image is decoded, reduced to the attributes the series
 * reader uses (vt_dicom_strip_dataset: no patient data) and written, little
 * endian explicit, to the path hooks->image_path gives; hooks->image_done
 * then hands it over.
 */
#ifndef SRV_DICOMSCP_H
#define SRV_DICOMSCP_H

#include <stdbool.h>
#include <stddef.h>

#include "error.h"

#ifdef __cplusplus
extern "C" {
#endif

struct srv_dicom_scp_hooks {
    void *ctx;
    /* Is this calling AE title allowed? (called from several threads) */
    bool (*ae_allowed)(void *ctx, const char *calling_aet);
    /* A fresh file path for the next image of the series (false: refuse
     * the image, e.g. the disk is full). */
    bool (*image_path)(void *ctx, const char *calling_aet, const char *series_uid,
                       char *path, size_t cap);
    /* The image at path is complete (ok) or was not written (!ok). */
    void (*image_done)(void *ctx, const char *calling_aet, const char *series_uid,
                       const char *path, bool ok);
    /* A line for the log: event name and a message without patient data. */
    void (*log)(void *ctx, bool error, const char *event, const char *msg);
};

struct srv_dicom_scp_opts {
    const char *host; /* numeric IPv4 */
    int port;         /* 0: any free port (see srv_dicom_scp_port) */
    const char *aet;  /* our AE title */
    int max_assoc;
    int timeout_s;
};

struct srv_dicom_scp;

/* Binds and starts listening.  SRV_EIO when the address cannot be bound
 * (message names it), SRV_ENOMEM. */
enum srv_status srv_dicom_scp_start(struct srv_dicom_scp **out,
                                    const struct srv_dicom_scp_opts *o,
                                    const struct srv_dicom_scp_hooks *hooks,
                                    struct srv_error *err);

/* The bound port. */
int srv_dicom_scp_port(const struct srv_dicom_scp *s);

/* Stops accepting, waits for the running associations (at most their
 * timeouts), frees.  NULL accepted. */
void srv_dicom_scp_stop(struct srv_dicom_scp *s);

#ifdef __cplusplus
}
#endif

#endif
