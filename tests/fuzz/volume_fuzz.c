/* libFuzzer target: the NIfTI-1/2 reader, vt_volume_read().
 *
 * The input is the whole file (plain or gzip: the reader goes through
 * gzopen, which reads both), handed over as a memfd.  The reader is the
 * first thing an uploaded volume meets, so besides "no crash, no leak, no
 * undefined behaviour" the target checks what a caller relies on: a
 * failure carries a non-empty message and leaves *out NULL; a success has
 * dims >= 1 within the voxel limit, positive finite spacing, finite voxels
 * and vmin <= vmax equal to the data's range.  The voxel limit is the one a
 * server would configure, so the fuzzer explores parsing, not allocation.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <unistd.h>

#include "fuzz_util.h"
#include "volume.h"

#define FUZZ_MAX_VOXELS (1 << 18)

static int fuzz_volume(const uint8_t *data, size_t n)
{
    char path[64];
    int fd = fuzz_memfile(data, n, path);
    if (fd < 0)
        return 0;
    struct vt_volume *vol = NULL;
    struct vt_error err;
    vt_error_clear(&err);
    struct vt_volume_read_opts o = {.t_index = 0, .max_voxels = FUZZ_MAX_VOXELS};
    /* Half of the inputs also take a volume of a 4D file. */
    if (n > 0 && (data[n - 1] & 1)) {
        o.allow_4d = true;
        o.t_index = data[n - 1] >> 5;
    }
    enum vt_status st = vt_volume_read(&vol, path, &o, &err);
    close(fd);
    if (st != VT_OK) {
        FUZZ_CHECK(vol == NULL);
        FUZZ_CHECK(err.code == st && err.msg[0] != '\0');
        FUZZ_CHECK(strlen(err.msg) < sizeof err.msg);
        return 0;
    }
    FUZZ_CHECK(vol != NULL);
    FUZZ_CHECK(vol->nx >= 1 && vol->ny >= 1 && vol->nz >= 1);
    int64_t nv = (int64_t)vol->nx * vol->ny * vol->nz;
    FUZZ_CHECK(nv <= FUZZ_MAX_VOXELS);
    for (int d = 0; d < 3; d++)
        FUZZ_CHECK(isfinite(vol->spacing_mm[d]) && vol->spacing_mm[d] > 0);
    float lo = INFINITY, hi = -INFINITY;
    for (int64_t i = 0; i < nv; i++) {
        FUZZ_CHECK(isfinite(vol->data[i]));
        lo = fminf(lo, vol->data[i]);
        hi = fmaxf(hi, vol->data[i]);
    }
    FUZZ_CHECK(vol->vmin == lo && vol->vmax == hi);
    vt_volume_destroy(vol);
    return 1;
}

#ifndef FUZZ_NO_ENTRY
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n)
{
    fuzz_volume(data, n);
    return 0;
}
#endif
