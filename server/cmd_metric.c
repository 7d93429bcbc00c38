/* voxtet metric: the dual mesh of a volume with its image metric, as
 * .mesh + .sol (what another remesher needs to adapt to the same metric),
 * or any other output format. */
#include <stdio.h>
#include <string.h>

#include "adapt.h"
#include "cmd_util.h"
#include "commands.h"
#include "output.h"
#include "volume.h"

static void usage(FILE *f)
{
    fprintf(f, "usage: voxtet metric IN.nii[.gz]|DICOM_DIR/ [--series UID] -o OUT.mesh "
               "[--telm 5] [--stretch S] "
               "[--hmin H]\n         [--hmax H] [--iso] [--hessian-rings 1|2] "
               "[--threads N]\n");
}

int srv_cmd_metric(int argc, char **argv)
{
    const char *in = NULL, *out = NULL, *series = NULL;
    struct vt_params p;
    srv_cli_params_default(&p);
    for (int i = 1; i < argc; i++) {
        int r = srv_cli_param(&p, argc, argv, &i);
        if (r < 0)
            return 2;
        if (r > 0)
            continue;
        if (!strcmp(argv[i], "-o") && i + 1 < argc) {
            out = argv[++i];
        } else if (!strcmp(argv[i], "--series") && i + 1 < argc) {
            series = argv[++i];
        } else {
            int a = srv_cli_positional("metric", argv[i], &in);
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
    struct vt_error err = {0};
    if (vt_params_validate(&p, &err) != VT_OK) {
        fprintf(stderr, "voxtet metric: %s\n", err.msg);
        return 2;
    }
    struct vt_volume *vol = NULL;
    struct vt_metric_field *field = NULL;
    struct vt_mesh *m = NULL;
    int rc = 1;
    if (!srv_cli_image_field("metric", in, series, &p, &vol, &field))
        return 1;
    double hi[3];
    int n[3] = {vol->nx, vol->ny, vol->nz};
    vt_volume_box(vol, hi);
    if (vt_mesh_grid(&m, hi, n) != VT_OK) {
        fprintf(stderr, "voxtet metric: cannot build the dual mesh (volume too small or "
                        "out of memory)\n");
        goto done;
    }
    for (vt_idx v = 0; v < m->nv; v++) {
        vt_metric_field_sample(field, &m->xyz[3 * v], &m->met[6 * v]);
        m->val[v] = vt_volume_sample(vol, &m->xyz[3 * v]);
    }
    if (vt_output_write(out, m, vol, &err) != VT_OK) {
        fprintf(stderr, "voxtet metric: %s\n", err.msg);
        goto done;
    }
    rc = 0;
done:
    vt_mesh_destroy(m);
    vt_metric_field_destroy(field);
    vt_volume_destroy(vol);
    return rc;
}
