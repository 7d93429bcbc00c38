/* Large arrays on transparent huge pages.
 *
 * The dual grid of a 100^3 volume holds 5.8 million tets: its arrays, the
 * edge lists and the per-tet scratch of every measurement run to tens or
 * hundreds of megabytes, and first-touch page faults on 4 KiB pages cost
 * seconds of system time (and TLB misses on every later random access).
 * Blocks of at least VT_BIG_MIN bytes are marked for huge pages
 * (madvise(MADV_HUGEPAGE): the kernel's "madvise" mode, Debian's default,
 * uses them only where asked).  The marking is a hint: where the kernel
 * has no huge pages it changes nothing.  Blocks are freed with free().
 */
#ifndef VT_BIGMEM_H
#define VT_BIGMEM_H

#include <stddef.h>

#define VT_BIG_MIN ((size_t)4 << 20)

/* malloc(bytes), 2 MiB-aligned and marked when large. */
void *vt_big_alloc(size_t bytes);

/* malloc() / realloc() with the marking of the block when large. */
void *vt_big_malloc(size_t bytes);
void *vt_big_realloc(void *p, size_t bytes);

#endif
