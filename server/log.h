/* JSON-lines logging.
 *
 * One JSON object per line on a stream (stderr by default): ts (UTC,
 * milliseconds), level, event, req (request id, when the line belongs to an
 * HTTP request or a job), then the caller's fields.  Lines are built whole
 * and written with one fwrite under a mutex, so threads never interleave.
 *
 * Privacy rule (issue 4): never pass NIfTI text fields (descrip, aux_file,
 * intent_name) or client-supplied file names into a log line.  The reader's
 * error messages are safe (they name header fields and values, not text).
 */
#ifndef SRV_LOG_H
#define SRV_LOG_H

#include <jansson.h>
#include <stdio.h>

#include "error.h"

enum srv_log_level { SRV_LOG_DEBUG = 0, SRV_LOG_INFO, SRV_LOG_WARN, SRV_LOG_ERROR };

struct srv_log;

/* Logger writing to out (borrowed, must outlive it) from level min up. */
enum srv_status srv_log_create(struct srv_log **out, FILE *stream,
                               enum srv_log_level min);
void srv_log_destroy(struct srv_log *log);

/* Parses "debug", "info", "warn", "error"; -1 when unknown. */
int srv_log_level_parse(const char *s);

/* Writes one line.  req may be NULL; fields (an object or NULL) is stolen.
 * log may be NULL (the line is dropped), so tests can run silently. */
void srv_log_event(struct srv_log *log, enum srv_log_level lvl, const char *req,
                   const char *event, json_t *fields);

/* As srv_log_event with the single field "msg" formatted printf-style. */
void srv_logf(struct srv_log *log, enum srv_log_level lvl, const char *req,
              const char *event, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));

#endif
