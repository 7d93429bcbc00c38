/* Status codes of the server layer (job store, files, workers, config).
 *
 * Same shape as core/status.h: one X-macro table of (code, message), 0 is
 * success, and boundary functions take an optional struct srv_error that
 * receives a specific message.  These messages are for logs and for the
 * operator; the API layer decides what a client sees (api/problem.c), so a
 * message here may name a file or an SQLite error but must never be copied
 * into a response body verbatim.
 */
#ifndef SRV_ERROR_H
#define SRV_ERROR_H

#define SRV_STATUS_TABLE(X)                                                              \
    X(SRV_OK, "ok")                                                                      \
    X(SRV_ENOMEM, "out of memory")                                                       \
    X(SRV_EINVAL, "invalid argument")                                                    \
    X(SRV_EIO, "input/output error")                                                     \
    X(SRV_EDB, "database error")                                                         \
    X(SRV_ENOTFOUND, "not found")                                                        \
    X(SRV_ECONFLICT, "conflict with the current state")                                  \
    X(SRV_EIDEMPOTENCY, "idempotency key reused with another request")                   \
    X(SRV_ESTALE, "lease lost: a newer attempt owns the job")                            \
    X(SRV_ELOCKED, "data directory is locked by another process")                        \
    X(SRV_EUSAGE, "usage error")                                                         \
    X(SRV_EQUOTA_QUEUED, "the token's queued jobs are at its limit")                     \
    X(SRV_EQUOTA_BYTES, "the token's stored bytes are at its limit")                     \
    X(SRV_ECANCELLED, "stopped before the end")

enum srv_status {
#define SRV_STATUS_ENUM(code, msg) code,
    SRV_STATUS_TABLE(SRV_STATUS_ENUM)
#undef SRV_STATUS_ENUM
        SRV_STATUS_COUNT
};

struct srv_error {
    enum srv_status code;
    char msg[512];
};

/* Generic message / C name of a status; never NULL. */
const char *srv_status_message(enum srv_status st);
const char *srv_status_name(enum srv_status st);

/* Records code and a printf-style message in err (NULL accepted); returns code. */
enum srv_status srv_error_set(struct srv_error *err, enum srv_status code,
                              const char *fmt, ...) __attribute__((format(printf, 3, 4)));

void srv_error_clear(struct srv_error *err);

#endif
