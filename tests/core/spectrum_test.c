/* Tests of the Hessian spectrum histogram and the estimates that follow
 * from it: the complexity agrees with the integral over the full metric
 * field within the stated error on the phantoms (clean and noisy, every
 * metric regime: telm, clamps, stretch, isotropic), the file round trip
 * and its refusals, thread independence, the target_tets solve, a
 * target_tets run landing within 10% of its count, and the correction of
 * a miss being a fresh run of the last stage. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cmocka.h>

#include "adapt.h"
#include "background.h"
#include "estimate.h"
#include "phantom.h"
#include "spectrum.h"

static struct vt_volume *sphere(int n)
{
    struct vt_phantom_sphere_params sp;
    vt_phantom_sphere_defaults(&sp);
    sp.n = n;
    struct vt_volume *vol = NULL;
    assert_int_equal(vt_phantom_sphere(&vol, &sp, NULL), VT_OK);
    return vol;
}

static struct vt_volume *trunk(double noise)
{
    struct vt_phantom_trunk_params tp;
    const double sp[3] = {4, 4, 12};
    vt_phantom_trunk_defaults(&tp, 88, 88, 18, sp);
    tp.noise_sigma = noise;
    struct vt_volume *vol = NULL;
    assert_int_equal(vt_phantom_trunk(&vol, NULL, &tp, NULL), VT_OK);
    return vol;
}

/* C from the histogram against C summed over the field of the same
 * parameters, for several parameter sets. */
static void check_against_field(const struct vt_volume *vol, int rings)
{
    struct vt_spectrum *s = NULL;
    assert_int_equal(vt_spectrum_create(&s, vol, rings, 2), VT_OK);
    assert_true(s->ncells > 0);
    uint64_t total = 0;
    for (int64_t c = 0; c < s->ncells; c++)
        total += s->cells[c].count;
    assert_int_equal(total, (uint64_t)vol->nx * vol->ny * vol->nz);
    const struct {
        double telm, stretch, hmax_f;
        bool iso;
    } cases[] = {{2, 20, 1.0 / 6, false},  {5, 20, 1.0 / 6, false},
                 {12, 20, 1.0 / 6, false}, {5, 4, 1.0 / 6, false},
                 {5, 20, 1.0 / 30, false}, {5, 1, 1.0 / 6, true},
                 {9, 1, 1.0 / 2, true}};
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        struct vt_params p;
        vt_params_default(&p);
        p.telm = cases[i].telm, p.stretch = cases[i].stretch, p.iso = cases[i].iso;
        p.hessian_rings = rings;
        double hi[3];
        vt_volume_box(vol, hi);
        p.hmax_mm = fmax(hi[0], fmax(hi[1], hi[2])) * cases[i].hmax_f;
        struct vt_params r;
        assert_int_equal(vt_params_for_volume(vol, &p, &r, NULL), VT_OK);
        struct vt_metric_field *f = NULL;
        assert_int_equal(vt_background_stage_field(vol, &r, 0, &f, NULL), VT_OK);
        double full = vt_metric_field_complexity(f);
        vt_metric_field_destroy(f);
        struct vt_metric_params mp = vt_params_metric(&r, 0);
        double hist = vt_spectrum_complexity(s, &mp);
        print_message("rings %d telm %g stretch %g: field %.6g histogram %.6g (%+.2e)\n",
                      rings, cases[i].telm, r.stretch, full, hist, hist / full - 1);
        assert_true(full > 0);
        assert_true(fabs(hist / full - 1) <= VT_SPECTRUM_REL_ERROR);
    }
    vt_spectrum_destroy(s);
}

static void test_sphere_matches_field(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(40);
    check_against_field(vol, 1);
    check_against_field(vol, 2);
    vt_volume_destroy(vol);
}

static void test_noisy_trunk_matches_field(void **state)
{
    (void)state;
    struct vt_volume *clean = trunk(0), *noisy = trunk(20);
    check_against_field(clean, 1);
    check_against_field(noisy, 1);
    check_against_field(noisy, 2);
    vt_volume_destroy(clean);
    vt_volume_destroy(noisy);
}

/* The histogram does not depend on the split over threads, bit for bit:
 * counts, keys and the fixed-point sums (a target_tets run solves its TELM
 * from it, and an ulp of TELM is another mesh). */
static void test_threads(void **state)
{
    (void)state;
    struct vt_volume *vol = trunk(20);
    struct vt_spectrum *a = NULL;
    assert_int_equal(vt_spectrum_create(&a, vol, 1, 1), VT_OK);
    const int threads[] = {2, 3, 5};
    for (size_t i = 0; i < sizeof threads / sizeof threads[0]; i++) {
        struct vt_spectrum *b = NULL;
        assert_int_equal(vt_spectrum_create(&b, vol, 1, threads[i]), VT_OK);
        assert_int_equal(a->ncells, b->ncells);
        assert_memory_equal(a->cells, b->cells, (size_t)a->ncells * sizeof *a->cells);
        vt_spectrum_destroy(b);
    }
    vt_spectrum_destroy(a);
    vt_volume_destroy(vol);
}

static void test_file_round_trip(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_spectrum *s = NULL, *t = NULL;
    assert_int_equal(vt_spectrum_create(&s, vol, 2, 1), VT_OK);
    char path[] = "/tmp/vt_spectrum_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    assert_int_equal(vt_spectrum_write(s, path, NULL), VT_OK);
    assert_int_equal(vt_spectrum_read(&t, path, NULL), VT_OK);
    assert_int_equal(t->rings, 2);
    assert_int_equal(t->nx, 30);
    assert_int_equal(t->ncells, s->ncells);
    assert_memory_equal(t->cells, s->cells, (size_t)s->ncells * sizeof *s->cells);
    struct vt_metric_params mp = {
        .telm = 5, .hmin_mm = 0.1, .hmax_mm = 0.5, .stretch = 20};
    assert_true(vt_spectrum_complexity(s, &mp) == vt_spectrum_complexity(t, &mp));
    vt_spectrum_destroy(t);
    t = NULL;
    /* truncated: refused with a reason, nothing returned */
    assert_int_equal(truncate(path, 100), 0); /* the header and part of a cell */
    struct vt_error err = {0};
    assert_int_equal(vt_spectrum_read(&t, path, &err), VT_EFORMAT);
    assert_null(t);
    assert_non_null(strstr(err.msg, "truncated"));
    /* another file entirely */
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    fputs("not a spectrum at all, but long enough to fill a header of the file", f);
    fclose(f);
    assert_int_equal(vt_spectrum_read(&t, path, &err), VT_EFORMAT);
    assert_non_null(strstr(err.msg, "not a spectrum file"));
    unlink(path);
    assert_int_equal(vt_spectrum_read(&t, path, &err), VT_EIO);
    vt_spectrum_destroy(s);
    vt_volume_destroy(vol);
}

/* The solve meets its target on the prediction, and the estimate of a
 * target_tets job is that of the job at the solved TELM. */
static void test_solve(void **state)
{
    (void)state;
    struct vt_volume *vol = trunk(0);
    struct vt_spectrum *s = NULL;
    assert_int_equal(vt_spectrum_create(&s, vol, 1, 2), VT_OK);
    const int targets[] = {2000, 8000, 30000};
    double prev = 1e9;
    for (int i = 0; i < 3; i++) {
        struct vt_params p;
        vt_params_default(&p);
        p.target_tets = targets[i];
        vt_estimate_solve(s, &p);
        assert_true(p.telm < prev); /* more tets, shorter edges */
        prev = p.telm;
        struct vt_estimate e;
        assert_int_equal(vt_estimate_job(s, &p, &e, NULL), VT_OK);
        assert_true(fabs(e.expected_tets / targets[i] - 1) < 0.01);
        assert_true(fabs(e.telm / p.telm - 1) < 1e-3);
        struct vt_params q = p;
        q.target_tets = 0;
        struct vt_estimate e2;
        assert_int_equal(vt_estimate_job(s, &q, &e2, NULL), VT_OK);
        assert_true(fabs(e2.expected_tets / e.expected_tets - 1) < 1e-9);
    }
    /* The TELM does not depend on where the solve starts: the server
     * stores a job with its solved TELM and its automatic sizes resolved,
     * and its worker solves again from those (a TELM off by 1e-6 of
     * itself gave another mesh). */
    struct vt_volume hdr;
    vt_spectrum_grid(s, &hdr);
    for (int iso = 0; iso < 2; iso++)
        for (int i = 0; i < 3; i++) {
            struct vt_params a;
            vt_params_default(&a);
            a.iso = iso;
            a.target_tets = targets[i];
            struct vt_params c = a;
            vt_estimate_solve(s, &a);
            struct vt_params b = a;
            vt_params_resolve(&b, &hdr); /* as stored: hmax, hmin, coarse set */
            vt_estimate_solve(s, &b);
            c.telm = 3 * a.telm; /* another start */
            vt_estimate_solve(s, &c);
            assert_true(fabs(b.telm / a.telm - 1) < 1e-10);
            assert_true(fabs(c.telm / a.telm - 1) < 1e-10);
        }
    /* stages keep their ratios */
    struct vt_params p;
    vt_params_default(&p);
    p.target_tets = 8000;
    p.nstages = 2, p.stages[0] = 2, p.stages[1] = 5;
    vt_estimate_solve(s, &p);
    assert_true(fabs(p.stages[1] / p.stages[0] - 2.5) < 1e-12);
    /* a bad parameter is refused as for any job */
    vt_params_default(&p);
    p.stretch = 0.5;
    struct vt_estimate e;
    struct vt_error err = {0};
    assert_int_equal(vt_estimate_job(s, &p, &e, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "stretch"));
    vt_spectrum_destroy(s);
    vt_volume_destroy(vol);
}

/* A target_tets run ends within 10% of its count, and reports the TELM
 * it chose and the count it predicted. */
static void test_target_run(void **state)
{
    (void)state;
    struct vt_volume *vols[2] = {sphere(40), trunk(10)};
    const int targets[2] = {6000, 4000};
    for (int v = 0; v < 2; v++) {
        struct vt_params p;
        vt_params_default(&p);
        p.target_tets = targets[v];
        p.threads = 2;
        struct vt_mesh *m = NULL;
        struct vt_stats st;
        struct vt_error err = {0};
        assert_int_equal(vt_adapt_run(vols[v], &p, NULL, &m, &st, &err), VT_OK);
        print_message("target %d: %lld tets (TELM %.3f, predicted %.0f, %d stages)\n",
                      targets[v], (long long)st.nt, st.telm, st.predicted_tets,
                      st.nstages);
        assert_true(fabs((double)st.nt / targets[v] - 1) <= 0.10);
        assert_true(st.telm > 0 && st.predicted_tets > 0);
        assert_int_equal(vt_mesh_check(m, NULL), VT_OK);
        for (vt_idx t = 0; t < m->nt; t++)
            assert_true(vt_mesh_tet_volume(m, t) > 0);
        vt_mesh_destroy(m);
        vt_volume_destroy(vols[v]);
    }
}

/* A one-stage job on trunk(10) at 4,000 tets, whose first attempt misses
 * (anisotropic: 4,188 tets after one correction). */
static void missed_target_params(struct vt_params *p)
{
    vt_params_default(p);
    p->target_tets = 4000;
    p->first_stage = 0;
    p->metric_source = VT_METRIC_SOURCE_IMAGE;
    p->threads = 2;
}

/* A run that misses its target restarts its last stage at the corrected
 * TELM: the mesh it hands out is the one a fresh run at that TELM gives,
 * bit for bit (one stage), not the first mesh adapted once more. */
static void test_target_restart(void **state)
{
    (void)state;
    struct vt_volume *vol = trunk(10);
    struct vt_params p;
    missed_target_params(&p);
    struct vt_mesh *m = NULL, *f = NULL;
    struct vt_stats st, sf;
    struct vt_error err = {0};
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &m, &st, &err), VT_OK);
    print_message("target 4000: %lld tets at TELM %.4f after %d stages\n",
                  (long long)st.nt, st.telm, st.nstages);
    /* the case is chosen so that the first run misses and is corrected */
    assert_true(st.nstages >= 2);
    assert_true(fabs((double)st.nt / 4000 - 1) <= 0.10);
    struct vt_params q = p;
    q.target_tets = 0;
    q.telm = st.telm;
    assert_int_equal(vt_adapt_run(vol, &q, NULL, &f, &sf, &err), VT_OK);
    assert_int_equal(sf.nstages, 1);
    assert_int_equal(f->nv, m->nv);
    assert_int_equal(f->nt, m->nt);
    assert_memory_equal(f->xyz, m->xyz, 3 * sizeof(double) * (size_t)m->nv);
    assert_memory_equal(f->tv, m->tv, 4 * sizeof(vt_idx) * (size_t)m->nt);
    vt_mesh_destroy(f);
    vt_mesh_destroy(m);
    vt_volume_destroy(vol);
}

/* The phases reported, in order, and the stage of each INIT. */
struct phases {
    enum vt_phase ph[4096];
    int n;
};

static void record_phase(const struct vt_stats *st, void *user)
{
    struct phases *r = user;
    if (r->n < (int)(sizeof r->ph / sizeof r->ph[0]))
        r->ph[r->n++] = st->phase;
}

/* An anisotropic attempt that certainly misses its target stops once its
 * count is steady, before its shape phase: the next attempt's start comes
 * straight after a coarsening report, where an attempt run to its end
 * reports its last smoothing first.  The count still lands, and the last
 * attempt runs to its end. */
static void test_target_early_stop(void **state)
{
    (void)state;
    struct vt_volume *vol = trunk(10);
    struct vt_params p;
    missed_target_params(&p);
    struct phases *r = calloc(1, sizeof *r);
    assert_non_null(r);
    struct vt_adapt_hooks hooks = {record_phase, r, NULL, NULL};
    struct vt_mesh *m = NULL;
    struct vt_stats st;
    struct vt_error err = {0};
    assert_int_equal(vt_adapt_run(vol, &p, &hooks, &m, &st, &err), VT_OK);
    int inits = 0, cut = 0;
    for (int i = 1; i < r->n; i++)
        if (r->ph[i] == VT_PHASE_INIT) {
            inits++;
            cut += r->ph[i - 1] == VT_PHASE_COARSEN;
        }
    print_message("target 4000: %lld tets, %d attempts, %d stopped early\n",
                  (long long)st.nt, inits + 1, cut);
    assert_true(r->n < (int)(sizeof r->ph / sizeof r->ph[0]));
    assert_true(inits >= 1 && cut >= 1);
    assert_int_equal(r->ph[r->n - 1], VT_PHASE_DONE);
    assert_int_equal(r->ph[r->n - 2], VT_PHASE_SMOOTH);
    assert_true(fabs((double)st.nt / 4000 - 1) <= 0.10);
    assert_int_equal(vt_mesh_check(m, NULL), VT_OK);
    vt_mesh_destroy(m);
    free(r);
    vt_volume_destroy(vol);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_sphere_matches_field),
        cmocka_unit_test(test_noisy_trunk_matches_field),
        cmocka_unit_test(test_threads),
        cmocka_unit_test(test_file_round_trip),
        cmocka_unit_test(test_solve),
        cmocka_unit_test(test_target_run),
        cmocka_unit_test(test_target_restart),
        cmocka_unit_test(test_target_early_stop),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
