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
    fprintf(f, "usage: voxtet metric IN.nii[.gz] -o OUT.mesh [--telm 5] [--stretch S] "
               "[--hmin H]\n         [--hmax H] [--iso] [--hessian-rings 1|2] "
               "[--threads N]\n");
}

int srv_cmd_metric(int argc, char **argv)
{
    const char *in = NULL, *out = NULL;
    struct vt_params p;
    vt_params_default(&p);
    for (int i = 1; i < argc; i++) {
        int r = srv_cli_param(&p, argc, argv, &i);
        if (r < 0)
            return 2;
        if (r > 0)
            continue;
        if (!strcmp(argv[i], "-o") && i + 1 < argc) {
            out = argv[++i];
        } else if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) {
            usage(stdout);
            return 0;
        } else if (argv[i][0] == '-' || in) {
            fprintf(stderr, "voxtet metric: unexpected argument '%s'\n", argv[i]);
            usage(stderr);
            return 2;
        } else {
            in = argv[i];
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
    if (vt_volume_read(&vol, in, NULL, &err) != VT_OK) {
        fprintf(stderr, "voxtet metric: %s: %s\n", in, err.msg);
        return 1;
    }
    vt_params_resolve(&p, vol);
    struct vt_metric_params mp = {p.telm, p.hmin_mm, p.hmax_mm, p.stretch};
    double hi[3];
    int n[3] = {vol->nx, vol->ny, vol->nz};
    vt_volume_box(vol, hi);
    if (vt_metric_field_create(&field, vol, p.hessian_rings, &mp, p.threads) != VT_OK ||
        vt_mesh_grid(&m, hi, n) != VT_OK) {
        fprintf(stderr, "voxtet metric: cannot build the dual mesh and metric (volume "
                        "too small or out of memory)\n");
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
