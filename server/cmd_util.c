/* Shared pieces of the voxtet subcommands; see cmd_util.h. */
#include "cmd_util.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "dicom.h"

bool srv_parse_int(const char *s, int *out)
{
    char *end;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (end == s || *end || errno || v < 0 || v > 1000000000)
        return false;
    *out = (int)v;
    return true;
}

bool srv_parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end || errno || !isfinite(v))
        return false;
    *out = v;
    return true;
}

int srv_cli_param(struct vt_params *p, int argc, char **argv, int *i)
{
    const char *opt = argv[*i];
    if (strncmp(opt, "--", 2) != 0)
        return 0;
    char key[64];
    size_t n = strlen(opt + 2);
    if (n == 0 || n >= sizeof key)
        return 0;
    for (size_t k = 0; k <= n; k++)
        key[k] = opt[2 + k] == '-' ? '_' : opt[2 + k];
    const struct vt_param_desc *d = vt_params_find(key);
    if (!d)
        return 0;
    const char *val;
    if (d->type == VT_PT_BOOL) {
        val = "true";
        if (*i + 1 < argc &&
            (!strcmp(argv[*i + 1], "true") || !strcmp(argv[*i + 1], "false")))
            val = argv[++*i];
    } else {
        if (*i + 1 >= argc) {
            fprintf(stderr, "voxtet: %s needs a value\n", opt);
            return -1;
        }
        val = argv[++*i];
    }
    struct vt_error err = {0};
    if (vt_params_set(p, key, val, &err) != VT_OK) {
        fprintf(stderr, "voxtet: %s\n", err.msg);
        return -1;
    }
    return 1;
}

void srv_cli_params_default(struct vt_params *p)
{
    vt_params_default(p);
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    p->threads = n < 1 ? 1 : n > 256 ? 256 : (int)n;
}

void srv_cli_param_help(FILE *f)
{
    fprintf(f, "parameters (each also a job parameter of the server):\n");
    for (size_t i = 0; i < VT_NPARAMS; i++) {
        char opt[64];
        snprintf(opt, sizeof opt, "--%s", VT_PARAMS[i].key);
        for (char *c = opt + 2; *c; c++)
            if (*c == '_')
                *c = '-';
        fprintf(f, "  %-18s %s\n", opt, VT_PARAMS[i].doc);
    }
}

int srv_cli_positional(const char *cmd, const char *arg, const char **in)
{
    if (!strcmp(arg, "--help") || !strcmp(arg, "-h"))
        return SRV_ARG_HELP;
    if (arg[0] == '-' || *in) {
        fprintf(stderr, "voxtet %s: unexpected argument '%s'\n", cmd, arg);
        return SRV_ARG_BAD;
    }
    *in = arg;
    return SRV_ARG_OK;
}

bool srv_cli_read_volume(const char *cmd, const char *path, const char *series,
                         const struct vt_volume_read_opts *ro, struct vt_volume **vol)
{
    struct vt_error err = {0};
    struct stat sb;
    if (stat(path, &sb) != 0 || !S_ISDIR(sb.st_mode)) {
        if (vt_volume_read(vol, path, ro, &err) == VT_OK)
            return true;
        fprintf(stderr, "voxtet %s: %s: %s\n", cmd, path, err.msg);
        return false;
    }
    struct vt_dicom_opts o = {.max_voxels = ro ? ro->max_voxels : 0,
                              .series_uid = series};
    struct vt_dicom_info info;
    enum vt_status st = vt_dicom_read(vol, path, &o, &info, &err);
    if (st == VT_OK) {
        vt_dicom_info_cleanup(&info);
        return true;
    }
    fprintf(stderr, "voxtet %s: %s: %s\n", cmd, path, err.msg);
    if (st == VT_EAMBIGUOUS || st == VT_EPARAM) {
        fprintf(stderr, "  choose one with --series UID:\n");
        for (int i = 0; i < info.nlist; i++) {
            const struct vt_dicom_series *s = &info.list[i];
            fprintf(stderr, "  %s  %s  %d slices  %dx%dx%d  '%s'\n", s->uid,
                    s->modality[0] ? s->modality : "-", s->nslices, s->dims[0],
                    s->dims[1], s->dims[2], s->description);
        }
    }
    vt_dicom_info_cleanup(&info);
    return false;
}

bool srv_cli_image_field(const char *cmd, const char *path, const char *series,
                         struct vt_params *p, struct vt_volume **vol,
                         struct vt_metric_field **field)
{
    if (!srv_cli_read_volume(cmd, path, series, NULL, vol))
        return false;
    vt_params_resolve(p, *vol);
    struct vt_metric_params mp = vt_params_metric(p, vt_params_stage_count(p) - 1);
    if (vt_metric_field_create(field, *vol, p->hessian_rings, &mp, p->threads) != VT_OK) {
        fprintf(stderr, "voxtet %s: cannot compute the metric field (out of memory)\n",
                cmd);
        vt_volume_destroy(*vol);
        *vol = NULL;
        return false;
    }
    return true;
}

void srv_print_json(json_t *j)
{
    if (!j) {
        fprintf(stderr, "voxtet: cannot build the JSON output\n");
        return;
    }
    /* every digit of a double, so that a value reported (the TELM a
     * target chose) given back as a parameter is the same number */
    json_dumpf(j, stdout, JSON_INDENT(2) | JSON_REAL_PRECISION(17));
    fputc('\n', stdout);
    json_decref(j);
}

void srv_progress_print(const struct vt_stats *st, void *user)
{
    const struct srv_progress *pr = user;
    if (pr->quiet)
        return;
    if (pr->tty) {
        int w = 30, k = (int)lround(st->progress * w);
        fprintf(stderr,
                "\r[%.*s%*s] %3.0f%% stage %d/%d it %2d %-7s %7lld verts %8lld tets "
                "in-band %4.1f%%",
                k, "##############################", w - k, "", 100 * st->progress,
                st->stage + 1, st->nstages, st->iteration, vt_phase_name(st->phase),
                (long long)st->nv, (long long)st->nt, 100 * st->len_in_band);
        if (st->phase == VT_PHASE_DONE)
            fputc('\n', stderr);
    } else {
        fprintf(stderr,
                "stage %d/%d iter %d %-7s progress %.3f vertices %lld tets %lld len mean "
                "%.3f std %.3f in-band %.3f qmin %.3f nc mean %.3f (%.1f s)\n",
                st->stage + 1, st->nstages, st->iteration, vt_phase_name(st->phase),
                st->progress, (long long)st->nv, (long long)st->nt, st->len_mean,
                st->len_std, st->len_in_band, st->q_min, st->nc_mean, st->elapsed_s);
    }
    fflush(stderr);
}
