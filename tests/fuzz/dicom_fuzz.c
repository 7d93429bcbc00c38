/* libFuzzer target: the DICOM series reader, vt_dicom_read().
 *
 * The reader takes a directory, so an input is a small bundle of files:
 * byte 0 gives their number k = 1 + (byte & 3), then k - 1 little-endian
 * 16-bit lengths, then the files back to back (the last takes the rest).
 * They are written to a fresh directory under /tmp, read, and removed.
 * Properties: a failure carries a non-empty message and leaves *out NULL;
 * a success has at least 2 slices within the voxel limit, positive finite
 * spacing, a finite affine, finite voxels and vmin/vmax equal to their
 * range.  The voxel limit keeps the fuzzer on parsing, not allocation.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "dicom.h"
#include "fuzz_util.h"

#define FUZZ_DICOM_MAX_VOXELS (1 << 18)

static int fuzz_dicom_write(const char *dir, int i, const uint8_t *p, size_t n)
{
    char path[128];
    snprintf(path, sizeof path, "%s/f%d.dcm", dir, i);
    FILE *f = fopen(path, "wb");
    if (!f)
        return -1;
    size_t k = n ? fwrite(p, 1, n, f) : 0;
    return fclose(f) == 0 && k == n ? 0 : -1;
}

static int fuzz_dicom(const uint8_t *data, size_t n)
{
    if (n < 1)
        return 0;
    int k = 1 + (data[0] & 3);
    size_t off = 1 + 2 * (size_t)(k - 1);
    if (n < off)
        return 0;
    char dir[] = "/tmp/vt-dicom-fuzz-XXXXXX";
    if (!mkdtemp(dir))
        return 0;
    for (int i = 0; i < k; i++) {
        size_t len = n - off;
        if (i < k - 1) {
            size_t l = (size_t)data[1 + 2 * i] | (size_t)data[2 + 2 * i] << 8;
            len = l < len ? l : len;
        }
        if (fuzz_dicom_write(dir, i, data + off, len) != 0)
            break;
        off += len;
    }
    struct vt_volume *vol = NULL;
    struct vt_error err;
    struct vt_dicom_info info;
    vt_error_clear(&err);
    struct vt_dicom_opts o = {.max_voxels = FUZZ_DICOM_MAX_VOXELS};
    enum vt_status st = vt_dicom_read(&vol, dir, &o, &info, &err);
    for (int i = 0; i < k; i++) {
        char path[128];
        snprintf(path, sizeof path, "%s/f%d.dcm", dir, i);
        unlink(path);
    }
    rmdir(dir);
    FUZZ_CHECK(info.nlist >= 0 && (info.nlist == 0 || info.list != NULL));
    vt_dicom_info_cleanup(&info);
    if (st != VT_OK) {
        FUZZ_CHECK(vol == NULL);
        FUZZ_CHECK(err.code == st && err.msg[0] != '\0');
        return 0;
    }
    FUZZ_CHECK(vol != NULL);
    FUZZ_CHECK(vol->nx >= 1 && vol->ny >= 1 && vol->nz >= 2);
    int64_t nv = (int64_t)vol->nx * vol->ny * vol->nz;
    FUZZ_CHECK(nv <= FUZZ_DICOM_MAX_VOXELS);
    for (int d = 0; d < 3; d++)
        FUZZ_CHECK(isfinite(vol->spacing_mm[d]) && vol->spacing_mm[d] > 0);
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 4; c++)
            FUZZ_CHECK(isfinite(vol->affine[r][c]));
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
    fuzz_dicom(data, n);
    return 0;
}
#endif
