/* voxtet mesh: a volume in, an adapted mesh out (the whole pipeline). */
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "adapt.h"
#include "cmd_util.h"
#include "commands.h"
#include "estimate.h"
#include "output.h"
#include "paramjson.h"
#include "volume.h"

static void usage(FILE *f)
{
    fprintf(
        f,
        "usage: voxtet mesh IN.nii[.gz]|DICOM_DIR/ -o OUT.{vtu,msh,mesh} [--series UID]\n"
        "         [--telm 5] [--stretch S]"
        "         [--hmin H] [--hmax H] [--iso] [--initial coarse|dual] "
        "[--stages 3,5]\n"
        "         [--threads N] [--json] [--quiet] [--volume-index T]\n\n");
    srv_cli_param_help(f);
}

int srv_cmd_mesh(int argc, char **argv)
{
    const char *in = NULL, *out = NULL, *series = NULL;
    bool json = false, quiet = false;
    struct vt_params p;
    struct vt_volume_read_opts ro = {0};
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
        } else if (!strcmp(argv[i], "--json")) {
            json = true;
        } else if (!strcmp(argv[i], "--quiet")) {
            quiet = true;
        } else if (!strcmp(argv[i], "--volume-index") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &ro.t_index)) {
                fprintf(stderr, "voxtet mesh: --volume-index needs an integer >= 0\n");
                return 2;
            }
            ro.allow_4d = true;
        } else {
            int a = srv_cli_positional("mesh", argv[i], &in);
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
        fprintf(stderr, "voxtet mesh: %s\n", err.msg);
        return 2;
    }
    struct vt_volume *vol = NULL;
    struct vt_mesh *m = NULL;
    int rc = 1;
    if (!srv_cli_read_volume("mesh", in, series, &ro, &vol))
        return 1;
    /* A target: the parameters settled as the server stores a job's, so
     * that the same job meshes the same there (vt_estimate_settle). */
    struct vt_spectrum *sp = NULL;
    if (p.target_tets > 0) {
        enum vt_status vs =
            vt_spectrum_create(&sp, vol, p.hessian_rings, p.threads, p.iso);
        if (vs != VT_OK) {
            fprintf(stderr, "voxtet mesh: Hessian spectrum: %s\n", vt_status_message(vs));
            goto done;
        }
        vt_estimate_settle(sp, &p);
    }
    struct srv_progress pr = {isatty(2) != 0, quiet};
    /* quiet: no hook, so the loop makes only the reports it reads itself */
    struct vt_adapt_hooks hooks = {
        .progress = quiet ? NULL : srv_progress_print, .user = &pr, .spectrum = sp};
    struct vt_stats st;
    if (vt_adapt_run(vol, &p, &hooks, &m, &st, &err) != VT_OK) {
        fprintf(stderr, "voxtet mesh: %s\n", err.msg);
        goto done;
    }
    if (vt_output_write(out, m, vol, &err) != VT_OK) {
        fprintf(stderr, "voxtet mesh: %s\n", err.msg);
        goto done;
    }
    if (json) {
        srv_print_json(srv_stats_to_json(&st));
    }
    rc = 0;
done:
    vt_spectrum_destroy(sp);
    vt_mesh_destroy(m);
    vt_volume_destroy(vol);
    return rc;
}
