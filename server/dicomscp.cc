/* The C-STORE receiver's network side on DCMTK; see dicomscp.h.
 *
 * DCMTK's listener binds every interface and has no bind address, so the
 * socket is ours (bound to the configured address) and each accepted
 * connection is handed to DCMTK the way inetd would: through its global
 * dcmExternalSocketHandle, which DUL reads while the association request
 * is received.  That global is DCMTK's; ext_mutex serialises its use, so a
 * client holds it at most for the ACSE timeout while its A-ASSOCIATE-RQ
 * arrives.  The association then runs on a DcmThreadSCP in the
 * connection's own thread.
 *
 * Logging: DCMTK's logger is silenced by the series reader's init (core);
 * this file reports through hooks->log only, never a header value.
 */
#include "dcmtk/config/osconfig.h"

#include "dcmtk/dcmdata/dctk.h"
#include "dcmtk/dcmnet/diutil.h"
#include "dcmtk/dcmnet/dul.h"
#include "dcmtk/dcmnet/scpthrd.h"
#include "dcmtk/oflog/oflog.h"

#include <arpa/inet.h>
#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <netinet/in.h>
#include <new>
#include <poll.h>
#include <string>
#include <sys/socket.h>
#include <thread>
#include <unistd.h>

extern "C" {
#include "error.h"
}
#include "dicom.h"
#include "dicomscp.h"

namespace
{

std::mutex ext_mutex; /* guards DCMTK's dcmExternalSocketHandle */

const char *const STORAGE[] = {UID_MRImageStorage,
                               UID_EnhancedMRImageStorage,
                               UID_LegacyConvertedEnhancedMRImageStorage,
                               UID_CTImageStorage,
                               UID_EnhancedCTImageStorage,
                               UID_LegacyConvertedEnhancedCTImageStorage};
const char *const SYNTAXES[] = {UID_LittleEndianExplicitTransferSyntax,
                                UID_BigEndianExplicitTransferSyntax,
                                UID_LittleEndianImplicitTransferSyntax,
                                UID_DeflatedExplicitVRLittleEndianTransferSyntax,
                                UID_JPEGProcess14SV1TransferSyntax,
                                UID_JPEGProcess14TransferSyntax,
                                UID_JPEGProcess1TransferSyntax,
                                UID_JPEGProcess2_4TransferSyntax,
                                UID_JPEGLSLosslessTransferSyntax,
                                UID_JPEGLSLossyTransferSyntax,
                                UID_RLELosslessTransferSyntax};

const Uint16 STATUS_OUT_OF_RESOURCES = 0xA700;
const Uint16 STATUS_DATASET_MISMATCH = 0xA900;
const Uint16 STATUS_CANNOT_UNDERSTAND = 0xC000;

} // namespace

struct srv_dicom_scp {
    int lfd = -1;
    int port = 0;
    std::string aet;
    int max_assoc = 1;
    int timeout_s = 60;
    srv_dicom_scp_hooks hooks{};
    std::thread acceptor;
    std::atomic<bool> stop{false};
    std::mutex m;
    std::condition_variable cv;
    int active = 0;
};

namespace
{

void log_line(srv_dicom_scp *s, bool error, const char *event, const std::string &msg)
{
    if (s->hooks.log)
        s->hooks.log(s->hooks.ctx, error, event, msg.c_str());
}

class store_scp : public DcmThreadSCP
{
  public:
    explicit store_scp(srv_dicom_scp *s) : s_(s)
    {
    }

  protected:
    OFBool checkCalledAETitleAccepted(const OFString &called) override
    {
        return called == s_->aet.c_str();
    }

    OFBool checkCallingAETitleAccepted(const OFString &calling) override
    {
        bool ok = s_->hooks.ae_allowed(s_->hooks.ctx, calling.c_str());
        if (!ok)
            log_line(s_, false, "dicom_association_rejected",
                     std::string("calling AE title not allowed: ") + calling.c_str());
        return ok;
    }

    OFCondition handleIncomingCommand(T_DIMSE_Message *msg,
                                      const DcmPresentationContextInfo &info) override
    {
        if (msg->CommandField == DIMSE_C_STORE_RQ)
            return store(msg->msg.CStoreRQ, info.presentationContextID);
        return DcmThreadSCP::handleIncomingCommand(msg, info);
    }

  private:
    OFCondition store(T_DIMSE_C_StoreRQ &req, T_ASC_PresentationContextID pres)
    {
        DcmDataset *ds = nullptr;
        OFCondition c = receiveSTORERequest(req, pres, ds);
        if (c.bad()) {
            delete ds;
            return c;
        }
        Uint16 status = save(ds);
        delete ds;
        return sendSTOREResponse(pres, req, status);
    }

    /* Decodes, strips and spools one image; the C-STORE status. */
    Uint16 save(DcmDataset *ds)
    {
        OFString uid;
        if (!ds || ds->findAndGetOFString(DCM_SeriesInstanceUID, uid).bad() ||
            uid.empty())
            return STATUS_DATASET_MISMATCH;
        if (ds->chooseRepresentation(EXS_LittleEndianExplicit, nullptr).bad() ||
            !ds->canWriteXfer(EXS_LittleEndianExplicit))
            return STATUS_CANNOT_UNDERSTAND;
        std::string aet = getPeerAETitle().c_str();
        char path[1400];
        if (!s_->hooks.image_path(s_->hooks.ctx, aet.c_str(), uid.c_str(), path,
                                  sizeof path))
            return STATUS_OUT_OF_RESOURCES;
        DcmDataset *kept = vt_dicom_strip_dataset(ds);
        bool ok = kept && kept->saveFile(path, EXS_LittleEndianExplicit).good();
        delete kept;
        if (!ok)
            unlink(path);
        s_->hooks.image_done(s_->hooks.ctx, aet.c_str(), uid.c_str(), path, ok);
        return ok ? STATUS_Success : STATUS_OUT_OF_RESOURCES;
    }

    srv_dicom_scp *s_;
};

void configure(store_scp &scp, const srv_dicom_scp *s)
{
    scp.setAETitle(s->aet.c_str());
    scp.setACSETimeout((Uint32)s->timeout_s);
    scp.setDIMSETimeout((Uint32)s->timeout_s);
    scp.setDIMSEBlockingMode(DIMSE_NONBLOCKING);
    scp.setHostLookupEnabled(OFFalse);
    OFList<OFString> xfers;
    for (const char *x : SYNTAXES)
        xfers.push_back(x);
    OFList<OFString> echo;
    echo.push_back(UID_LittleEndianExplicitTransferSyntax);
    echo.push_back(UID_LittleEndianImplicitTransferSyntax);
    echo.push_back(UID_BigEndianExplicitTransferSyntax);
    scp.addPresentationContext(UID_VerificationSOPClass, echo);
    for (const char *sop : STORAGE)
        scp.addPresentationContext(sop, xfers);
}

/* One connection: receive its association request, run it. */
void run_connection(srv_dicom_scp *s, int fd)
{
    T_ASC_Network *net = nullptr;
    T_ASC_Association *assoc = nullptr;
    OFCondition c;
    {
        std::lock_guard<std::mutex> g(ext_mutex);
        dcmExternalSocketHandle.set(fd);
        c = ASC_initializeNetwork(NET_ACCEPTOR, 0, s->timeout_s, &net);
        if (c.good())
            c = ASC_receiveAssociation(net, &assoc, ASC_DEFAULTMAXPDU, nullptr, nullptr,
                                       OFFalse, DUL_BLOCK, s->timeout_s);
        else
            close(fd);
        dcmExternalSocketHandle.set(-1);
    }
    if (c.good()) {
        try {
            store_scp scp(s);
            configure(scp, s);
            scp.run(assoc); /* takes the association */
            assoc = nullptr;
        } catch (const std::bad_alloc &) {
            log_line(s, true, "dicom_association_failed", "out of memory");
        }
    } else {
        log_line(s, false, "dicom_association_failed", c.text());
    }
    if (assoc) {
        ASC_dropAssociation(assoc);
        ASC_destroyAssociation(&assoc);
    }
    if (net)
        ASC_dropNetwork(&net);
    std::lock_guard<std::mutex> g(s->m);
    s->active--;
    s->cv.notify_all();
}

void accept_loop(srv_dicom_scp *s)
{
    while (!s->stop.load()) {
        struct pollfd p = {s->lfd, POLLIN, 0};
        if (poll(&p, 1, 250) <= 0)
            continue;
        int fd = accept(s->lfd, nullptr, nullptr);
        if (fd < 0)
            continue;
        {
            std::lock_guard<std::mutex> g(s->m);
            if (s->active >= s->max_assoc) {
                close(fd);
                log_line(s, false, "dicom_association_refused",
                         "too many associations at once (" +
                             std::to_string(s->max_assoc) + ")");
                continue;
            }
            s->active++;
        }
        try {
            std::thread(run_connection, s, fd).detach();
        } catch (...) {
            close(fd);
            std::lock_guard<std::mutex> g(s->m);
            s->active--;
        }
    }
}

} // namespace

extern "C" enum srv_status srv_dicom_scp_start(struct srv_dicom_scp **out,
                                               const struct srv_dicom_scp_opts *o,
                                               const struct srv_dicom_scp_hooks *hooks,
                                               struct srv_error *err)
{
    srv_dicom_scp *s = new (std::nothrow) srv_dicom_scp();
    if (!s)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    s->aet = o->aet;
    s->max_assoc = o->max_assoc;
    s->timeout_s = o->timeout_s;
    s->hooks = *hooks;
    dcmDisableGethostbyaddr.set(OFTrue);
    /* DCMTK's own log would go to stderr outside our JSON lines, and at
     * debug level it dumps datasets: off */
    OFLog::configure(OFLogger::OFF_LOG_LEVEL);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)o->port);
    int one = 1;
    socklen_t len = sizeof a;
    if (inet_pton(AF_INET, o->host, &a.sin_addr) != 1) {
        delete s;
        return srv_error_set(err, SRV_EUSAGE,
                             "--dicom-listen: '%s' is not a numeric IPv4 "
                             "address",
                             o->host);
    }
    s->lfd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (s->lfd < 0 ||
        setsockopt(s->lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0 ||
        bind(s->lfd, (struct sockaddr *)&a, sizeof a) != 0 || listen(s->lfd, 16) != 0 ||
        getsockname(s->lfd, (struct sockaddr *)&a, &len) != 0) {
        int e = errno;
        if (s->lfd >= 0)
            close(s->lfd);
        delete s;
        return srv_error_set(err, SRV_EIO, "cannot listen for DICOM on %s:%d: %s",
                             o->host, o->port, strerror(e));
    }
    s->port = ntohs(a.sin_port);
    try {
        s->acceptor = std::thread(accept_loop, s);
    } catch (...) {
        close(s->lfd);
        delete s;
        return srv_error_set(err, SRV_ENOMEM, "cannot start the DICOM listener thread");
    }
    *out = s;
    return SRV_OK;
}

extern "C" int srv_dicom_scp_port(const struct srv_dicom_scp *s)
{
    return s->port;
}

extern "C" void srv_dicom_scp_stop(struct srv_dicom_scp *s)
{
    if (!s)
        return;
    s->stop.store(true);
    s->acceptor.join();
    close(s->lfd);
    std::unique_lock<std::mutex> g(s->m);
    s->cv.wait(g, [s] { return s->active == 0; });
    g.unlock();
    delete s;
}
