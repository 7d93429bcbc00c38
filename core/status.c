/* Status table and error-message helpers; see status.h. */
#include "status.h"

#include <stdarg.h>
#include <stdio.h>

static const char *const messages[] = {
#define VT_STATUS_MSG(code, msg) msg,
    VT_STATUS_TABLE(VT_STATUS_MSG)
#undef VT_STATUS_MSG
};

static const char *const names[] = {
#define VT_STATUS_NAME(code, msg) #code,
    VT_STATUS_TABLE(VT_STATUS_NAME)
#undef VT_STATUS_NAME
};

const char *vt_status_message(enum vt_status st)
{
    if ((int)st < 0 || st >= VT_STATUS_COUNT)
        return "unknown status";
    return messages[st];
}

const char *vt_status_name(enum vt_status st)
{
    if ((int)st < 0 || st >= VT_STATUS_COUNT)
        return "VT_UNKNOWN";
    return names[st];
}

enum vt_status vt_error_set(struct vt_error *err, enum vt_status code, const char *fmt,
                            ...)
{
    if (err) {
        va_list ap;
        err->code = code;
        va_start(ap, fmt);
        vsnprintf(err->msg, sizeof err->msg, fmt, ap);
        va_end(ap);
    }
    return code;
}

void vt_error_clear(struct vt_error *err)
{
    if (err) {
        err->code = VT_OK;
        err->msg[0] = '\0';
    }
}
