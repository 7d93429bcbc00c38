/* Integrated lengths with constant regions skipped (core/edgelength.c): the
 * distance map against a brute-force chessboard distance, and lengths
 * against the plain per-voxel integration of vt_metric_length_field(), and
 * the strides of a field that allows them.
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "edgelength.h"
#include "metric.h"
#include "volume.h"

/* A field of n[0] x n[1] x n[2] voxels holding the unit metric, with
 * nspot voxels (chosen by seed) holding 3 I instead. */
struct spot_field {
    struct vt_volume vol;
    struct vt_metric_field f;
};

static void spot_field_init(struct spot_field *s, const int n[3], const double sp[3],
                            int nspot, unsigned seed)
{
    memset(s, 0, sizeof *s);
    s->vol.nx = n[0], s->vol.ny = n[1], s->vol.nz = n[2];
    memcpy(s->vol.spacing_mm, sp, sizeof s->vol.spacing_mm);
    size_t nv = (size_t)n[0] * n[1] * n[2];
    s->f.vol = &s->vol;
    s->f.m = malloc(6 * nv * sizeof *s->f.m);
    assert_non_null(s->f.m);
    for (size_t v = 0; v < nv; v++) {
        float mv[6] = {1, 0, 0, 1, 0, 1};
        memcpy(&s->f.m[6 * v], mv, sizeof mv);
    }
    srand(seed);
    for (int k = 0; k < nspot; k++) {
        size_t v = (size_t)rand() % nv;
        s->f.m[6 * v] = s->f.m[6 * v + 3] = s->f.m[6 * v + 5] = 3;
    }
}

/* Whether cell (i, j, k) has a corner whose metric differs from another's. */
static bool cell_varies(const struct spot_field *s, int i, int j, int k)
{
    const struct vt_volume *v = &s->vol;
    const float *m0 = &s->f.m[6 * ((size_t)i + (size_t)v->nx * (j + (size_t)v->ny * k))];
    for (int c = 1; c < 8; c++) {
        size_t x = (size_t)i + (c & 1), y = (size_t)j + ((c >> 1) & 1),
               z = (size_t)k + (c >> 2);
        if (memcmp(m0, &s->f.m[6 * (x + v->nx * (y + v->ny * z))], 6 * sizeof(float)))
            return true;
    }
    return false;
}

/* Every cell's distance is the chessboard distance, in cells, to the
 * nearest cell whose metric varies (0 for those), capped at 255. */
static void check_distances(const struct spot_field *s)
{
    struct vt_length_accel a;
    assert_int_equal(vt_length_accel_init(&a, &s->f), VT_OK);
    const int *c = a.c;
    int nvar = 0, *var = malloc(3 * sizeof *var * (size_t)c[0] * c[1] * c[2]);
    assert_non_null(var);
    for (int k = 0; k < c[2]; k++)
        for (int j = 0; j < c[1]; j++)
            for (int i = 0; i < c[0]; i++)
                if (cell_varies(s, i, j, k)) {
                    var[3 * nvar] = i, var[3 * nvar + 1] = j, var[3 * nvar + 2] = k;
                    nvar++;
                }
    for (int k = 0; k < c[2]; k++)
        for (int j = 0; j < c[1]; j++)
            for (int i = 0; i < c[0]; i++) {
                int best = 255;
                for (int q = 0; q < nvar; q++) {
                    int d = abs(var[3 * q] - i);
                    d = abs(var[3 * q + 1] - j) > d ? abs(var[3 * q + 1] - j) : d;
                    d = abs(var[3 * q + 2] - k) > d ? abs(var[3 * q + 2] - k) : d;
                    best = d < best ? d : best;
                }
                int got = a.dist[(size_t)i + (size_t)c[0] * (j + (size_t)c[1] * k)];
                if (got != best)
                    fail_msg("cell %d %d %d: distance %d, expected %d", i, j, k, got,
                             best);
            }
    free(var);
    vt_length_accel_cleanup(&a);
}

static void test_distance_map(void **state)
{
    (void)state;
    struct spot_field s;
    const int n[3] = {23, 17, 13};
    const double sp[3] = {1, 0.7, 1.3};
    spot_field_init(&s, n, sp, 6, 7);
    check_distances(&s);
    free(s.f.m);
    /* a single spot in a corner: distances grow across the whole grid */
    spot_field_init(&s, n, sp, 0, 0);
    s.f.m[0] = 2;
    check_distances(&s);
    free(s.f.m);
    /* the cap: a long grid with its only varying cell at one end */
    const int nl[3] = {300, 2, 2};
    spot_field_init(&s, nl, sp, 0, 0);
    s.f.m[0] = 2;
    check_distances(&s);
    free(s.f.m);
}

/* A segment from a constant region across a one-voxel band: the constant
 * stretches are exact, the band is sampled per voxel, so the length is the
 * per-voxel integration's to rounding. */
static void test_band_crossing(void **state)
{
    (void)state;
    struct spot_field s;
    const int n[3] = {21, 3, 3};
    const double sp[3] = {1, 1, 1};
    spot_field_init(&s, n, sp, 0, 0);
    for (int v = 10; v < 21 * 9; v += 21) {
        float mv[6] = {100, 0, 0, 100, 0, 100};
        memcpy(&s.f.m[6 * v], mv, sizeof mv);
    }
    struct vt_length_accel a;
    assert_int_equal(vt_length_accel_init(&a, &s.f), VT_OK);
    double p[3] = {2, 1, 1}, q[3] = {18, 1, 1}, t = -1;
    double expect = 14 + 2 * 9 / log(10.0);
    assert_true(fabs(vt_length_accel_length(&a, p, q, &t) - expect) < 1e-12);
    assert_true(fabs(t - 0.5) < 1e-12);
    assert_true(fabs(vt_metric_length_field(&s.f, p, q, NULL) - expect) < 1e-12);
    /* inside the constant part only: exactly the constant length */
    double r[3] = {1.25, 0.5, 1.75}, w[3] = {7.5, 1.5, 0.25};
    double e[3] = {w[0] - r[0], w[1] - r[1], w[2] - r[2]};
    assert_true(fabs(vt_length_accel_length(&a, r, w, NULL) -
                     sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])) < 1e-12);
    vt_length_accel_cleanup(&a);
    free(s.f.m);
}

/* Random segments through a field with scattered spots: the accelerated
 * length and the per-voxel one sample different points where the metric
 * varies, so they agree to the discretisation error (worst 0.8% here), not
 * to rounding; a constant stretch taken across a spot is off by far more
 * (10% here). */
static void test_random_segments(void **state)
{
    (void)state;
    struct spot_field s;
    const int n[3] = {24, 24, 24};
    const double sp[3] = {1, 1, 1};
    spot_field_init(&s, n, sp, 40, 3);
    struct vt_length_accel a;
    assert_int_equal(vt_length_accel_init(&a, &s.f), VT_OK);
    double worst = 0;
    for (int k = 0; k < 2000; k++) {
        double p[3], q[3];
        for (int d = 0; d < 3; d++) {
            p[d] = 23.0 * rand() / RAND_MAX;
            q[d] = 23.0 * rand() / RAND_MAX;
        }
        double th = -1, thr = -1;
        double la = vt_length_accel_length(&a, p, q, &th);
        /* either order of the ends: the same walk */
        assert_true(vt_length_accel_length(&a, q, p, &thr) == la);
        assert_true(fabs(th + thr - 1.0) < 1e-15);
        double lf = vt_metric_length_field(&s.f, p, q, NULL);
        if (lf > 0)
            worst = fmax(worst, fabs(la - lf) / lf);
    }
    print_message("worst relative difference %.2e\n", worst);
    assert_true(worst < 2e-2);
    vt_length_accel_cleanup(&a);
    free(s.f.m);
}

/* A 41 x 3 x 3 field of spacing 1 holding (1 + x) I: the point length
 * grows as sqrt(1 + x), steeply near x = 0 and slowly far from it. */
static void ramp_field_init(struct spot_field *s)
{
    const int n[3] = {41, 3, 3};
    const double sp[3] = {1, 1, 1};
    spot_field_init(s, n, sp, 0, 0);
    for (int k = 0; k < 3; k++)
        for (int j = 0; j < 3; j++)
            for (int i = 0; i < 41; i++) {
                float *m = &s->f.m[6 * ((size_t)i + 41 * (j + 3 * (size_t)k))];
                m[0] = m[3] = m[5] = (float)(1 + i);
            }
}

/* Strides (walk_cells 2): where the point lengths at a stride's ends
 * differ by more than 25% the walk measures cell by cell, bit for bit the
 * walk without strides; where they differ less one piece spans two cells,
 * as accurate as the rule of that piece says; either way the length does
 * not depend on the order of the ends. */
static void test_strides(void **state)
{
    (void)state;
    struct spot_field s;
    ramp_field_init(&s);
    struct vt_length_accel a1, a2;
    assert_int_equal(vt_length_accel_init(&a1, &s.f), VT_OK);
    s.f.walk_cells = 2;
    assert_int_equal(vt_length_accel_init(&a2, &s.f), VT_OK);
    assert_int_equal(a1.stride, 1);
    assert_int_equal(a2.stride, 2);
    /* x from 0 to 2: sqrt(3) over two cells, so no stride */
    double p[3] = {0, 1, 1}, q[3] = {2, 1, 1};
    assert_true(vt_length_accel_length(&a2, p, q, NULL) ==
                vt_length_accel_length(&a1, p, q, NULL));
    /* x from 30 to 38: 4 strides of ratio under 1.04 instead of 8 cells */
    double r[3] = {30, 1, 1}, w[3] = {38, 1, 1}, th = -1, thr = -1;
    double l1 = vt_length_accel_length(&a1, r, w, NULL),
           l2 = vt_length_accel_length(&a2, r, w, &th);
    double exact = 2.0 / 3.0 * (pow(39.0, 1.5) - pow(31.0, 1.5));
    print_message("cells %.9f strides %.9f exact %.9f\n", l1, l2, exact);
    /* the geometric mean of a stride over which the length grows by x
     * (linearly) is short by about x^2 / 12 of it: 1.3e-4 at x = 0.04 */
    assert_true(l2 != l1);
    assert_true(fabs(l2 - exact) < 2e-4 * exact);
    assert_true(fabs(l1 - exact) < 1e-4 * exact);
    assert_true(vt_length_accel_length(&a2, w, r, &thr) == l2);
    assert_true(fabs(th + thr - 1.0) < 1e-15);
    /* random segments: the same length either way, and near the cell walk */
    srand(5);
    double worst = 0;
    for (int k = 0; k < 2000; k++) {
        double u[3], v[3];
        for (int d = 0; d < 3; d++) {
            u[d] = (d == 0 ? 40.0 : 2.0) * rand() / RAND_MAX;
            v[d] = (d == 0 ? 40.0 : 2.0) * rand() / RAND_MAX;
        }
        double lu = vt_length_accel_length(&a2, u, v, NULL);
        assert_true(vt_length_accel_length(&a2, v, u, NULL) == lu);
        double lc = vt_length_accel_length(&a1, u, v, NULL);
        if (lc > 0)
            worst = fmax(worst, fabs(lu - lc) / lc);
    }
    /* a stride kept has ends within 25%: short of its integral by at most
     * 0.25^2 / 12 = 0.52% for a linear growth; the cell walk, less */
    print_message("worst relative difference to the cell walk %.2e\n", worst);
    assert_true(worst < 6e-3);
    vt_length_accel_cleanup(&a1);
    vt_length_accel_cleanup(&a2);
    free(s.f.m);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_distance_map),
        cmocka_unit_test(test_band_crossing),
        cmocka_unit_test(test_random_segments),
        cmocka_unit_test(test_strides),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
