/* voxtet estimate: what a job on a volume will be, before it runs: the
 * TELM (solved for --target-tets), the predicted tet count and the peak
 * memory, from the volume's Hessian spectrum (estimate.h); with --field,
 * also the complexity integrated over the full metric field, the
 * computation the spectrum stands in for. */
#include <jansson.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "background.h"
#include "cmd_util.h"
#include "commands.h"
#include "estimate.h"
#include "volume.h"

static void usage(FILE *f)
{
    fprintf(f,
            "usage: voxtet estimate IN.nii[.gz]|DICOM_DIR/ [--series UID] [--field]\n"
            "         [job parameters, as voxtet mesh takes them]\n\n"
            "Prints JSON: the last stage's TELM, the metric complexity (isotropic: also\n"
            "the complexity at the sizes a mesh resolves, which the count follows), the\n"
            "predicted tets and vertices, the peak memory in MiB, and the seconds the\n"
            "spectrum and the estimate took.\n\n");
    srv_cli_param_help(f);
}

static double seconds_since(const struct timespec *t0)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)(t.tv_sec - t0->tv_sec) + 1e-9 * (double)(t.tv_nsec - t0->tv_nsec);
}

int srv_cmd_estimate(int argc, char **argv)
{
    const char *in = NULL, *series = NULL;
    bool field = false;
    struct vt_params p;
    srv_cli_params_default(&p);
    for (int i = 1; i < argc; i++) {
        int r = srv_cli_param(&p, argc, argv, &i);
        if (r < 0)
            return 2;
        if (r > 0)
            continue;
        if (!strcmp(argv[i], "--series") && i + 1 < argc) {
            series = argv[++i];
        } else if (!strcmp(argv[i], "--field")) {
            field = true;
        } else {
            int a = srv_cli_positional("estimate", argv[i], &in);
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
        fprintf(stderr, "voxtet estimate: %s\n", err.msg);
        return 2;
    }
    struct vt_volume *vol = NULL;
    struct vt_spectrum *sp = NULL;
    struct vt_metric_field *f = NULL;
    int rc = 1;
    if (!srv_cli_read_volume("estimate", in, series, NULL, &vol))
        return 1;
    struct timespec t0;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    enum vt_status st = vt_spectrum_create(&sp, vol, p.hessian_rings, p.threads, p.iso);
    if (st != VT_OK) {
        fprintf(stderr, "voxtet estimate: Hessian spectrum: %s\n", vt_status_message(st));
        goto done;
    }
    double t_spectrum = seconds_since(&t0);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    struct vt_estimate est;
    if (vt_estimate_job(sp, &p, &est, &err) != VT_OK) {
        fprintf(stderr, "voxtet estimate: %s\n", err.msg);
        goto done;
    }
    double t_estimate = seconds_since(&t0);
    json_t *j =
        json_pack("{sf sf sI sI sf sI sf sf}", "telm", est.telm, "complexity",
                  est.complexity, "expected_tets", (json_int_t)(est.expected_tets + 0.5),
                  "expected_vertices", (json_int_t)(est.expected_nv + 0.5), "peak_mb",
                  est.peak_bytes / 1048576.0, "spectrum_cells", (json_int_t)sp->ncells,
                  "spectrum_s", t_spectrum, "estimate_s", t_estimate);
    if (j && p.iso)
        json_object_set_new(j, "resolved_complexity", json_real(est.resolved));
    if (j && field) {
        /* the field of the last stage at the TELM the estimate chose */
        struct vt_params q = p;
        q.target_tets = 0;
        int last = vt_params_stage_count(&q) - 1;
        if (q.nstages > 0) {
            double f0 = est.telm / q.stages[last];
            for (int s = 0; s < q.nstages; s++)
                q.stages[s] *= f0;
        } else {
            q.telm = est.telm;
        }
        struct vt_params r;
        if (vt_params_for_volume(vol, &q, &r, &err) != VT_OK ||
            vt_background_stage_field(vol, &r, last, &f, &err) != VT_OK) {
            fprintf(stderr, "voxtet estimate: %s\n", err.msg);
            json_decref(j);
            goto done;
        }
        json_object_set_new(j, "field_complexity",
                            json_real(vt_metric_field_complexity(f)));
    }
    srv_print_json(j);
    rc = 0;
done:
    vt_metric_field_destroy(f);
    vt_spectrum_destroy(sp);
    vt_volume_destroy(vol);
    return rc;
}
