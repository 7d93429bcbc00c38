/* JSON-lines logger; see log.h. */
#include "log.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

struct srv_log {
    FILE *out;
    enum srv_log_level min;
    pthread_mutex_t mu;
};

static const char *const level_names[] = {"debug", "info", "warn", "error"};

enum srv_status srv_log_create(struct srv_log **out, FILE *stream, enum srv_log_level min)
{
    struct srv_log *log = calloc(1, sizeof *log);
    if (!log)
        return SRV_ENOMEM;
    log->out = stream;
    log->min = min;
    pthread_mutex_init(&log->mu, NULL);
    *out = log;
    return SRV_OK;
}

void srv_log_destroy(struct srv_log *log)
{
    if (!log)
        return;
    pthread_mutex_destroy(&log->mu);
    free(log);
}

int srv_log_level_parse(const char *s)
{
    for (int i = 0; i < 4; i++)
        if (strcmp(s, level_names[i]) == 0)
            return i;
    return -1;
}

static void timestamp(char *buf, size_t cap)
{
    struct timespec ts;
    struct tm tm;
    clock_gettime(CLOCK_REALTIME, &ts);
    gmtime_r(&ts.tv_sec, &tm);
    size_t n = strftime(buf, cap, "%Y-%m-%dT%H:%M:%S", &tm);
    snprintf(buf + n, cap - n, ".%03ldZ", ts.tv_nsec / 1000000);
}

void srv_log_event(struct srv_log *log, enum srv_log_level lvl, const char *req,
                   const char *event, json_t *fields)
{
    if (!log || lvl < log->min) {
        json_decref(fields);
        return;
    }
    char ts[40];
    timestamp(ts, sizeof ts);
    json_t *line = json_object();
    if (!line) {
        json_decref(fields);
        return;
    }
    json_object_set_new(line, "ts", json_string(ts));
    json_object_set_new(line, "level", json_string(level_names[lvl]));
    json_object_set_new(line, "event", json_string(event));
    if (req)
        json_object_set_new(line, "req", json_string(req));
    if (json_is_object(fields))
        json_object_update(line, fields);
    json_decref(fields);
    char *text = json_dumps(line, JSON_COMPACT | JSON_PRESERVE_ORDER);
    json_decref(line);
    if (!text)
        return;
    pthread_mutex_lock(&log->mu);
    fputs(text, log->out);
    fputc('\n', log->out);
    fflush(log->out);
    pthread_mutex_unlock(&log->mu);
    free(text);
}

void srv_logf(struct srv_log *log, enum srv_log_level lvl, const char *req,
              const char *event, const char *fmt, ...)
{
    if (!log || lvl < log->min)
        return;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    json_t *f = json_object();
    if (f)
        json_object_set_new(f, "msg", json_string(msg));
    srv_log_event(log, lvl, req, event, f);
}
