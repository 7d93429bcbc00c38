/* voxtetd: the job server.
 *
 * Wires the pieces together and owns their lifetimes: configuration, log,
 * data directory, job store, metrics, worker pool, HTTP.  With the SQLite
 * store the daemon holds the data directory's exclusive lock (one daemon
 * per directory); with --store postgresql://... any number of nodes share
 * the database and the data directory, each under its own node id,
 * registered in the store.
 * Signals are blocked in every thread and taken synchronously here with
 * sigwait(), so no handler runs in async-signal context.  On SIGTERM or
 * SIGINT: /readyz turns 503 and new jobs get 503 with Retry-After while
 * workers get --grace-seconds to finish (everything else is served as
 * usual); then the rest are handed back to the queue, the listening socket
 * is closed, in-flight requests complete, and everything is freed (the sanitizer build
 * reports no leak on a clean exit).
 *
 *   voxtetd [OPTIONS]                     serve (see server/config.h)
 *   voxtetd token create --name NAME      print a new token once, store its hash
 *   voxtetd token list                    name, id, fingerprint, created, last used
 *   voxtetd token revoke ID|NAME          refuse every secret of the token from now on
 *   voxtetd token rotate NAME [--grace-seconds S]
 *                                         print a new secret; the old one stays valid
 *                                         S seconds (default 86400)
 *   voxtetd token set ID|NAME [--share N] [--max-running N] [--max-queued N]
 *                   [--max-bytes B]       the token's scheduling share and quotas
 *                                         (N or B: a number, 0 unlimited, or
 *                                         "default": the daemon's --quota-*);
 *                                         prints them; create takes them too
 *   voxtetd token webhook-secret NAME     print a new webhook signing secret once
 *                                         (create prints the first on stderr)
 */
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <uuid/uuid.h>

#include "api.h"
#include "config.h"
#include "dicomrecv.h"
#include "files.h"
#include "jobstore.h"
#include "log.h"
#include "metrics.h"
#include "sweeper.h"
#include "token.h"
#include "webhook.h"
#include "whsign.h"
#include "workers.h"

static int fail_msg(const char *what, const struct srv_error *err)
{
    fprintf(stderr, "voxtetd: %s: %s\n", what, err->msg);
    return 1;
}

/* Opens the data directory and the store of cfg.  lock: take the data
 * directory's exclusive lock, which only a SQLite store needs (the token
 * command does not: SQLite's own locking serialises its short write with a
 * running daemon). */
static int open_store(struct srv_config *cfg, struct srv_files **files,
                      struct srv_jobstore **store, bool lock)
{
    struct srv_error err;
    srv_error_clear(&err);
    char db[1200];
    bool shared = srv_jobstore_is_url(cfg->store);
    if (srv_files_open(files, cfg->data_dir, lock && !shared, &err) != SRV_OK)
        return fail_msg("data directory", &err);
    if (shared)
        snprintf(db, sizeof db, "%s", cfg->store);
    else
        srv_files_db_path(*files, db, sizeof db);
    if (srv_config_find_migrations(cfg, &err) != SRV_OK ||
        srv_jobstore_open(store, db, cfg->migrations_dir, &err) != SRV_OK) {
        srv_files_close(*files);
        *files = NULL;
        return fail_msg("job store", &err);
    }
    return 0;
}

static void print_time(int64_t ms)
{
    if (!ms) {
        printf(" %-20s", "never");
        return;
    }
    time_t t = (time_t)(ms / 1000);
    struct tm tm;
    gmtime_r(&t, &tm);
    char b[32];
    strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", &tm);
    printf(" %-20s", b);
}

static int token_list(struct srv_jobstore *store)
{
    struct srv_token_rec *a = NULL;
    size_t n = 0;
    struct srv_error err;
    if (srv_jobstore_token_list(store, srv_now_ms(), &a, &n, &err) != SRV_OK)
        return fail_msg("token list", &err);
    printf("%-6s %-24s %-11s %-20s %-20s %s\n", "ID", "NAME", "FINGERPRINT", "CREATED",
           "LAST USED", "STATE");
    for (size_t i = 0; i < n; i++) {
        printf("%-6lld %-24s %-11s", (long long)a[i].id, a[i].name, a[i].fingerprint);
        print_time(a[i].created_ms);
        print_time(a[i].last_used_ms);
        if (a[i].revoked_ms)
            printf(" revoked\n");
        else if (a[i].old_secrets)
            printf(" active (%d rotated secret%s in grace)\n", a[i].old_secrets,
                   a[i].old_secrets > 1 ? "s" : "");
        else
            printf(" active\n");
    }
    free(a);
    return 0;
}

/* A name is taken when a live token has it. */
static bool name_taken(struct srv_jobstore *store, const char *name)
{
    struct srv_token_rec *a = NULL;
    size_t n = 0;
    bool taken = false;
    if (srv_jobstore_token_list(store, srv_now_ms(), &a, &n, NULL) != SRV_OK)
        return false; /* the unique index still refuses a duplicate */
    for (size_t i = 0; i < n; i++)
        if (!a[i].revoked_ms && strcmp(a[i].name, name) == 0)
            taken = true;
    free(a);
    return taken;
}

/* "N" (0..max) or "default" into *v; false when it is neither. */
static bool parse_limit(const char *s, int64_t max, int64_t *v)
{
    if (strcmp(s, "default") == 0) {
        *v = SRV_LIMIT_DEFAULT;
        return true;
    }
    char *end;
    long long x = strtoll(s, &end, 10);
    if (!*s || *end || x < 0 || x > max)
        return false;
    *v = x;
    return true;
}

static void print_limit(const char *name, int64_t v)
{
    if (v == SRV_LIMIT_DEFAULT)
        printf(" %s=default", name);
    else if (v == 0)
        printf(" %s=unlimited", name);
    else
        printf(" %s=%lld", name, (long long)v);
}

/* Applies the scheduling attributes in l (SRV_LIMIT_KEEP: unchanged) to
 * the token `which` and prints them as stored. */
static int token_limits(struct srv_jobstore *store, const char *which,
                        const struct srv_token_limits *l)
{
    struct srv_token_limits out;
    struct srv_error err;
    enum srv_status st = srv_jobstore_token_set_limits(store, which, l, &out, &err);
    if (st == SRV_ENOTFOUND) {
        fprintf(stderr, "voxtetd: token: no active token with id or name '%s'\n", which);
        return 1;
    }
    if (st != SRV_OK)
        return fail_msg("token set", &err);
    printf("token %s: share=%lld", which, (long long)out.share);
    print_limit("max_running", out.own.max_running);
    print_limit("max_queued", out.own.max_queued);
    print_limit("max_bytes", out.own.max_bytes);
    printf("\n");
    return 0;
}

/* create and rotate: a new secret, printed once. */
static int token_new_secret(struct srv_jobstore *store, const char *name, bool rotate,
                            bool admin, int64_t grace_s,
                            const struct srv_token_limits *limits, bool set_limits)
{
    char token[SRV_TOKEN_LEN + 1], hash[65];
    struct srv_error err;
    int64_t tenant = 0;
    if (!rotate && name_taken(store, name)) {
        fprintf(stderr,
                "voxtetd: token: a token named '%s' exists; choose another name, or "
                "'token rotate %s' for a new secret\n",
                name, name);
        return 1;
    }
    if (srv_token_generate(token, &err) != SRV_OK)
        return fail_msg("token", &err);
    srv_token_hash(token, hash);
    enum srv_status st =
        rotate ? srv_jobstore_token_rotate(store, name, hash, srv_now_ms(),
                                           grace_s * 1000, &tenant, &err)
               : srv_jobstore_token_add(store, name, hash, srv_now_ms(), &tenant, &err);
    if (st == SRV_OK && admin)
        st = srv_jobstore_token_set_admin(store, tenant, true, &err);
    if (st == SRV_OK && set_limits) {
        char id[32];
        snprintf(id, sizeof id, "%lld", (long long)tenant);
        st = srv_jobstore_token_set_limits(store, id, limits, NULL, &err);
    }
    if (st == SRV_ENOTFOUND) {
        fprintf(stderr, "voxtetd: token: no active token named '%s'\n", name);
        return 1;
    }
    if (st != SRV_OK)
        return fail_msg("token", &err);
    printf("%s\n", token);
    if (!rotate) {
        /* stderr: TOKEN=$(voxtetd token create ...) keeps capturing the token alone */
        char whsec[SRV_WHSEC_LEN + 1];
        int64_t id = 0;
        if (srv_whsec_generate(whsec, &err) != SRV_OK ||
            srv_jobstore_token_set_webhook_secret(store, name, whsec, &id, &err) !=
                SRV_OK)
            return fail_msg("token webhook secret", &err);
        fprintf(stderr, "webhook secret: %s\n", whsec);
    }
    if (rotate)
        fprintf(stderr,
                "voxtetd: token %s: new secret; the old one is accepted for %lld s\n",
                name, (long long)grace_s);
    return 0;
}

/* webhook-secret: a new signing secret for the live token `name`, printed
 * once; every delivery from now on is signed with it. */
static int token_webhook_secret(struct srv_jobstore *store, const char *name)
{
    char whsec[SRV_WHSEC_LEN + 1];
    struct srv_error err;
    int64_t id = 0;
    if (srv_whsec_generate(whsec, &err) != SRV_OK)
        return fail_msg("token webhook-secret", &err);
    enum srv_status st =
        srv_jobstore_token_set_webhook_secret(store, name, whsec, &id, &err);
    if (st == SRV_ENOTFOUND) {
        fprintf(stderr, "voxtetd: token: no active token named '%s'\n", name);
        return 1;
    }
    if (st != SRV_OK)
        return fail_msg("token webhook-secret", &err);
    printf("%s\n", whsec);
    fprintf(stderr,
            "voxtetd: token %s: new webhook secret; deliveries are signed with it from "
            "now on\n",
            name);
    return 0;
}

static int cmd_token(int argc, char **argv)
{
    const char *name = NULL, *verb = argc >= 3 ? argv[2] : "";
    const char *which = NULL;
    bool admin = false;
    long long grace_s = 86400;
    struct srv_config cfg;
    srv_config_default(&cfg);
    const char *dd = getenv("VOXTET_DATA_DIR");
    if (dd && *dd)
        snprintf(cfg.data_dir, sizeof cfg.data_dir, "%s", dd);
    const char *sv = getenv("VOXTET_STORE");
    if (sv && *sv)
        snprintf(cfg.store, sizeof cfg.store, "%s", sv);
    bool create = strcmp(verb, "create") == 0, list = strcmp(verb, "list") == 0;
    bool revoke = strcmp(verb, "revoke") == 0, rotate = strcmp(verb, "rotate") == 0;
    bool set = strcmp(verb, "set") == 0, set_limits = false;
    struct srv_token_limits limits = {SRV_LIMIT_KEEP,
                                      {SRV_LIMIT_KEEP, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}};
    bool whsec = strcmp(verb, "webhook-secret") == 0;
    if (!create && !list && !revoke && !rotate && !set && !whsec)
        goto usage;
    for (int i = 3; i < argc; i++) {
        int64_t *lim = strcmp(argv[i], "--max-running") == 0  ? &limits.own.max_running
                       : strcmp(argv[i], "--max-queued") == 0 ? &limits.own.max_queued
                       : strcmp(argv[i], "--max-bytes") == 0  ? &limits.own.max_bytes
                                                              : NULL;
        if ((create || set) && lim && i + 1 < argc) {
            if (!parse_limit(argv[++i], INT64_C(1) << 60, lim))
                goto usage;
            set_limits = true;
        } else if ((create || set) && strcmp(argv[i], "--share") == 0 && i + 1 < argc) {
            char *end;
            limits.share = strtoll(argv[++i], &end, 10);
            if (*end || limits.share < 1 || limits.share > 1000000)
                goto usage;
            set_limits = true;
        } else if (strcmp(argv[i], "--name") == 0 && i + 1 < argc && create)
            name = argv[++i];
        else if (strcmp(argv[i], "--grace-seconds") == 0 && i + 1 < argc && rotate) {
            char *end;
            grace_s = strtoll(argv[++i], &end, 10);
            if (*end || grace_s < 0 || grace_s > 366LL * 86400)
                goto usage;
        } else if (strcmp(argv[i], "--data-dir") == 0 && i + 1 < argc)
            snprintf(cfg.data_dir, sizeof cfg.data_dir, "%s", argv[++i]);
        else if (strcmp(argv[i], "--store") == 0 && i + 1 < argc)
            snprintf(cfg.store, sizeof cfg.store, "%s", argv[++i]);
        else if (strcmp(argv[i], "--admin") == 0 && create)
            admin = true;
        else if (strcmp(argv[i], "--migrations-dir") == 0 && i + 1 < argc)
            snprintf(cfg.migrations_dir, sizeof cfg.migrations_dir, "%s", argv[++i]);
        else if ((revoke || rotate || set || whsec) && !which && argv[i][0] != '-')
            which = argv[i];
        else
            goto usage;
    }
    if (rotate || whsec)
        name = which;
    if ((create || rotate || whsec) && (!name || !*name || strlen(name) > 100))
        goto usage;
    if ((revoke || set) && (!which || !*which))
        goto usage;
    struct srv_files *files = NULL;
    struct srv_jobstore *store = NULL;
    if (open_store(&cfg, &files, &store, false) != 0)
        return 1;
    int rc = 0;
    if (list) {
        rc = token_list(store);
    } else if (revoke) {
        struct srv_error err;
        int64_t id = 0;
        enum srv_status st =
            srv_jobstore_token_revoke(store, which, srv_now_ms(), &id, &err);
        if (st == SRV_ENOTFOUND) {
            fprintf(stderr, "voxtetd: token: no active token with id or name '%s'\n",
                    which);
            rc = 1;
        } else if (st != SRV_OK) {
            rc = fail_msg("token revoke", &err);
        } else {
            printf("revoked token %lld\n", (long long)id);
        }
    } else if (set) {
        rc = token_limits(store, which, &limits);
    } else if (whsec) {
        rc = token_webhook_secret(store, name);
    } else {
        rc = token_new_secret(store, name, rotate, admin, grace_s, &limits, set_limits);
    }
    srv_jobstore_close(store);
    srv_files_close(files);
    return rc;
usage:
    fprintf(stderr,
            "usage: voxtetd token create --name NAME [--admin] [--data-dir DIR] "
            "[--store S] [LIMITS]\n"
            "       voxtetd token list [--data-dir DIR] [--store S]\n"
            "       voxtetd token revoke ID|NAME [--data-dir DIR] [--store S]\n"
            "       voxtetd token rotate NAME [--grace-seconds S] [--data-dir "
            "DIR] [--store S]\n"
            "       voxtetd token set ID|NAME LIMITS [--data-dir DIR] [--store S]\n"
            "       voxtetd token webhook-secret NAME [--data-dir DIR] [--store "
            "S]\n"
            "LIMITS: [--share N] [--max-running N] [--max-queued N] "
            "[--max-bytes B]\n"
            "        (a number, 0 unlimited, or 'default': the daemon's "
            "--quota-*)\n");
    return 2;
}

struct daemon {
    struct srv_config cfg;
    struct srv_log *log;
    struct srv_files *files;
    struct srv_jobstore *store;
    struct srv_metrics *metrics;
    struct srv_workers *workers;
    struct api_server *http;
    struct api_deps deps;
    struct srv_node_rec node;
    struct srv_dicom_recv *dicom; /* NULL without --dicom-listen */
    struct srv_webhooks *webhooks;
    struct srv_sweeper *sweeper;
};

/* This process's node record: --node-id or a fresh UUID, the host name,
 * the listen address. */
static void node_init(struct daemon *d)
{
    struct srv_node_rec *n = &d->node;
    memset(n, 0, sizeof *n);
    if (d->cfg.node_id[0]) {
        snprintf(n->id, sizeof n->id, "%s", d->cfg.node_id);
    } else {
        uuid_t u;
        uuid_generate_random(u);
        uuid_unparse_lower(u, n->id);
    }
    if (gethostname(n->host, sizeof n->host - 1) != 0)
        strcpy(n->host, "unknown");
    n->pid = (int)getpid();
    snprintf(n->listen, sizeof n->listen, "%s", d->cfg.listen);
    n->started_ms = n->last_seen_ms = srv_now_ms();
}

static void daemon_free(struct daemon *d)
{
    srv_dicom_recv_stop(d->dicom);
    srv_sweeper_stop(d->sweeper);
    api_server_stop(d->http);
    srv_workers_destroy(d->workers);
    srv_webhooks_destroy(d->webhooks); /* before the store it reads */
    srv_metrics_destroy(d->metrics);
    srv_jobstore_close(d->store);
    srv_files_close(d->files);
    srv_log_destroy(d->log);
}

static int daemon_start(struct daemon *d)
{
    struct srv_error err;
    srv_error_clear(&err);
    /* A busy port is refused before the data directory is created. */
    if (api_server_check_listen(&d->cfg, &err) != SRV_OK)
        return fail_msg("http", &err);
    if (open_store(&d->cfg, &d->files, &d->store, true) != 0)
        return 1;
    srv_jobstore_set_default_limits(d->store, &(struct srv_limits){d->cfg.quota_running,
                                                                   d->cfg.quota_queued,
                                                                   d->cfg.quota_bytes});
    bool shared = srv_jobstore_shared(d->store);
    /* rounded up, as a job's retain_days (api/meta.c): never shorter */
    srv_jobstore_set_retention(d->store, (int64_t)ceil(d->cfg.retain_days * 86400000.0));
    /* Other nodes' uploads and outputs in flight live in a shared tmp/. */
    if (!shared)
        srv_files_clean_tmp(d->files);
    if (srv_metrics_create(&d->metrics) != SRV_OK)
        return 1;
    if (srv_webhooks_create(&d->webhooks, &d->cfg, &err) != SRV_OK)
        return fail_msg("webhooks", &err);
    srv_jobstore_webhook_progress_ms(d->store, (int64_t)d->cfg.webhook_progress_s * 1000);
    node_init(d);
    if (srv_jobstore_node_register(d->store, &d->node, &err) != SRV_OK)
        return fail_msg("node registration", &err);
    /* Alone on the data directory (its lock), no other process runs any
     * job: every job still marked running was abandoned by a crash.  On a
     * shared store only expired leases are anyone's to take. */
    int rq = 0, fl = 0;
    if (srv_jobstore_reclaim(d->store, srv_now_ms(), !shared, d->cfg.max_attempts, &rq,
                             &fl, &err) != SRV_OK)
        return fail_msg("reclaim", &err);
    srv_metrics_reclaims(d->metrics, rq + fl);
    if (rq + fl)
        srv_log_event(d->log, SRV_LOG_WARN, NULL, "startup_reclaim",
                      json_pack("{si si}", "requeued", rq, "failed", fl));
    struct srv_workers_opts wo = {.store = d->store,
                                  .files = d->files,
                                  .log = d->log,
                                  .metrics = d->metrics,
                                  .nworkers = d->cfg.workers,
                                  .lease_ms = (int64_t)d->cfg.lease_s * 1000,
                                  .max_attempts = d->cfg.max_attempts,
                                  .max_voxels = d->cfg.max_voxels,
                                  .node_id = d->node.id,
                                  .progress_interval_ms = d->cfg.progress_interval_ms};
    if (srv_workers_start(&d->workers, &wo, &err) != SRV_OK)
        return fail_msg("workers", &err);
    if (srv_webhooks_start(d->webhooks, d->store, d->log, api_webhook_body, NULL, &err) !=
        SRV_OK)
        return fail_msg("webhooks", &err);
    struct srv_sweeper_opts so = {.store = d->store,
                                  .files = d->files,
                                  .log = d->log,
                                  .metrics = d->metrics,
                                  .period_ms = (int64_t)d->cfg.sweep_s * 1000};
    if (srv_sweeper_start(&d->sweeper, &so, &err) != SRV_OK)
        return fail_msg("retention sweeper", &err);
    d->deps = (struct api_deps){.cfg = &d->cfg,
                                .store = d->store,
                                .files = d->files,
                                .workers = d->workers,
                                .metrics = d->metrics,
                                .log = d->log,
                                .node_id = d->node.id,
                                .webhooks = d->webhooks};
    atomic_init(&d->deps.draining, 0);
    if (api_server_start(&d->http, &d->deps, &err) != SRV_OK)
        return fail_msg("http", &err);
    if (d->cfg.dicom_listen[0]) {
        struct srv_dicom_recv_deps dd = {.cfg = &d->cfg,
                                         .store = d->store,
                                         .files = d->files,
                                         .workers = d->workers,
                                         .log = d->log};
        if (srv_dicom_recv_start(&d->dicom, &dd, &err) != SRV_OK)
            return fail_msg("dicom", &err);
    }
    srv_log_event(d->log, SRV_LOG_INFO, NULL, "listening",
                  json_pack("{ss ss si si si ss ss ss sf}", "listen", d->cfg.listen,
                            "scheme", d->cfg.tls_cert[0] ? "https" : "http", "workers",
                            d->cfg.workers, "schema_version",
                            srv_jobstore_version(d->store), "migrations_applied",
                            srv_jobstore_migrations_applied(d->store), "data_dir",
                            d->cfg.data_dir, "store", srv_jobstore_backend(d->store),
                            "node", d->node.id, "retain_days", d->cfg.retain_days));
    return 0;
}

int main(int argc, char **argv)
{
    /* One rule for every file the daemon and its token commands write:
     * 0600, directories 0700 (the database, its WAL, volumes, outputs). */
    umask(077);
    if (argc >= 2 && strcmp(argv[1], "token") == 0)
        return cmd_token(argc, argv);
    if (argc >= 2 && (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0)) {
        srv_config_usage(stdout);
        return 0;
    }
    static struct daemon d;
    struct srv_error err;
    srv_error_clear(&err);
    srv_config_default(&d.cfg);
    if (srv_config_load(&d.cfg, argc, argv, 1, &err) != SRV_OK) {
        fprintf(stderr, "voxtetd: %s\n", err.msg);
        srv_config_usage(stderr);
        return 2;
    }
    int lvl = srv_log_level_parse(d.cfg.log_level);
    if (lvl < 0 || srv_log_create(&d.log, stderr, (enum srv_log_level)lvl) != SRV_OK) {
        fprintf(stderr, "voxtetd: bad --log-level '%s'\n", d.cfg.log_level);
        return 2;
    }
    /* Block before any thread exists, so every thread inherits the mask. */
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, SIGTERM);
    sigaddset(&set, SIGINT);
    pthread_sigmask(SIG_BLOCK, &set, NULL);
    signal(SIGPIPE, SIG_IGN);
    if (daemon_start(&d) != 0) {
        daemon_free(&d);
        return 1;
    }
    int sig = 0;
    sigwait(&set, &sig);
    /* The grace period is observable: /readyz answers 503, new jobs 503
     * with Retry-After, status and downloads as usual; the listener closes
     * once the workers have drained. */
    atomic_store(&d.deps.draining, 1);
    srv_log_event(d.log, SRV_LOG_INFO, NULL, "draining",
                  json_pack("{ss si si}", "signal", sig == SIGTERM ? "SIGTERM" : "SIGINT",
                            "running", srv_workers_running(d.workers), "grace_s",
                            d.cfg.grace_s));
    srv_dicom_recv_stop(d.dicom); /* pending series become volumes (and jobs) */
    d.dicom = NULL;
    srv_sweeper_stop(d.sweeper);
    d.sweeper = NULL;
    srv_workers_drain(d.workers, (int64_t)d.cfg.grace_s * 1000);
    api_server_quiesce(d.http);
    api_server_stop(d.http);
    d.http = NULL;
    srv_log_event(d.log, SRV_LOG_INFO, NULL, "stopped", NULL);
    daemon_free(&d);
    return 0;
}
