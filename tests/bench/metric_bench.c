/* Benchmark of the background metric field (Hessian by quadratic fitting +
 * metric per voxel), the per-job hot loop of DESIGN.md sections 2-3.
 *
 * Volumes: the 100^3 sphere phantom, and the 352 x 352 x 70 (1 x 1 x 3 mm)
 * trunk phantom of the paper's size, without noise (piecewise constant up to
 * partial volume: most voxels have a zero Hessian) and with Gaussian noise
 * (every voxel needs its eigen-decomposition: the worst case).  For each:
 * median of 5 runs of vt_metric_field_create with 1 and 2 threads, the
 * Hessian pass alone, the share of voxels at the floor metric 1/hmax^2 I,
 * and memory: the field's 24 bytes/voxel plus scratch, measured as the rise
 * of the peak resident set (VmHWM, reset through /proc/self/clear_refs)
 * during one creation, and the process peak ru_maxrss.  Not a test: it
 * prints a table and never fails on time.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

#include "hessian.h"
#include "metric.h"
#include "phantom.h"
#include "volume.h"

enum { RUNS = 5 };

static double clock_s(clockid_t id)
{
    struct timespec t;
    clock_gettime(id, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double now_s(void)
{
    return clock_s(CLOCK_MONOTONIC);
}

/* CPU time of the process: on a shared machine the single-threaded wall
 * time includes waiting for the core. */
static double cpu_s(void)
{
    return clock_s(CLOCK_PROCESS_CPUTIME_ID);
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return v[n / 2];
}

/* kB from a "Name:   123 kB" line of /proc/self/status; -1 if absent. */
static long status_kb(const char *name)
{
    FILE *f = fopen("/proc/self/status", "r");
    if (!f)
        return -1;
    char line[256];
    long v = -1;
    size_t n = strlen(name);
    while (fgets(line, sizeof line, f))
        if (strncmp(line, name, n) == 0 && line[n] == ':') {
            v = strtol(line + n + 1, NULL, 10);
            break;
        }
    fclose(f);
    return v;
}

static int reset_peak(void)
{
    FILE *f = fopen("/proc/self/clear_refs", "w");
    if (!f)
        return -1;
    int ok = fputs("5", f) >= 0;
    return (fclose(f) == 0 && ok) ? 0 : -1;
}

static void noop_row(void *ctx, int j, int k, const double *const h[6])
{
    (void)j, (void)k;
    *(double *)ctx += h[0][0];
}

static void metric_params_auto(const struct vt_volume *vol, struct vt_metric_params *mp)
{
    double smin = fmin(vol->spacing_mm[0], fmin(vol->spacing_mm[1], vol->spacing_mm[2]));
    double hi[3] = {(vol->nx - 1) * vol->spacing_mm[0],
                    (vol->ny - 1) * vol->spacing_mm[1],
                    (vol->nz - 1) * vol->spacing_mm[2]};
    /* The automatic sizes of params.h: hmin = spacing/10, hmax = extent/6. */
    mp->telm = 5;
    mp->hmin_mm = smin / 10;
    mp->hmax_mm = fmax(hi[0], fmax(hi[1], hi[2])) / 6;
    mp->stretch = 20;
}

static int bench_volume(const char *name, const struct vt_volume *vol, int rings)
{
    struct vt_metric_params mp;
    metric_params_auto(vol, &mp);
    size_t nv = (size_t)vol->nx * vol->ny * vol->nz;
    double t1[RUNS], c1[RUNS], t2[RUNS], th[RUNS];
    struct vt_metric_field *f = NULL;
    long hwm_rise = -1;
    for (int r = 0; r < RUNS; r++) {
        long rss0 = -1;
        if (r == 0 && reset_peak() == 0)
            rss0 = status_kb("VmRSS");
        double t0 = now_s(), u0 = cpu_s();
        if (vt_metric_field_create(&f, vol, rings, &mp, 1) != VT_OK) {
            fprintf(stderr, "%s: field creation failed\n", name);
            return 1;
        }
        t1[r] = now_s() - t0;
        c1[r] = cpu_s() - u0;
        if (rss0 >= 0)
            hwm_rise = status_kb("VmHWM") - rss0;
        if (r < RUNS - 1)
            vt_metric_field_destroy(f);
    }
    size_t floor_count = 0;
    float lo = (float)(1.0 / (mp.hmax_mm * mp.hmax_mm));
    for (size_t v = 0; v < nv; v++) {
        const float *m = f->m + 6 * v;
        floor_count +=
            m[0] == lo && m[3] == lo && m[5] == lo && m[1] == 0 && m[2] == 0 && m[4] == 0;
    }
    long hwm_rise2 = -1;
    for (int r = 0; r < RUNS; r++) {
        struct vt_metric_field *g = NULL;
        long rss0 = -1;
        if (r == 0 && reset_peak() == 0)
            rss0 = status_kb("VmRSS");
        double t0 = now_s();
        if (vt_metric_field_create(&g, vol, rings, &mp, 2) != VT_OK)
            return 1;
        t2[r] = now_s() - t0;
        if (rss0 >= 0)
            hwm_rise2 = status_kb("VmHWM") - rss0;
        if (r == 0 && memcmp(g->m, f->m, nv * 6 * sizeof(float)) != 0)
            printf("  !! %s: 2-thread field differs from 1-thread field\n", name);
        vt_metric_field_destroy(g);
    }
    vt_metric_field_destroy(f);
    struct vt_hessian_plan *plan = NULL;
    if (vt_hessian_plan_create(&plan, vol->nx, vol->ny, vol->nz, vol->spacing_mm, rings))
        return 1;
    double sink = 0;
    for (int r = 0; r < RUNS; r++) {
        double t0 = now_s();
        if (vt_hessian_grid_rows(plan, vol->data, vol->vmin, 1.0, 0, vol->nz, noop_row,
                                 &sink))
            return 1;
        th[r] = now_s() - t0;
    }
    size_t scratch = vt_hessian_scratch_bytes(plan);
    vt_hessian_plan_destroy(plan);
    double m1 = median(t1, RUNS), mc = median(c1, RUNS), m2 = median(t2, RUNS),
           mh = median(th, RUNS);
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    printf(
        "%-22s %d %5.2fM %7.3f %7.3f %7.3f %7.3f %7.1f %6.1f %6.1f %6.1f %6.1f %8.0f\n",
        name, rings, nv / 1e6, m1, mc, m2, mh, 1e9 * m1 / nv, 100.0 * floor_count / nv,
        24.0 + (double)scratch / nv, hwm_rise >= 0 ? 1024.0 * hwm_rise / nv : NAN,
        hwm_rise2 >= 0 ? 1024.0 * hwm_rise2 / nv : NAN, ru.ru_maxrss / 1024.0);
    (void)sink;
    return 0;
}

int main(void)
{
    printf(
        "metric field: Hessian (quadratic fit) + metric per voxel, median of %d runs\n",
        RUNS);
    printf("telm 5, stretch 20, hmin = spacing/10, hmax = extent/6\n\n");
    printf("%-22s %s %6s %7s %7s %7s %7s %7s %6s %6s %6s %6s %8s\n", "volume", "r",
           "voxels", "1thr s", "1thr cpu", "2thr s", "hess s", "ns/vox", "floor%",
           "B/vox", "HWM1 B", "HWM2 B", "maxrss MB");
    int rc = 0;
    struct vt_volume *sphere = NULL;
    struct vt_phantom_sphere_params sp;
    vt_phantom_sphere_defaults(&sp);
    if (vt_phantom_sphere(&sphere, &sp, NULL) != VT_OK) {
        fprintf(stderr, "sphere phantom failed\n");
        return 1;
    }
    for (int rings = 1; rings <= 2; rings++)
        rc |= bench_volume("sphere 100^3", sphere, rings);
    vt_volume_destroy(sphere);
    for (int noisy = 0; noisy <= 1; noisy++) {
        struct vt_phantom_trunk_params tp;
        vt_phantom_trunk_defaults(&tp, 352, 352, 70, NULL);
        tp.noise_sigma = noisy ? 20.0 : 0.0;
        struct vt_volume *trunk = NULL;
        if (vt_phantom_trunk(&trunk, NULL, &tp, NULL) != VT_OK) {
            fprintf(stderr, "trunk phantom failed\n");
            return 1;
        }
        for (int rings = 1; rings <= 2; rings++)
            rc |= bench_volume(noisy ? "trunk 352x352x70 noisy" : "trunk 352x352x70",
                               trunk, rings);
        vt_volume_destroy(trunk);
    }
    printf(
        "\n1thr cpu: process CPU time of the 1-thread run (the machine may be shared).\n"
        "hess s: Hessian pass alone (1 thread).  floor%%: voxels at 1/hmax^2 I.\n"
        "B/vox: field 24 B + one thread's scratch, per voxel; HWM1/HWM2 B: measured\n"
        "rise of the peak RSS per voxel during one creation with 1 / 2 threads.\n");
    return rc;
}
