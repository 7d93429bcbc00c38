/* Benchmark (not a test): time to read the volumes of the paper's cases
 * with vt_volume_read (header validation, decompression, conversion to
 * float, NaN scan), .nii and .nii.gz, median of 5 runs, and the peak RSS. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include "phantom.h"
#include "volume.h"

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void bench(const char *name, const struct vt_volume *vol, const char *dir)
{
    static const char *const ext[] = {"nii", "nii.gz"};
    for (int e = 0; e < 2; e++) {
        char path[512];
        snprintf(path, sizeof path, "%s/%s.%s", dir, name, ext[e]);
        struct vt_error err = {0};
        if (vt_volume_write(vol, path, &err) != VT_OK) {
            fprintf(stderr, "%s: %s\n", path, err.msg);
            return;
        }
        double t[5];
        for (int r = 0; r < 5; r++) {
            struct vt_volume *in = NULL;
            double t0 = now();
            if (vt_volume_read(&in, path, NULL, &err) != VT_OK) {
                fprintf(stderr, "%s: %s\n", path, err.msg);
                return;
            }
            t[r] = now() - t0;
            vt_volume_destroy(in);
        }
        qsort(t, 5, sizeof t[0], cmp);
        struct rusage ru;
        getrusage(RUSAGE_SELF, &ru);
        printf("%-24s %-7s %4d x %4d x %4d %10.1f Mvox %8.3f s %8.0f MB\n", name, ext[e],
               vol->nx, vol->ny, vol->nz, (double)vol->nx * vol->ny * vol->nz / 1e6, t[2],
               ru.ru_maxrss / 1024.0);
        unlink(path);
    }
}

int main(void)
{
    char dir[] = "/tmp/voxtet-read-bench-XXXXXX";
    if (!mkdtemp(dir)) {
        perror("mkdtemp");
        return 1;
    }
    printf("reading volumes with vt_volume_read (median of 5 runs, release build)\n");
    printf("%-24s %-7s %18s %15s %10s %11s\n", "volume", "file", "dims", "voxels", "read",
           "peak RSS");
    struct vt_phantom_sphere_params sp;
    vt_phantom_sphere_defaults(&sp);
    struct vt_volume *vol = NULL;
    if (vt_phantom_sphere(&vol, &sp, NULL) == VT_OK)
        bench("sphere 100^3", vol, dir);
    vt_volume_destroy(vol);
    struct vt_phantom_trunk_params tp;
    vt_phantom_trunk_defaults(&tp, 352, 352, 70, NULL);
    vol = NULL;
    if (vt_phantom_trunk(&vol, NULL, &tp, NULL) == VT_OK)
        bench("trunk 352x352x70", vol, dir);
    vt_volume_destroy(vol);
    rmdir(dir);
    return 0;
}
