/* voxtet convert: a volume (NIfTI, or a directory of DICOM files) written
 * as NIfTI-1 float32 with its affine, which is exactly what the server
 * stores for a DICOM upload: geometry and intensities, nothing else of the
 * DICOM header. */
#include <stdio.h>
#include <string.h>

#include "cmd_util.h"
#include "commands.h"
#include "volume.h"

static void usage(FILE *f)
{
    fprintf(f, "usage: voxtet convert IN.nii[.gz]|DICOM_DIR/ -o OUT.nii[.gz] "
               "[--series UID]\n");
}

int srv_cmd_convert(int argc, char **argv)
{
    const char *in = NULL, *out = NULL, *series = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-o") && i + 1 < argc) {
            out = argv[++i];
        } else if (!strcmp(argv[i], "--series") && i + 1 < argc) {
            series = argv[++i];
        } else {
            int a = srv_cli_positional("convert", argv[i], &in);
            if (a != SRV_ARG_OK) {
                usage(a == SRV_ARG_HELP ? stdout : stderr);
                return a == SRV_ARG_HELP ? 0 : 2;
            }
        }
    }
    if (!in || !out) {
        usage(stderr);
        return 2;
    }
    struct vt_volume *vol = NULL;
    if (!srv_cli_read_volume("convert", in, series, NULL, &vol))
        return 1;
    struct vt_error err = {0};
    int rc = 0;
    if (vt_volume_write(vol, out, &err) != VT_OK) {
        fprintf(stderr, "voxtet convert: %s\n", err.msg);
        rc = 1;
    } else {
        printf("wrote %s: %dx%dx%d voxels, spacing %g x %g x %g mm\n", out, vol->nx,
               vol->ny, vol->nz, vol->spacing_mm[0], vol->spacing_mm[1],
               vol->spacing_mm[2]);
    }
    vt_volume_destroy(vol);
    return rc;
}
