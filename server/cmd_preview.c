/* voxtet preview: the paper's Figure 10, a cut of the mesh over the image. */
#include <stdio.h>
#include <string.h>

#include "cmd_util.h"
#include "commands.h"
#include "meshio.h"
#include "output.h"
#include "preview.h"

static void usage(FILE *f)
{
    fprintf(
        f, "usage: voxtet preview MESH.{vtu,msh,mesh} --volume IN.nii.gz [--axis x|y|z]\n"
           "         [--at 0.5] [--colour plain|quality|nonconformity] [--width 1024]\n"
           "         [-o slice.png]\n");
}

int srv_cmd_preview(int argc, char **argv)
{
    const char *in = NULL, *volpath = NULL, *out = "slice.png";
    struct vt_preview_opts o = {2, 0.5, 1024, VT_PREVIEW_PLAIN, NULL};
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--volume") && i + 1 < argc) {
            volpath = argv[++i];
        } else if (!strcmp(argv[i], "-o") && i + 1 < argc) {
            out = argv[++i];
        } else if (!strcmp(argv[i], "--axis") && i + 1 < argc) {
            const char *a = argv[++i];
            o.axis = !strcmp(a, "x") ? 0 : !strcmp(a, "y") ? 1 : !strcmp(a, "z") ? 2 : -1;
            if (o.axis < 0) {
                fprintf(stderr, "voxtet preview: --axis is x, y or z\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--at") && i + 1 < argc) {
            if (!srv_parse_double(argv[++i], &o.at) || o.at < 0 || o.at > 1) {
                fprintf(stderr, "voxtet preview: --at needs a fraction in [0, 1]\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--width") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &o.width_px) || o.width_px < 16 ||
                o.width_px > 8192) {
                fprintf(stderr, "voxtet preview: --width needs 16 to 8192 pixels\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--colour") && i + 1 < argc) {
            const char *c = argv[++i];
            o.colour = !strcmp(c, "plain")           ? VT_PREVIEW_PLAIN
                       : !strcmp(c, "quality")       ? VT_PREVIEW_QUALITY
                       : !strcmp(c, "nonconformity") ? VT_PREVIEW_NONCONF
                                                     : -1;
            if (o.colour < 0) {
                fprintf(stderr, "voxtet preview: --colour is plain, quality or "
                                "nonconformity\n");
                return 2;
            }
        } else {
            int a = srv_cli_positional("preview", argv[i], &in);
            if (a != SRV_ARG_OK) {
                usage(a == SRV_ARG_HELP ? stdout : stderr);
                return a == SRV_ARG_HELP ? 0 : 2;
            }
        }
    }
    if (!in || !volpath) {
        usage(stderr);
        return 2;
    }
    struct vt_error err = {0};
    struct vt_mesh *m = NULL;
    struct vt_volume *vol = NULL;
    double shift[3];
    int rc = 1;
    if (vt_meshio_read(in, &m, shift, &err) != VT_OK) {
        fprintf(stderr, "voxtet preview: %s\n", err.msg);
        return 1;
    }
    if (vt_volume_read(&vol, volpath, NULL, &err) != VT_OK) {
        fprintf(stderr, "voxtet preview: %s: %s\n", volpath, err.msg);
        goto done;
    }
    if (vt_mesh_to_image_frame(m, vol, shift) != VT_OK) {
        fprintf(stderr, "voxtet preview: the volume's affine is singular\n");
        goto done;
    }
    if (vt_preview_write(out, m, vol, &o, &err) != VT_OK) {
        fprintf(stderr, "voxtet preview: %s\n", err.msg);
        goto done;
    }
    rc = 0;
done:
    vt_volume_destroy(vol);
    vt_mesh_destroy(m);
    return rc;
}
