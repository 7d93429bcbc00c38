/* Candidate lists of a pass, sorted in its processing order (see
 * candidates.h): a merge sort of edges, on several threads, and qsort for
 * tets.
 */
#include "candidates.h"

#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "parallel.h"

/* The processing order of edges: longer first (refinement), shorter
 * first (coarsening); equal lengths by a, then b, ascending when longer
 * and descending when shorter (the one order reversed).  A total order on
 * distinct edges, so any correct sort gives the same result. */
static inline bool before(const struct vt_edge_item *x, const struct vt_edge_item *y,
                          bool longer)
{
    if (x->len != y->len)
        return longer ? x->len > y->len : x->len < y->len;
    if (x->a != y->a)
        return longer ? x->a < y->a : x->a > y->a;
    return longer ? x->b < y->b : x->b > y->b;
}

static void insertion_sort(struct vt_edge_item *c, int64_t n, bool longer)
{
    for (int64_t i = 1; i < n; i++) {
        struct vt_edge_item x = c[i];
        int64_t j = i;
        while (j > 0 && before(&x, &c[j - 1], longer)) {
            c[j] = c[j - 1];
            j--;
        }
        c[j] = x;
    }
}

/* Merges the sorted a[0..na) and b[0..nb) into out. */
static void merge(const struct vt_edge_item *a, int64_t na, const struct vt_edge_item *b,
                  int64_t nb, struct vt_edge_item *out, bool longer)
{
    int64_t i = 0, j = 0, k = 0;
    while (i < na && j < nb)
        out[k++] = before(&b[j], &a[i], longer) ? b[j++] : a[i++];
    while (i < na)
        out[k++] = a[i++];
    while (j < nb)
        out[k++] = b[j++];
}

#define SORT_RUN 32

/* Sorts c[0..n) with tmp[0..n) as the other buffer: runs of SORT_RUN by
 * insertion, then merge passes of doubling width.  The comparison is
 * inlined, where qsort() calls a function per comparison and, on the
 * millions of candidates of a dual-grid start, takes its buffer fresh from
 * the kernel at every sort. */
static void merge_sort(struct vt_edge_item *c, struct vt_edge_item *tmp, int64_t n,
                       bool longer)
{
    for (int64_t i = 0; i < n; i += SORT_RUN)
        insertion_sort(c + i, n - i < SORT_RUN ? n - i : SORT_RUN, longer);
    struct vt_edge_item *src = c, *dst = tmp;
    for (int64_t w = SORT_RUN; w < n; w *= 2) {
        for (int64_t i = 0; i < n; i += 2 * w) {
            int64_t mid = i + w < n ? i + w : n, end = i + 2 * w < n ? i + 2 * w : n;
            merge(src + i, mid - i, src + mid, end - mid, dst + i, longer);
        }
        struct vt_edge_item *x = src;
        src = dst;
        dst = x;
    }
    if (src != c)
        memcpy(c, src, (size_t)n * sizeof *c);
}

/* Splits c[0..n) in place around a sampled pivot: returns k with c[0..k)
 * before the pivot and c[k..n) not before it. */
static int64_t split_items(struct vt_edge_item *c, int64_t n, bool longer)
{
    struct vt_edge_item smp[63];
    for (int i = 0; i < 63; i++)
        smp[i] = c[(n - 1) * i / 62];
    insertion_sort(smp, 63, longer);
    const struct vt_edge_item pv = smp[31];
    int64_t i = 0, j = n - 1;
    for (;;) {
        while (i <= j && before(&c[i], &pv, longer))
            i++;
        while (i <= j && !before(&c[j], &pv, longer))
            j--;
        if (i >= j)
            return i;
        struct vt_edge_item x = c[i];
        c[i++] = c[j];
        c[j--] = x;
    }
}

struct sort_job {
    struct vt_edge_item *c, *tmp;
    int64_t start[9]; /* part k is c[start[k], start[k + 1]) */
    bool longer;
};

static void sort_part(void *ctx, int64_t k, int64_t begin, int64_t end)
{
    struct sort_job *j = ctx;
    (void)begin, (void)end;
    merge_sort(j->c + j->start[k], j->tmp + j->start[k], j->start[k + 1] - j->start[k],
               j->longer);
}

enum vt_status vt_edge_items_sort(struct vt_edge_item *c, int64_t n, bool longer,
                                  int nthreads)
{
    struct sort_job j = {c, vt_big_malloc(((size_t)n + 1) * sizeof *c), {0, n}, longer};
    if (!j.tmp)
        return VT_ENOMEM;
    int parts = 1;
    while (parts < nthreads && parts < 8 && n >= (int64_t)parts << 17) {
        int64_t start[9];
        for (int k = 0; k < parts; k++) {
            start[2 * k] = j.start[k];
            start[2 * k + 1] =
                j.start[k] +
                split_items(c + j.start[k], j.start[k + 1] - j.start[k], longer);
        }
        start[2 * parts] = n;
        parts *= 2;
        memcpy(j.start, start, (size_t)(parts + 1) * sizeof *start);
    }
    vt_parallel_for(nthreads, parts, 1, sort_part, &j);
    free(j.tmp);
    return VT_OK;
}

static int cmp_qitem(const void *x, const void *y)
{
    const struct vt_tet_item *a = x, *b = y;
    if (a->q != b->q)
        return a->q < b->q ? -1 : 1;
    return (a->t > b->t) - (a->t < b->t);
}

void vt_tet_items_sort(struct vt_tet_item *c, int64_t n)
{
    qsort(c, (size_t)n, sizeof *c, cmp_qitem);
}
