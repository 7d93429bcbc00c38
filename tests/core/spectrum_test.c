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
#include "eigen.h"
#include "estimate.h"
#include "hessian.h"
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
    assert_int_equal(vt_spectrum_create(&s, vol, rings, 2, true), VT_OK);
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
 * counts, keys and the fixed-point sums, and the resolved sizes (a
 * target_tets run solves its TELM from them, and an ulp of TELM is another
 * mesh). */
static void test_threads(void **state)
{
    (void)state;
    struct vt_volume *vol = trunk(20);
    struct vt_spectrum *a = NULL;
    assert_int_equal(vt_spectrum_create(&a, vol, 1, 1, true), VT_OK);
    const int threads[] = {2, 3, 5};
    for (size_t i = 0; i < sizeof threads / sizeof threads[0]; i++) {
        struct vt_spectrum *b = NULL;
        assert_int_equal(vt_spectrum_create(&b, vol, 1, threads[i], true), VT_OK);
        assert_int_equal(a->ncells, b->ncells);
        assert_memory_equal(a->cells, b->cells, (size_t)a->ncells * sizeof *a->cells);
        assert_int_equal(a->nres, b->nres);
        assert_memory_equal(a->res, b->res,
                            (size_t)VT_SPECTRUM_NTAU * (size_t)a->nres * sizeof *a->res);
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
    assert_int_equal(vt_spectrum_create(&s, vol, 2, 1, true), VT_OK);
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
    assert_int_equal(t->nres, s->nres);
    assert_memory_equal(t->res, s->res,
                        (size_t)VT_SPECTRUM_NTAU * (size_t)s->nres * sizeof *s->res);
    assert_true(vt_spectrum_resolved(s, &mp) > 0);
    assert_true(vt_spectrum_resolved(s, &mp) == vt_spectrum_resolved(t, &mp));
    vt_spectrum_destroy(t);
    t = NULL;
    /* without the sizes: the histogram alone, and no resolved complexity */
    struct vt_spectrum *u = NULL;
    assert_int_equal(vt_spectrum_create(&u, vol, 2, 1, false), VT_OK);
    assert_null(u->res);
    assert_memory_equal(u->cells, s->cells, (size_t)s->ncells * sizeof *s->cells);
    assert_int_equal(vt_spectrum_write(u, path, NULL), VT_OK);
    vt_spectrum_destroy(u);
    assert_int_equal(vt_spectrum_read(&t, path, NULL), VT_OK);
    assert_null(t->res);
    assert_true(vt_spectrum_resolved(t, &mp) == 0);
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
    assert_int_equal(vt_spectrum_create(&s, vol, 1, 2, true), VT_OK);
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

/* ---- the resolved isotropic sizes against their definition ---- */

/* The summed-area table of g = sqrt(largest |eigenvalue|) of vol's
 * Hessian (0 at or under g_floor), (nx + 1) (ny + 1) (nz + 1) values. */
static double *g_sat(const struct vt_volume *vol, int rings, double g_floor)
{
    int nx = vol->nx, ny = vol->ny, nz = vol->nz;
    int64_t sy = nx + 1, sz = (int64_t)(nx + 1) * (ny + 1);
    double *h = malloc((size_t)nx * ny * nz * 6 * sizeof *h);
    double *sat = calloc((size_t)sz * (nz + 1), sizeof *sat);
    assert_non_null(h);
    assert_non_null(sat);
    assert_int_equal(vt_hessian_volume(vol, rings, h), VT_OK);
    for (int k = 0; k < nz; k++)
        for (int j = 0; j < ny; j++)
            for (int i = 0; i < nx; i++) {
                struct vt_sym3_spectrum e;
                vt_sym3_spectrum(&h[6 * (((int64_t)k * ny + j) * nx + i)], &e);
                double m = fmax(fabs(e.w[0]), fmax(fabs(e.w[1]), fabs(e.w[2])));
                int64_t at = (i + 1) + (j + 1) * sy + (k + 1) * sz;
                sat[at] = (m > g_floor ? sqrt(m) : 0) + sat[at - 1] + sat[at - sy] +
                          sat[at - sz] - sat[at - 1 - sy] - sat[at - 1 - sz] -
                          sat[at - sy - sz] + sat[at - 1 - sy - sz];
            }
    free(h);
    return sat;
}

/* The box of voxel at with half-widths r (clipped to the grid): the mean
 * of g over it, from its summed-area table. */
static double box_mean(const double *sat, const int n[3], const int at[3], const int r[3])
{
    int lo[3], hi[3];
    for (int d = 0; d < 3; d++) {
        lo[d] = at[d] - r[d] < 0 ? 0 : at[d] - r[d];
        hi[d] = at[d] + r[d] + 1 > n[d] ? n[d] : at[d] + r[d] + 1;
    }
    int64_t stride[3] = {1, n[0] + 1, (int64_t)(n[0] + 1) * (n[1] + 1)};
    double sum = 0;
    for (int c = 0; c < 8; c++) {
        int64_t idx = 0;
        int lows = 0;
        for (int d = 0; d < 3; d++) {
            bool high = c >> d & 1;
            idx += (high ? hi[d] : lo[d]) * stride[d];
            lows += !high;
        }
        sum += (lows % 2 ? -1 : 1) * sat[idx];
    }
    return sum / ((double)(hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]));
}

/* The size resolved at voxel at, from the definition (spectrum.h) by
 * brute force: every box (half-widths floor(side / 2 spacing), clipped to
 * the grid, for sides growing 64 an octave) until phi, its side times the
 * mean of g, reaches tau; the size is the side interpolated linearly in
 * phi between that box and the one before (from 0 under the smallest;
 * beyond the grid's box, g taken constant). */
static double resolved_len(const double *sat, const struct vt_volume *vol,
                           const int at[3], double tau)
{
    const double *sp = vol->spacing_mm;
    const int n[3] = {vol->nx, vol->ny, vol->nz};
    double smin = fmin(sp[0], fmin(sp[1], sp[2]));
    double prev_side = 0, prev_phi = 0;
    int prev_r[3] = {-1, -1, -1};
    for (int q = 0;; q++) {
        double want = smin * exp2(q / 64.0), box = 1;
        int r[3];
        bool all = true;
        for (int d = 0; d < 3; d++) {
            int h = (int)floor(want / (2 * sp[d]));
            r[d] = h < n[d] - 1 ? h : n[d] - 1;
            all = all && r[d] >= n[d] - 1;
            box *= (2 * r[d] + 1) * sp[d];
        }
        if (!all && memcmp(r, prev_r, sizeof r) == 0)
            continue; /* the same box */
        memcpy(prev_r, r, sizeof r);
        double side = cbrt(box), mean = box_mean(sat, n, at, r), phi = side * mean;
        if (phi >= tau)
            return prev_side + (tau - prev_phi) / (phi - prev_phi) * (side - prev_side);
        if (all)
            return mean > 0 ? tau / mean : INFINITY;
        prev_side = side, prev_phi = phi;
    }
}

/* The resolved complexity from its definition: the sum over the voxels of
 * the resolved sizes' densities, clamped to [hmin, hmax]. */
static double resolved_by_definition(const struct vt_volume *vol, int rings,
                                     const struct vt_metric_params *mp, double g_floor)
{
    double *sat = g_sat(vol, rings, g_floor);
    double tau = mp->telm / sqrt(VT_METRIC_SCALE), total = 0;
    double lo = 1 / (mp->hmax_mm * mp->hmax_mm * mp->hmax_mm),
           hi = 1 / (mp->hmin_mm * mp->hmin_mm * mp->hmin_mm);
    for (int k = 0; k < vol->nz; k++)
        for (int j = 0; j < vol->ny; j++)
            for (int i = 0; i < vol->nx; i++) {
                double len = resolved_len(sat, vol, (const int[3]){i, j, k}, tau);
                total += fmin(fmax(1 / (len * len * len), lo), hi);
            }
    free(sat);
    return total * vol->spacing_mm[0] * vol->spacing_mm[1] * vol->spacing_mm[2];
}

/* The resolved complexity from the spectrum's table against the one from
 * the definition: on TELMs of the tau grid and between them, clamps on
 * and off, clean and noisy phantoms; and on a smooth field (a quadratic,
 * g constant) it is the isotropic complexity itself. */
static void test_sizes_match_definition(void **state)
{
    (void)state;
    struct vt_volume *vols[2] = {sphere(24), trunk(20)};
    for (int v = 0; v < 2; v++) {
        struct vt_spectrum *s = NULL;
        assert_int_equal(vt_spectrum_create(&s, vols[v], 2, 2, true), VT_OK);
        double hi[3];
        vt_volume_box(vols[v], hi);
        double ext = fmax(hi[0], fmax(hi[1], hi[2]));
        double smin = fmin(vols[v]->spacing_mm[0],
                           fmin(vols[v]->spacing_mm[1], vols[v]->spacing_mm[2]));
        const double telms[] = {2.0, 5.0, 8.0, 12.7};
        for (size_t i = 0; i < sizeof telms / sizeof telms[0]; i++)
            for (int clamp = 0; clamp < 2; clamp++) {
                struct vt_metric_params mp = {.telm = telms[i],
                                              .hmin_mm = clamp ? 2 * smin : 1e-3 * smin,
                                              .hmax_mm = clamp ? ext / 6 : 1e3 * ext,
                                              .stretch = 1};
                double table = vt_spectrum_resolved(s, &mp);
                double def = resolved_by_definition(vols[v], 2, &mp, s->floor);
                double full = vt_spectrum_complexity(s, &mp);
                print_message("%s telm %g clamps %d: definition %.6g table %.6g (%+.2e), "
                              "complexity %.6g\n",
                              v ? "trunk" : "sphere", telms[i], clamp, def, table,
                              table / def - 1, full);
                assert_true(def > 0);
                assert_true(fabs(table / def - 1) <= VT_SPECTRUM_SIZES_REL_ERROR);
            }
        vt_spectrum_destroy(s);
    }
    vt_volume_destroy(vols[0]);
    vt_volume_destroy(vols[1]);
    /* a quadratic: H constant, so g is, and every size is 1 / ell */
    struct vt_volume *q = NULL;
    assert_int_equal(vt_volume_create(&q, 20, 20, 20, (const double[3]){1, 1, 1}), VT_OK);
    for (int k = 0; k < 20; k++)
        for (int j = 0; j < 20; j++)
            for (int i = 0; i < 20; i++)
                q->data[(k * 20 + j) * 20 + i] =
                    (float)(i * i + 0.5 * j * j + 0.25 * k * k);
    vt_volume_update_range(q);
    struct vt_spectrum *s = NULL;
    assert_int_equal(vt_spectrum_create(&s, q, 2, 2, true), VT_OK);
    struct vt_metric_params mp = {
        .telm = 5, .hmin_mm = 1e-3, .hmax_mm = 1e3, .stretch = 1};
    double table = vt_spectrum_resolved(s, &mp), full = vt_spectrum_complexity(s, &mp);
    print_message("quadratic: table %.6g complexity %.6g (%+.2e)\n", table, full,
                  table / full - 1);
    assert_true(fabs(table / full - 1) <= VT_SPECTRUM_SIZES_REL_ERROR);
    vt_spectrum_destroy(s);
    vt_volume_destroy(q);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_sphere_matches_field),
        cmocka_unit_test(test_noisy_trunk_matches_field),
        cmocka_unit_test(test_threads),
        cmocka_unit_test(test_file_round_trip),
        cmocka_unit_test(test_sizes_match_definition),
        cmocka_unit_test(test_solve),
        cmocka_unit_test(test_target_run),
        cmocka_unit_test(test_target_restart),
        cmocka_unit_test(test_target_early_stop),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
