/* The retention sweeper: one thread that, every period, deletes what the
 * retention period lets go and then its files.
 *
 * A round: srv_jobstore_sweep in batches (finished jobs past finished +
 * retain_ms, volumes past expires_ms that no queued or running job uses;
 * each row deleted and recorded as expired in one transaction, so the API
 * answers 410 Gone with the date from then on), then every expired row
 * whose files are still there: the job's directory or the volume's file
 * and spectra are removed, and the row marked done.  The store decides
 * first and the files follow, so a crash in between leaves files that the
 * next round (on any node) removes; removal is idempotent, so two nodes of
 * a shared store doing it at once is harmless, and a client never sees a
 * document whose files are gone.  A download already streaming keeps its
 * open descriptor.
 *
 * Only ids are logged (retention_swept), never an external_id or label.
 */
#ifndef SRV_SWEEPER_H
#define SRV_SWEEPER_H

#include <stdint.h>

#include "error.h"
#include "files.h"
#include "jobstore.h"
#include "log.h"
#include "metrics.h"

struct srv_sweeper_opts {
    struct srv_jobstore *store; /* borrowed: outlive the sweeper */
    struct srv_files *files;
    struct srv_log *log;         /* may be NULL */
    struct srv_metrics *metrics; /* may be NULL */
    int64_t period_ms;           /* between rounds (the first runs at once) */
};

struct srv_sweeper;

enum srv_status srv_sweeper_start(struct srv_sweeper **out,
                                  const struct srv_sweeper_opts *o,
                                  struct srv_error *err);

/* One round now, on the caller's thread (tests, and the thread's body):
 * *deleted receives the rows deleted, *removed the expired rows whose
 * files were removed (either may be NULL). */
enum srv_status srv_sweeper_round(const struct srv_sweeper_opts *o, int64_t now_ms,
                                  int *deleted, int *removed, struct srv_error *err);

/* Stops the thread (a round in progress finishes) and frees; NULL ok. */
void srv_sweeper_stop(struct srv_sweeper *s);

#endif
