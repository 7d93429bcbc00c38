/* voxtet stats: the statistics of DESIGN.md section 6 for a mesh file, as
 * JSON.  Edge lengths are integrated against a background: the image metric
 * of --volume (with the metric parameters given), or else the metric the
 * mesh carries at its vertices, resampled on a grid (background.h). */
#include <stdio.h>
#include <string.h>

#include "adapt.h"
#include "background.h"
#include "cmd_util.h"
#include "commands.h"
#include "meshio.h"
#include "output.h"
#include "paramjson.h"

static void usage(FILE *f)
{
    fprintf(
        f, "usage: voxtet stats MESH.{vtu,msh,mesh} [--volume IN.nii.gz [--telm T ...]]\n"
           "         [--grid N]\n");
}

int srv_cmd_stats(int argc, char **argv)
{
    const char *in = NULL, *volpath = NULL;
    int grid = 128;
    struct vt_params p;
    srv_cli_params_default(&p);
    for (int i = 1; i < argc; i++) {
        int r = srv_cli_param(&p, argc, argv, &i);
        if (r < 0)
            return 2;
        if (r > 0)
            continue;
        if (!strcmp(argv[i], "--volume") && i + 1 < argc) {
            volpath = argv[++i];
        } else if (!strcmp(argv[i], "--grid") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &grid) || grid < 2 || grid > 1024) {
                fprintf(stderr, "voxtet stats: --grid needs an integer from 2 to 1024\n");
                return 2;
            }
        } else {
            int a = srv_cli_positional("stats", argv[i], &in);
            if (a != SRV_ARG_OK) {
                usage(a == SRV_ARG_HELP ? stdout : stderr);
                return a == SRV_ARG_HELP ? 0 : 2;
            }
        }
    }
    if (!in) {
        usage(stderr);
        return 2;
    }
    struct vt_error err = {0};
    if (vt_params_validate(&p, &err) != VT_OK) {
        fprintf(stderr, "voxtet stats: %s\n", err.msg);
        return 2;
    }
    struct vt_mesh *m = NULL;
    struct vt_volume *vol = NULL;
    struct vt_metric_field *field = NULL;
    struct vt_background bg = {0};
    double shift[3];
    int rc = 1;
    if (vt_meshio_read(in, &m, shift, &err) != VT_OK) {
        fprintf(stderr, "voxtet stats: %s\n", err.msg);
        return 1;
    }
    if (volpath) {
        if (!srv_cli_image_field("stats", volpath, NULL, &p, &vol, &field))
            goto done;
        /* The file is in scanner coordinates: lengths are measured in the
         * image frame, where the metric lives. */
        if (vt_mesh_to_image_frame(m, vol, shift) != VT_OK) {
            fprintf(stderr, "voxtet stats: the volume's affine is singular\n");
            goto done;
        }
        for (vt_idx v = 0; v < m->nv; v++)
            vt_metric_field_sample(field, &m->xyz[3 * v], &m->met[6 * v]);
    } else if (vt_background_from_mesh(m, grid, p.threads, &bg, &err) != VT_OK) {
        fprintf(stderr, "voxtet stats: %s\n", err.msg);
        goto done;
    }
    struct vt_stats st;
    memset(&st, 0, sizeof st);
    if (vt_stats_compute(m, field ? field : bg.field, p.threads, &st) != VT_OK) {
        fprintf(stderr, "voxtet stats: out of memory\n");
        goto done;
    }
    st.phase = VT_PHASE_DONE;
    st.progress = 1;
    st.nstages = 1;
    srv_print_json(srv_stats_to_json(&st));
    rc = 0;
done:
    vt_background_cleanup(&bg);
    vt_metric_field_destroy(field);
    vt_volume_destroy(vol);
    vt_mesh_destroy(m);
    return rc;
}
