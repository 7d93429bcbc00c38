/* Configuration of voxtetd: embedded defaults, then environment variables,
 * then command-line flags (last wins).
 *
 *   flag                  env                      default
 *   --listen HOST:PORT    VOXTET_LISTEN            127.0.0.1:8080
 *   --data-dir DIR        VOXTET_DATA_DIR          ./var
 *   --store S             VOXTET_STORE             sqlite (DIR/voxtetd.db), or
 *                                                  postgresql://USER@HOST:PORT/DB
 *   --node-id ID          VOXTET_NODE_ID           a fresh UUID per start
 *   --workers N           VOXTET_WORKERS           number of cores
 *   --max-upload-mb M     VOXTET_MAX_UPLOAD_MB     512
 *   --max-voxels V        VOXTET_MAX_VOXELS        134217728 (512^3)
 *   --max-job-memory-mb M VOXTET_MAX_JOB_MEMORY_MB 4096
 *   --tls-cert F          VOXTET_TLS_CERT          (none: plain HTTP)
 *   --tls-key F           VOXTET_TLS_KEY
 *   --log-level L         VOXTET_LOG_LEVEL         info
 *   --lease-seconds S     VOXTET_LEASE_SECONDS     30
 *   --max-attempts N      VOXTET_MAX_ATTEMPTS      3
 *   --grace-seconds S     VOXTET_GRACE_SECONDS     10
 *   --http-threads N      VOXTET_HTTP_THREADS      4
 *   --metrics-auth B      VOXTET_METRICS_AUTH      0 (/metrics open)
 *   --migrations-dir D    VOXTET_MIGRATIONS_DIR    found beside the binary
 *   --max-connections N   VOXTET_MAX_CONNECTIONS   256 (all clients together)
 *   --max-connections-per-client N
 *                         VOXTET_MAX_CONNECTIONS_PER_CLIENT  16 (per address)
 *   --head-timeout-seconds S VOXTET_HEAD_TIMEOUT_SECONDS 10 (request head due)
 *   --min-body-rate B     VOXTET_MIN_BODY_RATE     1024 bytes/s (0: none)
 *   --idle-timeout-seconds S VOXTET_IDLE_TIMEOUT_SECONDS 120 (no byte either way)
 *   --log-lines-per-client N VOXTET_LOG_LINES_PER_CLIENT 60 a minute (0: no cap)
 *   --dicom-descriptions B VOXTET_DICOM_DESCRIPTIONS 0 (SeriesDescription not echoed)
 *   --dicom-listen H:P    VOXTET_DICOM_LISTEN      (none: no DICOM receiver)
 *   --dicom-aet AET       VOXTET_DICOM_AET         VOXTET
 *   --dicom-ae-config F   VOXTET_DICOM_AE_CONFIG   (none: every calling AE refused)
 *   --dicom-idle-seconds S VOXTET_DICOM_IDLE_SECONDS 10 (series complete after S s)
 *   --dicom-max-assoc N   VOXTET_DICOM_MAX_ASSOC   4 (associations at once)
 *   --dicom-assoc-seconds S VOXTET_DICOM_ASSOC_SECONDS 60 (idle network timeout)
 *   --quota-running N     VOXTET_QUOTA_RUNNING     0 (a token's running jobs; 0: none)
 *   --quota-queued N      VOXTET_QUOTA_QUEUED      0 (a token's queued jobs)
 *   --quota-bytes B       VOXTET_QUOTA_BYTES       0 (a token's volumes + outputs, bytes)
 * The quotas are defaults: a token's own (voxtetd token set) replace them.
 *   --webhook-allow CIDRS VOXTET_WEBHOOK_ALLOW     (any address but the refused kinds)
 *   --webhook-allow-loopback B VOXTET_WEBHOOK_ALLOW_LOOPBACK 0 (loopback refused)
 *   --webhook-retry-seconds S VOXTET_WEBHOOK_RETRY_SECONDS 86400 (give up after S s)
 *   --webhook-backoff-ms M VOXTET_WEBHOOK_BACKOFF_MS 5000 (first retry delay)
 *   --webhook-timeout-seconds S VOXTET_WEBHOOK_TIMEOUT_SECONDS 15 (one request)
 *   --webhook-progress-seconds S VOXTET_WEBHOOK_PROGRESS_SECONDS 5 (per job)
 *   --retain-days D       VOXTET_RETAIN_DAYS       0 (kept forever); fractions allowed
 *   --sweep-seconds S     VOXTET_SWEEP_SECONDS     60 (the retention sweeper's period)
 *
 * The listen address is numeric IPv4 (loopback by default); a wider bind
 * is an explicit operator choice.
 */
#ifndef SRV_CONFIG_H
#define SRV_CONFIG_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "error.h"

struct srv_config {
    char listen[128];
    char listen_host[64];
    int listen_port;
    char data_dir[1024];
    char store[1024]; /* "sqlite" or a PostgreSQL URL */
    char node_id[64]; /* empty: generated at start */
    int workers;
    int64_t max_upload_mb;
    int64_t max_voxels;
    int64_t max_job_memory_mb;
    char tls_cert[1024];
    char tls_key[1024];
    char log_level[16];
    int lease_s;
    int max_attempts;
    int grace_s;
    int http_threads;
    bool metrics_auth;
    char migrations_dir[1024]; /* empty: srv_config_find_migrations() */
    int max_connections;
    int max_connections_per_client;
    int head_timeout_s;
    int64_t min_body_rate; /* bytes per second */
    int idle_timeout_s;
    int log_lines_per_client;
    bool dicom_descriptions; /* echo SeriesDescription (it may hold names) */
    char dicom_listen[128];  /* empty: no C-STORE receiver */
    char dicom_aet[17];
    char dicom_ae_config[1024];
    int dicom_idle_s;
    int dicom_max_assoc;
    int dicom_assoc_s;
    int64_t quota_running, quota_queued, quota_bytes; /* 0: unlimited */

    /* webhooks (server/webhook.h) */
    char webhook_allow[1024]; /* CIDR list; empty: any allowed address */
    bool webhook_allow_loopback;
    int webhook_retry_s;
    int webhook_backoff_ms;
    int webhook_timeout_s;
    int webhook_progress_s;
    int progress_interval_ms; /* a job's progress rows at most this often */
    double retain_days;       /* new volumes and jobs deleted this long after; 0: kept */
    int sweep_s;
};

/* Fills the embedded defaults. */
void srv_config_default(struct srv_config *c);

/* Applies environment variables, then flags argv[first..argc).  Unknown
 * flags, missing values and out-of-range numbers give SRV_EUSAGE with a
 * message naming the flag or variable. */
enum srv_status srv_config_load(struct srv_config *c, int argc, char **argv, int first,
                                struct srv_error *err);

/* Fills c->migrations_dir when empty: the first of EXE/../../migrations
 * (the build tree), EXE/../share/voxtet/migrations, ./migrations that
 * exists.  SRV_EIO when none does. */
enum srv_status srv_config_find_migrations(struct srv_config *c, struct srv_error *err);

/* Prints the flag table. */
void srv_config_usage(FILE *f);

#endif
