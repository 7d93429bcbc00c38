/* A minimal fork-join helper for the core's data-parallel loops.
 *
 * vt_parallel_for() splits [0, n) into fixed chunks of `chunk` items (the
 * chunking does not depend on the thread count) and runs fn on each chunk,
 * on up to nthreads threads (the caller's thread included).  Reductions are
 * done by the caller over the per-chunk results in chunk order, so results
 * are bitwise identical for any thread count.
 */
#ifndef VT_PARALLEL_H
#define VT_PARALLEL_H

#include <stdint.h>

#include "status.h"

typedef void (*vt_chunk_fn)(void *ctx, int64_t chunk, int64_t begin, int64_t end);

/* Number of chunks of size `chunk` covering n items. */
static inline int64_t vt_parallel_nchunks(int64_t n, int64_t chunk)
{
    return n > 0 ? (n + chunk - 1) / chunk : 0;
}

/* Runs fn(ctx, c, begin, end) for every chunk c.  Returns VT_OK, or
 * VT_ENOMEM when threads cannot be started (then runs everything on the
 * calling thread and still returns VT_OK: threads are an optimisation). */
enum vt_status vt_parallel_for(int nthreads, int64_t n, int64_t chunk, vt_chunk_fn fn,
                               void *ctx);

#endif
