/* Fork-join over fixed chunks; see parallel.h.  Threads take chunks from a
 * shared atomic counter, so the work balances itself; which thread runs a
 * chunk never affects the chunk's result. */
#include "parallel.h"

#include <pthread.h>
#include <stdatomic.h>

#define VT_MAX_THREADS 64

struct job {
    vt_chunk_fn fn;
    void *ctx;
    int64_t n, chunk, nchunks;
    atomic_llong next;
};

static void *worker(void *arg)
{
    struct job *j = arg;
    for (;;) {
        int64_t c = atomic_fetch_add(&j->next, 1);
        if (c >= j->nchunks)
            break;
        int64_t b = c * j->chunk, e = b + j->chunk < j->n ? b + j->chunk : j->n;
        j->fn(j->ctx, c, b, e);
    }
    return NULL;
}

enum vt_status vt_parallel_for(int nthreads, int64_t n, int64_t chunk, vt_chunk_fn fn,
                               void *ctx)
{
    struct job j = {fn, ctx, n, chunk > 0 ? chunk : 1, 0, 0};
    j.nchunks = vt_parallel_nchunks(n, j.chunk);
    atomic_init(&j.next, 0);
    if (nthreads > VT_MAX_THREADS)
        nthreads = VT_MAX_THREADS;
    if (nthreads > j.nchunks)
        nthreads = (int)j.nchunks;
    pthread_t tid[VT_MAX_THREADS];
    int started = 0;
    for (int i = 1; i < nthreads; i++) {
        if (pthread_create(&tid[started], NULL, worker, &j) != 0)
            break;
        started++;
    }
    worker(&j);
    for (int i = 0; i < started; i++)
        pthread_join(tid[i], NULL);
    return VT_OK;
}
