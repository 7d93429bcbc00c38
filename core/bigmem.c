/* Large arrays on transparent huge pages; see bigmem.h. */
#include "bigmem.h"

#include <stdint.h>
#include <stdlib.h>
#include <sys/mman.h>

#define HUGE_PAGE ((size_t)2 << 20)

/* Marks the whole huge pages inside [p, p + bytes). */
static void mark(void *p, size_t bytes)
{
#ifdef MADV_HUGEPAGE
    if (!p || bytes < VT_BIG_MIN)
        return;
    uintptr_t lo = ((uintptr_t)p + HUGE_PAGE - 1) & ~(uintptr_t)(HUGE_PAGE - 1);
    uintptr_t hi = ((uintptr_t)p + bytes) & ~(uintptr_t)(HUGE_PAGE - 1);
    if (hi > lo)
        (void)madvise((void *)lo, hi - lo, MADV_HUGEPAGE);
#else
    (void)p;
    (void)bytes;
#endif
}

void *vt_big_alloc(size_t bytes)
{
    if (bytes < VT_BIG_MIN)
        return malloc(bytes);
    void *p = NULL;
    if (posix_memalign(&p, HUGE_PAGE, bytes) != 0)
        return NULL;
    mark(p, bytes);
    return p;
}

void *vt_big_malloc(size_t bytes)
{
    void *p = malloc(bytes);
    mark(p, bytes);
    return p;
}

void *vt_big_realloc(void *p, size_t bytes)
{
    void *q = realloc(p, bytes);
    mark(q, bytes);
    return q;
}
