/* The worker pool: N threads that claim queued jobs from the store and run
 * the core's adaptation on them, plus one heartbeat thread.
 *
 * A worker claims the next queued job in the fair order between tokens
 * (srv_jobstore_claim: attempt + 1, lease), reads the volume, runs
 * vt_adapt_run() with a progress hook that stores the statistics after each
 * phase (at most one row per progress_interval_ms, the latest pending row
 * always flushed) and a cancel flag, writes each requested output through
 * the core writers (temporary name, fsync, rename; then the job directory is
 * fsynced), and only then commits `succeeded`.  Every store write carries
 * the attempt; a write that comes back SRV_ESTALE means another attempt owns
 * the job (or it was deleted) and the worker abandons it without touching
 * anything.
 *
 * The heartbeat thread renews the lease of every running job and polls the
 * store's cancel_requested flag; srv_workers_cancel() sets a running job's
 * flag directly, so a cancellation on this process is seen at once.
 *
 * Draining (SIGTERM): no new claims; running jobs get the grace period to
 * finish, then are stopped and handed back to the queue (release), to be
 * resumed by the next start.
 */
#ifndef SRV_WORKERS_H
#define SRV_WORKERS_H

#include <stdbool.h>
#include <stdint.h>

#include "error.h"
#include "files.h"
#include "jobstore.h"
#include "log.h"
#include "metrics.h"

struct srv_workers_opts {
    struct srv_jobstore *store; /* borrowed, outlive the pool */
    struct srv_files *files;
    struct srv_log *log;          /* may be NULL */
    struct srv_metrics *metrics;  /* may be NULL */
    int nworkers;                 /* >= 1 */
    int64_t lease_ms;             /* lease length; heartbeat every min(lease/3, 1 s) */
    int max_attempts;             /* for the periodic reclaim of expired leases */
    int64_t max_voxels;           /* passed to the volume reader (0: no limit) */
    int64_t progress_interval_ms; /* minimum spacing of stored progress rows */
    const char *node_id;          /* renewed in the store's node registry; may be NULL */
};

struct srv_workers;

enum srv_status srv_workers_start(struct srv_workers **out,
                                  const struct srv_workers_opts *o,
                                  struct srv_error *err);

/* Wakes an idle worker (a job was queued). */
void srv_workers_notify(struct srv_workers *w);

/* Sets the cancel flag of job_id if it runs here; true when it did. */
bool srv_workers_cancel(struct srv_workers *w, const char *job_id);

/* Number of jobs running now. */
int srv_workers_running(struct srv_workers *w);

/* Stops claiming, waits up to grace_ms for running jobs, stops and releases
 * the rest, joins every thread.  Idempotent. */
void srv_workers_drain(struct srv_workers *w, int64_t grace_ms);

/* Drains with no grace if needed, then frees; NULL accepted. */
void srv_workers_destroy(struct srv_workers *w);

#endif
