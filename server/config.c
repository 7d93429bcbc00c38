/* Configuration parsing; see config.h.  One table drives flags and
 * environment variables alike, so the two can never disagree. */
#include "config.h"

#include <errno.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

enum opt_kind { OPT_STR, OPT_INT, OPT_I64, OPT_BOOL, OPT_DBL };

struct opt {
    const char *flag;
    const char *env;
    enum opt_kind kind;
    size_t offset;
    size_t size;    /* OPT_STR: capacity */
    int64_t lo, hi; /* numeric range */
    const char *doc;
};

#define O(flag, env, kind, field, lo, hi, doc)                                           \
    {                                                                                    \
        flag, env, kind, offsetof(struct srv_config, field),                             \
            sizeof(((struct srv_config *)0)->field), lo, hi, doc                         \
    }

static const struct opt opts[] = {
    O("--listen", "VOXTET_LISTEN", OPT_STR, listen, 0, 0, "HOST:PORT to bind (IPv4)"),
    O("--data-dir", "VOXTET_DATA_DIR", OPT_STR, data_dir, 0, 0, "data directory"),
    O("--store", "VOXTET_STORE", OPT_STR, store, 0, 0,
      "job store: sqlite or postgresql://USER@HOST:PORT/DB"),
    O("--node-id", "VOXTET_NODE_ID", OPT_STR, node_id, 0, 0,
      "this node's id in a shared store (default: a fresh UUID)"),
    O("--workers", "VOXTET_WORKERS", OPT_INT, workers, 1, 256, "worker threads"),
    O("--max-upload-mb", "VOXTET_MAX_UPLOAD_MB", OPT_I64, max_upload_mb, 1, 1 << 20,
      "largest upload, MiB"),
    O("--max-voxels", "VOXTET_MAX_VOXELS", OPT_I64, max_voxels, 1, INT64_C(1) << 40,
      "largest volume, voxels"),
    O("--max-job-memory-mb", "VOXTET_MAX_JOB_MEMORY_MB", OPT_I64, max_job_memory_mb, 1,
      1 << 24, "largest estimated job memory, MiB"),
    O("--tls-cert", "VOXTET_TLS_CERT", OPT_STR, tls_cert, 0, 0,
      "PEM certificate (HTTPS)"),
    O("--tls-key", "VOXTET_TLS_KEY", OPT_STR, tls_key, 0, 0, "PEM private key (HTTPS)"),
    O("--log-level", "VOXTET_LOG_LEVEL", OPT_STR, log_level, 0, 0,
      "debug, info, warn or error"),
    O("--lease-seconds", "VOXTET_LEASE_SECONDS", OPT_INT, lease_s, 2, 3600,
      "job lease, renewed by a heartbeat"),
    O("--max-attempts", "VOXTET_MAX_ATTEMPTS", OPT_INT, max_attempts, 1, 100,
      "attempts before a lost job fails"),
    O("--grace-seconds", "VOXTET_GRACE_SECONDS", OPT_INT, grace_s, 0, 3600,
      "SIGTERM: time running jobs get to finish"),
    O("--http-threads", "VOXTET_HTTP_THREADS", OPT_INT, http_threads, 1, 64,
      "HTTP thread pool size"),
    O("--metrics-auth", "VOXTET_METRICS_AUTH", OPT_BOOL, metrics_auth, 0, 1,
      "require a token for /metrics (0 or 1)"),
    O("--migrations-dir", "VOXTET_MIGRATIONS_DIR", OPT_STR, migrations_dir, 0, 0,
      "schema migrations (default: found beside the binary)"),
    O("--max-connections", "VOXTET_MAX_CONNECTIONS", OPT_INT, max_connections, 1, 60000,
      "open connections, all clients together"),
    O("--max-connections-per-client", "VOXTET_MAX_CONNECTIONS_PER_CLIENT", OPT_INT,
      max_connections_per_client, 1, 60000, "open connections per client address"),
    O("--head-timeout-seconds", "VOXTET_HEAD_TIMEOUT_SECONDS", OPT_INT, head_timeout_s, 1,
      3600, "a request head (line and headers) must be complete within S s"),
    O("--min-body-rate", "VOXTET_MIN_BODY_RATE", OPT_I64, min_body_rate, 0,
      INT64_C(1) << 40, "slowest request body, bytes/s over each head timeout (0: any)"),
    O("--idle-timeout-seconds", "VOXTET_IDLE_TIMEOUT_SECONDS", OPT_INT, idle_timeout_s, 1,
      86400, "close a connection with no traffic for S s"),
    O("--log-lines-per-client", "VOXTET_LOG_LINES_PER_CLIENT", OPT_INT,
      log_lines_per_client, 0, 1000000,
      "log lines per minute about one client's refused requests (0: no cap)"),
    O("--dicom-descriptions", "VOXTET_DICOM_DESCRIPTIONS", OPT_BOOL, dicom_descriptions,
      0, 1, "echo DICOM SeriesDescription in answers (0 or 1)"),
    O("--dicom-listen", "VOXTET_DICOM_LISTEN", OPT_STR, dicom_listen, 0, 0,
      "HOST:PORT of the DICOM C-STORE receiver (IPv4)"),
    O("--dicom-aet", "VOXTET_DICOM_AET", OPT_STR, dicom_aet, 0, 0,
      "the receiver's AE title"),
    O("--dicom-ae-config", "VOXTET_DICOM_AE_CONFIG", OPT_STR, dicom_ae_config, 0, 0,
      "JSON: calling AE titles -> token, parameter set"),
    O("--dicom-idle-seconds", "VOXTET_DICOM_IDLE_SECONDS", OPT_INT, dicom_idle_s, 1,
      86400, "a series is complete after this long without an image"),
    O("--dicom-max-assoc", "VOXTET_DICOM_MAX_ASSOC", OPT_INT, dicom_max_assoc, 1, 64,
      "DICOM associations at once"),
    O("--dicom-assoc-seconds", "VOXTET_DICOM_ASSOC_SECONDS", OPT_INT, dicom_assoc_s, 1,
      3600, "DICOM network timeout of an association"),
    O("--quota-running", "VOXTET_QUOTA_RUNNING", OPT_I64, quota_running, 0, 1000000,
      "running jobs per token, unless its own limit says (0: no limit)"),
    O("--quota-queued", "VOXTET_QUOTA_QUEUED", OPT_I64, quota_queued, 0, 100000000,
      "queued jobs per token, unless its own limit says (0: no limit)"),
    O("--quota-bytes", "VOXTET_QUOTA_BYTES", OPT_I64, quota_bytes, 0, INT64_C(1) << 60,
      "stored bytes (volumes + outputs) per token, unless its own limit says (0: none)"),
    O("--webhook-allow", "VOXTET_WEBHOOK_ALLOW", OPT_STR, webhook_allow, 0, 0,
      "webhook targets: only addresses in these CIDRs, comma-separated (default: any "
      "but loopback, link-local, unspecified, multicast)"),
    O("--webhook-allow-loopback", "VOXTET_WEBHOOK_ALLOW_LOOPBACK", OPT_BOOL,
      webhook_allow_loopback, 0, 1,
      "let webhooks reach loopback addresses, also over http:// (0 or 1)"),
    O("--webhook-retry-seconds", "VOXTET_WEBHOOK_RETRY_SECONDS", OPT_INT, webhook_retry_s,
      0, 30 * 86400, "retry a webhook for this long after its event"),
    O("--webhook-backoff-ms", "VOXTET_WEBHOOK_BACKOFF_MS", OPT_INT, webhook_backoff_ms,
      10, 3600000, "first retry delay, doubled each attempt (with jitter)"),
    O("--webhook-timeout-seconds", "VOXTET_WEBHOOK_TIMEOUT_SECONDS", OPT_INT,
      webhook_timeout_s, 1, 300, "one webhook request, connect to answer"),
    O("--webhook-progress-seconds", "VOXTET_WEBHOOK_PROGRESS_SECONDS", OPT_INT,
      webhook_progress_s, 1, 86400, "at most one progress event per job this often"),
    O("--progress-interval-ms", "VOXTET_PROGRESS_INTERVAL_MS", OPT_INT,
      progress_interval_ms, 0, 60000,
      "store a running job's progress at most this often (its last always)"),
    O("--retain-days", "VOXTET_RETAIN_DAYS", OPT_DBL, retain_days, 0, 36500,
      "delete finished jobs' outputs and unused volumes after D days (0: never)"),
    O("--sweep-seconds", "VOXTET_SWEEP_SECONDS", OPT_INT, sweep_s, 1, 86400,
      "how often the retention sweeper runs"),
};
#undef O

void srv_config_default(struct srv_config *c)
{
    memset(c, 0, sizeof *c);
    strcpy(c->listen, "127.0.0.1:8080");
    strcpy(c->data_dir, "./var");
    strcpy(c->store, "sqlite");
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    c->workers = n > 0 && n <= 256 ? (int)n : 1;
    c->max_upload_mb = 512;
    c->max_voxels = INT64_C(512) * 512 * 512;
    c->max_job_memory_mb = 4096;
    strcpy(c->log_level, "info");
    c->lease_s = 30;
    c->max_attempts = 3;
    c->grace_s = 10;
    c->http_threads = 4;
    c->max_connections = 256;
    c->max_connections_per_client = 16;
    c->head_timeout_s = 10;
    c->min_body_rate = 1024;
    c->idle_timeout_s = 120;
    c->log_lines_per_client = 60;
    strcpy(c->dicom_aet, "VOXTET");
    c->dicom_idle_s = 10;
    c->dicom_max_assoc = 4;
    c->dicom_assoc_s = 60;
    c->webhook_retry_s = 86400;
    c->webhook_backoff_ms = 5000;
    c->webhook_timeout_s = 15;
    c->webhook_progress_s = 5;
    c->progress_interval_ms = 100;
    c->sweep_s = 60;
}

static enum srv_status set_value(struct srv_config *c, const struct opt *o,
                                 const char *name, const char *v, struct srv_error *err)
{
    char *p = (char *)c + o->offset;
    if (o->kind == OPT_STR) {
        if (strlen(v) >= o->size)
            return srv_error_set(err, SRV_EUSAGE, "%s: value too long", name);
        strcpy(p, v);
        return SRV_OK;
    }
    errno = 0;
    char *end;
    if (o->kind == OPT_DBL) {
        /* a decimal number (2 seconds are 0.0000231 days) */
        double d = strtod(v, &end);
        if (errno || end == v || *end || !(d >= (double)o->lo && d <= (double)o->hi))
            return srv_error_set(err, SRV_EUSAGE,
                                 "%s: expected a number from %lld to %lld", name,
                                 (long long)o->lo, (long long)o->hi);
        *(double *)(void *)p = d;
        return SRV_OK;
    }
    long long x = strtoll(v, &end, 10);
    if (errno || end == v || *end || x < o->lo || x > o->hi)
        return srv_error_set(err, SRV_EUSAGE, "%s: expected an integer from %lld to %lld",
                             name, (long long)o->lo, (long long)o->hi);
    if (o->kind == OPT_INT)
        *(int *)(void *)p = (int)x;
    else if (o->kind == OPT_I64)
        *(int64_t *)(void *)p = x;
    else
        *(bool *)(void *)p = x != 0;
    return SRV_OK;
}

static enum srv_status parse_listen(struct srv_config *c, struct srv_error *err)
{
    const char *colon = strrchr(c->listen, ':');
    if (!colon || colon == c->listen ||
        (size_t)(colon - c->listen) >= sizeof c->listen_host)
        return srv_error_set(err, SRV_EUSAGE, "--listen: expected HOST:PORT (got '%s')",
                             c->listen);
    memcpy(c->listen_host, c->listen, (size_t)(colon - c->listen));
    c->listen_host[colon - c->listen] = '\0';
    char *end;
    long port = strtol(colon + 1, &end, 10);
    if (*end || end == colon + 1 || port < 0 || port > 65535)
        return srv_error_set(err, SRV_EUSAGE, "--listen: bad port '%s'", colon + 1);
    c->listen_port = (int)port;
    return SRV_OK;
}

enum srv_status srv_config_load(struct srv_config *c, int argc, char **argv, int first,
                                struct srv_error *err)
{
    enum srv_status st;
    size_t nopt = sizeof opts / sizeof opts[0];
    for (size_t i = 0; i < nopt; i++) {
        const char *v = getenv(opts[i].env);
        if (v && *v && (st = set_value(c, &opts[i], opts[i].env, v, err)) != SRV_OK)
            return st;
    }
    for (int a = first; a < argc; a++) {
        const char *arg = argv[a];
        const char *eq = strchr(arg, '=');
        size_t len = eq ? (size_t)(eq - arg) : strlen(arg);
        const struct opt *o = NULL;
        for (size_t i = 0; i < nopt; i++)
            if (strlen(opts[i].flag) == len && strncmp(opts[i].flag, arg, len) == 0)
                o = &opts[i];
        if (!o)
            return srv_error_set(err, SRV_EUSAGE, "unknown option '%s'", arg);
        const char *v = eq ? eq + 1 : (a + 1 < argc ? argv[++a] : NULL);
        if (!v)
            return srv_error_set(err, SRV_EUSAGE, "%s: missing value", o->flag);
        if ((st = set_value(c, o, o->flag, v, err)) != SRV_OK)
            return st;
    }
    if ((c->tls_cert[0] != 0) != (c->tls_key[0] != 0))
        return srv_error_set(err, SRV_EUSAGE, "--tls-cert and --tls-key go together");
    if (strcmp(c->store, "sqlite") != 0 && strncmp(c->store, "postgresql://", 13) != 0 &&
        strncmp(c->store, "postgres://", 11) != 0)
        return srv_error_set(err, SRV_EUSAGE,
                             "--store: 'sqlite' or a postgresql:// URL, not '%.200s'",
                             c->store);
    return parse_listen(c, err);
}

void srv_config_usage(FILE *f)
{
    fprintf(f, "usage: voxtetd [OPTIONS]\n"
               "       voxtetd token create --name NAME [--admin] [--data-dir DIR] "
               "[--store S]\n"
               "       voxtetd token list | revoke ID|NAME | rotate NAME "
               "[--grace-seconds S] | webhook-secret NAME\n"
               "       voxtetd token set ID|NAME [--share N] [--max-running N] "
               "[--max-queued N] [--max-bytes B]\n\noptions "
               "(each also as an environment variable):\n");
    for (size_t i = 0; i < sizeof opts / sizeof opts[0]; i++)
        fprintf(f, "  %-20s %-26s %s\n", opts[i].flag, opts[i].env, opts[i].doc);
}

static bool is_dir(const char *p)
{
    struct stat sb;
    return stat(p, &sb) == 0 && S_ISDIR(sb.st_mode);
}

enum srv_status srv_config_find_migrations(struct srv_config *c, struct srv_error *err)
{
    if (c->migrations_dir[0])
        return is_dir(c->migrations_dir)
                   ? SRV_OK
                   : srv_error_set(err, SRV_EIO, "--migrations-dir %s: not a directory",
                                   c->migrations_dir);
    char exe[900];
    ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
    if (n > 0) {
        exe[n] = '\0';
        char *slash = strrchr(exe, '/');
        if (slash)
            *slash = '\0';
        static const char *const rel[] = {"/../../migrations",
                                          "/../share/voxtet/migrations"};
        for (int i = 0; i < 2; i++) {
            char p[1024];
            snprintf(p, sizeof p, "%s%s", exe, rel[i]);
            if (is_dir(p)) {
                snprintf(c->migrations_dir, sizeof c->migrations_dir, "%s", p);
                return SRV_OK;
            }
        }
    }
    if (is_dir("migrations")) {
        strcpy(c->migrations_dir, "migrations");
        return SRV_OK;
    }
    return srv_error_set(err, SRV_EIO,
                         "cannot find the migrations directory; pass --migrations-dir");
}
