/* voxtet eval: the paper's measures for a mesh file (DESIGN.md section 8). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cmd_util.h"
#include "commands.h"
#include "eval.h"
#include "meshio.h"

static void usage(FILE *f)
{
    fprintf(f, "usage: voxtet eval MESH.{vtu,msh,mesh} [--sphere cx,cy,cz,r | --mask MASK.nii.gz "
               "[--label L]]\n                   [--threshold 0.1] [--json]\n");
}

static bool parse_sphere(const char *s, double out[4])
{
    char buf[256];
    if (strlen(s) >= sizeof buf)
        return false;
    strcpy(buf, s);
    char *save = NULL, *tok = strtok_r(buf, ",", &save);
    for (int i = 0; i < 4; i++, tok = strtok_r(NULL, ",", &save))
        if (!tok || !srv_parse_double(tok, &out[i]))
            return false;
    return tok == NULL && out[3] > 0;
}

int srv_cmd_eval(int argc, char **argv)
{
    const char *in = NULL, *maskpath = NULL;
    double sph[4] = {0, 0, 0, 0}, thr = 0.1;
    bool have_sphere = false, json = false;
    int label = -1;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--sphere") && i + 1 < argc) {
            if (!parse_sphere(argv[++i], sph)) {
                fprintf(stderr, "voxtet eval: --sphere needs cx,cy,cz,r with r > 0\n");
                return 2;
            }
            have_sphere = true;
        } else if (!strcmp(argv[i], "--mask") && i + 1 < argc) {
            maskpath = argv[++i];
        } else if (!strcmp(argv[i], "--label") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &label)) {
                fprintf(stderr, "voxtet eval: --label needs an integer >= 0\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--threshold") && i + 1 < argc) {
            if (!srv_parse_double(argv[++i], &thr) || thr < 0 || thr > 1) {
                fprintf(stderr, "voxtet eval: --threshold needs a fraction in [0, 1]\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--json")) {
            json = true;
        } else if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) {
            usage(stdout);
            return 0;
        } else if (argv[i][0] == '-' || in) {
            fprintf(stderr, "voxtet eval: unexpected argument '%s'\n", argv[i]);
            usage(stderr);
            return 2;
        } else {
            in = argv[i];
        }
    }
    if (!in || (have_sphere && maskpath)) {
        usage(stderr);
        return 2;
    }
    struct vt_error err = {0};
    struct vt_mesh *m = NULL;
    struct vt_volume *mask = NULL;
    double shift[3];
    int rc = 1;
    if (vt_meshio_read(in, &m, shift, &err) != VT_OK) {
        fprintf(stderr, "voxtet eval: %s\n", err.msg);
        return 1;
    }
    uint8_t *keep = malloc((size_t)m->nt + 1);
    if (!keep)
        goto done;
    int64_t nkeep;
    double vkeep = vt_eval_threshold(m, thr, keep, &nkeep);
    json_t *j = json_pack("{s:s, s:I, s:I, s:{s:f, s:I, s:f}}", "mesh", in, "vertices",
                          (json_int_t)m->nv, "tets", (json_int_t)m->nt, "threshold",
                          "fraction", thr, "tets", (json_int_t)nkeep, "volume", vkeep);
    struct vt_region reg = {0};
    if (have_sphere) {
        reg.is_sphere = true;
        /* the reader moved the box to the origin: move the sphere with it */
        for (int d = 0; d < 3; d++)
            reg.c[d] = sph[d] - shift[d];
        reg.r = sph[3];
    } else if (maskpath) {
        if (vt_volume_read(&mask, maskpath, NULL, &err) != VT_OK) {
            fprintf(stderr, "voxtet eval: %s: %s\n", maskpath, err.msg);
            json_decref(j);
            goto done;
        }
        reg.mask = mask;
        reg.label = label;
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 4; c++)
                reg.to_mask[r][c] = r == c ? 1.0 : c == 3 ? shift[r] : 0.0;
    }
    if (have_sphere || maskpath) {
        int64_t nin;
        double vin = vt_eval_inside_volume(m, &reg, &nin), vref = vt_region_volume(&reg);
        json_object_set_new(j, "inside", json_pack("{s:I, s:f, s:f, s:f}", "tets",
                                                   (json_int_t)nin, "volume", vin,
                                                   "reference_volume", vref, "ratio",
                                                   vref > 0 ? vin / vref : 0.0));
    }
    if (json) {
        json_dumpf(j, stdout, JSON_INDENT(2) | JSON_REAL_PRECISION(10));
        fputc('\n', stdout);
    } else {
        char *txt = json_dumps(j, JSON_INDENT(2) | JSON_REAL_PRECISION(6));
        if (txt)
            puts(txt);
        free(txt);
    }
    json_decref(j);
    rc = 0;
done:
    free(keep);
    vt_volume_destroy(mask);
    vt_mesh_destroy(m);
    return rc;
}
