/* The fixture of the operator and cavity tests: a small grid mesh of the
 * box [0,3]^3 on a background held on a 31^3 grid, its remesh context,
 * and the check that follows every operation (vt_mesh_check and the total
 * volume, 27).  Include it after <cmocka.h>. */
#ifndef VT_TEST_REMESH_FIXTURE_H
#define VT_TEST_REMESH_FIXTURE_H

#include <math.h>
#include <stdlib.h>

#include "remesh.h"

struct fixture {
    struct vt_volume *vol;
    struct vt_metric_field field;
    struct vt_mesh *m;
    struct vt_params p;
    struct vt_remesh r;
};

/* A background on a 31^3 grid over [0,3]^3 holding the metric met(x). */
typedef void (*metric_fn)(const double x[3], double m[6]);

static inline void identity(const double x[3], double m[6])
{
    (void)x;
    m[0] = m[3] = m[5] = 1.0;
    m[1] = m[2] = m[4] = 0.0;
}

static inline void setup_with(struct fixture *fx, metric_fn fn, int n)
{
    double sp[3] = {0.1, 0.1, 0.1};
    assert_int_equal(vt_volume_create(&fx->vol, 31, 31, 31, sp), VT_OK);
    fx->field.vol = fx->vol;
    fx->field.m = malloc(6 * sizeof(float) * 31 * 31 * 31);
    assert_non_null(fx->field.m);
    for (int k = 0; k < 31; k++)
        for (int j = 0; j < 31; j++)
            for (int i = 0; i < 31; i++) {
                double x[3] = {0.1 * i, 0.1 * j, 0.1 * k}, mm[6];
                fn(x, mm);
                for (int c = 0; c < 6; c++)
                    fx->field.m[6 * (i + 31 * (j + 31 * k)) + c] = (float)mm[c];
            }
    double hi[3] = {3, 3, 3};
    int nn[3] = {n, n, n};
    assert_int_equal(vt_mesh_grid(&fx->m, hi, nn), VT_OK);
    vt_params_default(&fx->p);
    assert_int_equal(vt_remesh_init(&fx->r, fx->m, &fx->field, fx->vol, &fx->p), VT_OK);
    for (vt_idx v = 0; v < fx->m->nv; v++)
        vt_remesh_sample_vertex(&fx->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&fx->r), VT_OK);
}

static inline void teardown_fx(struct fixture *fx)
{
    vt_remesh_cleanup(&fx->r);
    vt_mesh_destroy(fx->m);
    free(fx->field.m);
    vt_volume_destroy(fx->vol);
}

static inline void assert_valid(const struct vt_mesh *m)
{
    struct vt_error err = {0};
    enum vt_status st = vt_mesh_check(m, &err);
    if (st != VT_OK)
        fail_msg("mesh_check: %s", err.msg);
    assert_true(fabs(vt_mesh_volume(m) - 27.0) < 27.0 * 1e-9);
}

/* Twin meshes with the same topology: the same tets in the same slots,
 * adjacency, free list, v2t and vertex flags. */
static inline void assert_same_topology(const struct vt_mesh *m, const struct vt_mesh *g)
{
    assert_int_equal(m->nt, g->nt);
    assert_int_equal(m->nt_free, g->nt_free);
    assert_int_equal(m->free_head, g->free_head);
    assert_int_equal(m->free_tail, g->free_tail);
    assert_memory_equal(m->tv, g->tv, 4 * (size_t)m->nt * sizeof *m->tv);
    assert_memory_equal(m->tadj, g->tadj, 4 * (size_t)m->nt * sizeof *m->tadj);
    assert_memory_equal(m->v2t, g->v2t, (size_t)m->nv * sizeof *m->v2t);
    assert_memory_equal(m->vflag, g->vflag, (size_t)m->nv);
}

/* The tets around edge ab (0: no such edge). */
static inline int shell_size(const struct vt_mesh *m, vt_idx a, vt_idx b)
{
    vt_idx *sh = NULL;
    int cap = 0;
    bool open;
    int n = vt_mesh_shell(m, a, b, &sh, &cap, &open);
    free(sh);
    return n;
}

static inline vt_idx vid(int n, int i, int j, int k)
{
    return i + n * (j + n * k);
}

#endif
