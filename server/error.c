/* Status table of the server layer; see error.h. */
#include "error.h"

#include <stdarg.h>
#include <stdio.h>

static const char *const messages[] = {
#define SRV_STATUS_MSG(code, msg) msg,
    SRV_STATUS_TABLE(SRV_STATUS_MSG)
#undef SRV_STATUS_MSG
};

static const char *const names[] = {
#define SRV_STATUS_NAME(code, msg) #code,
    SRV_STATUS_TABLE(SRV_STATUS_NAME)
#undef SRV_STATUS_NAME
};

const char *srv_status_message(enum srv_status st)
{
    if ((int)st < 0 || st >= SRV_STATUS_COUNT)
        return "unknown status";
    return messages[st];
}

const char *srv_status_name(enum srv_status st)
{
    if ((int)st < 0 || st >= SRV_STATUS_COUNT)
        return "SRV_UNKNOWN";
    return names[st];
}

enum srv_status srv_error_set(struct srv_error *err, enum srv_status code,
                              const char *fmt, ...)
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

void srv_error_clear(struct srv_error *err)
{
    if (err) {
        err->code = SRV_OK;
        err->msg[0] = '\0';
    }
}
