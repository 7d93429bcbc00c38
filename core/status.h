/* Status codes of the core library.
 *
 * One X-macro table gives every code its name and its message, so that a
 * code can never exist without a message.  0 is success everywhere.
 * Boundary functions (readers, writers, vt_adapt_run) also take an optional
 * struct vt_error that receives a formatted, specific message ("dim[2] = 0:
 * every spatial dimension must be >= 1"); the table's message is the
 * generic fallback.  The core never prints, exits or aborts.
 */
#ifndef VT_STATUS_H
#define VT_STATUS_H

#include <stddef.h>

#define VT_STATUS_TABLE(X)                                                               \
    X(VT_OK, "ok")                                                                       \
    X(VT_ENOMEM, "out of memory")                                                        \
    X(VT_EINVAL, "invalid argument")                                                     \
    X(VT_EIO, "input/output error")                                                      \
    X(VT_EFORMAT, "malformed file")                                                      \
    X(VT_EUNSUPPORTED, "unsupported feature of the input")                               \
    X(VT_ERANGE, "value out of range")                                                   \
    X(VT_EPARAM, "invalid parameter")                                                    \
    X(VT_ECANCELLED, "cancelled")                                                        \
    X(VT_EINVALIDMESH, "mesh invariant violated")                                        \
    X(VT_ETOOLARGE, "job exceeds a configured limit")                                    \
    X(VT_EINTERNAL, "internal error")                                                    \
    X(VT_EAMBIGUOUS, "several candidates; one must be chosen")

enum vt_status {
#define VT_STATUS_ENUM(code, msg) code,
    VT_STATUS_TABLE(VT_STATUS_ENUM)
#undef VT_STATUS_ENUM
        VT_STATUS_COUNT
};

/* Receives the specific message of a failed boundary call.  Callers may pass
 * NULL wherever a struct vt_error * is taken. */
struct vt_error {
    enum vt_status code;
    char msg[512];
};

/* Generic message of a status ("out of memory"); never NULL. */
const char *vt_status_message(enum vt_status st);

/* Name of a status as a C identifier ("VT_ENOMEM"); never NULL. */
const char *vt_status_name(enum vt_status st);

/* Records code and a printf-style message in err (if err is not NULL) and
 * returns code, so a failing path reads `return vt_error_set(err, ...)`. */
enum vt_status vt_error_set(struct vt_error *err, enum vt_status code, const char *fmt,
                            ...) __attribute__((format(printf, 3, 4)));

/* Clears err (code VT_OK, empty message).  NULL is accepted. */
void vt_error_clear(struct vt_error *err);

#endif
