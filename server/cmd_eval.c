/* voxtet eval: the paper's measures for a mesh file (DESIGN.md section 8).
 *
 * Two kept regions are measured: the tets kept by the intensity threshold,
 * and the tets fully inside the reference (the paper's extraction).  The
 * top-level "hausdorff" is the inside region's; the threshold region's sits
 * under "threshold".  Coordinates: the file is in scanner mm; the reader
 * moved it to the origin and reported the shift, which goes back into the
 * sphere centre and into the mask transform. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cmd_util.h"
#include "commands.h"
#include "eval.h"
#include "meshio.h"

static void usage(FILE *f)
{
    fputs("usage: voxtet eval MESH.{vtu,msh,mesh}\n"
          "         [--sphere cx,cy,cz,r | --mask MASK.nii.gz [--label L]]\n"
          "         [--threshold 0.1] [--samples 20000] [--seed 1] [--json]\n"
          "\n"
          "  threshold  tets whose four vertex intensities are >= fraction * max\n"
          "             (a Medit file has no intensities: every tet is kept)\n"
          "  inside     tets whose four vertices are inside the reference (sphere in\n"
          "             scanner mm, or mask voxels of label L, any non-zero without\n"
          "             --label, through the mask's affine); volume ratio to the\n"
          "             reference (4/3 pi r^3, or voxel count x voxel volume)\n"
          "  hausdorff  between the inside region's boundary (faces between kept and\n"
          "             other tets, and kept faces on the box) and the reference\n"
          "             surface (the sphere, or the mask's voxel faces): ref_to_mesh\n"
          "             (N points on the reference, Fibonacci lattice on the sphere),\n"
          "             mesh_to_ref (N area-weighted points on the region's surface),\n"
          "             symmetric (max of both maxima, mean of all samples); vertices\n"
          "             and centroids of triangles enter the maxima too; each value\n"
          "             also divided by the diagonal of the reference's bounding box.\n"
          "             The same for the threshold region under threshold.hausdorff.\n",
          f);
}

static json_t *side_json(const struct vt_hausdorff_side *s, double diag)
{
    return json_pack("{s:f, s:f, s:f, s:f, s:I}", "mean", s->mean, "max", s->max,
                     "mean_ratio", s->mean / diag, "max_ratio", s->max / diag, "samples",
                     (json_int_t)s->samples);
}

/* The hausdorff object of a kept region, or JSON null when the region is
 * empty (nothing to measure); NULL on another failure. */
static json_t *hausdorff_json(const struct vt_mesh *m, const uint8_t *keep,
                              const struct vt_region *reg,
                              const struct vt_hausdorff_opts *o, int64_t nkept)
{
    if (nkept == 0)
        return json_null();
    struct vt_hausdorff h;
    struct vt_error err = {0};
    if (vt_eval_hausdorff(m, keep, reg, o, &h, &err) != VT_OK) {
        fprintf(stderr, "voxtet eval: %s\n", err.msg);
        return NULL;
    }
    return json_pack("{s:o, s:o, s:o, s:f, s:I, s:I}", "ref_to_mesh",
                     side_json(&h.ref_to_mesh, h.diagonal), "mesh_to_ref",
                     side_json(&h.mesh_to_ref, h.diagonal), "symmetric",
                     side_json(&h.symmetric, h.diagonal), "diagonal", h.diagonal,
                     "mesh_triangles", (json_int_t)h.mesh_triangles, "ref_triangles",
                     (json_int_t)h.ref_triangles);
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
    struct vt_hausdorff_opts ho = {20000, 1};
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
        } else if (!strcmp(argv[i], "--samples") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &ho.samples) || ho.samples < 1 ||
                ho.samples > 10000000) {
                fprintf(stderr, "voxtet eval: --samples needs 1 to 10000000\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--seed") && i + 1 < argc) {
            int sd;
            if (!srv_parse_int(argv[++i], &sd) || sd < 0) {
                fprintf(stderr, "voxtet eval: --seed needs an integer >= 0\n");
                return 2;
            }
            ho.seed = (uint64_t)sd;
        } else if (!strcmp(argv[i], "--json")) {
            json = true;
        } else {
            int a = srv_cli_positional("eval", argv[i], &in);
            if (a != SRV_ARG_OK) {
                usage(a == SRV_ARG_HELP ? stdout : stderr);
                return a == SRV_ARG_HELP ? 0 : 2;
            }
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
    uint8_t *keep = malloc((size_t)m->nt + 1), *inside = malloc((size_t)m->nt + 1);
    json_t *j = NULL;
    if (!keep || !inside) {
        fprintf(stderr, "voxtet eval: out of memory\n");
        goto done;
    }
    int64_t nkeep;
    double vkeep = vt_eval_threshold(m, thr, keep, &nkeep);
    j = json_pack("{s:s, s:I, s:I, s:{s:f, s:I, s:f}}", "mesh", in, "vertices",
                  (json_int_t)m->nv, "tets", (json_int_t)m->nt, "threshold", "fraction",
                  thr, "tets", (json_int_t)nkeep, "volume", vkeep);
    if (!j)
        goto done;
    struct vt_region reg = {0};
    if (have_sphere) {
        reg.is_sphere = true;
        /* the reader moved the box to the origin: move the sphere with it */
        for (int d = 0; d < 3; d++)
            reg.c[d] = sph[d] - shift[d];
        reg.r = sph[3];
    } else if (maskpath) {
        if (vt_volume_read(&mask, maskpath, NULL, &err) != VT_OK ||
            vt_region_set_mask(&reg, mask, label, shift, &err) != VT_OK) {
            fprintf(stderr, "voxtet eval: %s: %s\n", maskpath, err.msg);
            goto done;
        }
    }
    if (have_sphere || maskpath) {
        int64_t nin;
        double vin = vt_eval_inside_mark(m, &reg, inside, &nin),
               vref = vt_region_volume(&reg);
        if (vref <= 0) {
            fprintf(stderr, "voxtet eval: the reference region is empty\n");
            goto done;
        }
        json_t *hin = hausdorff_json(m, inside, &reg, &ho, nin);
        json_t *hthr = hin ? hausdorff_json(m, keep, &reg, &ho, nkeep) : NULL;
        if (!hin || !hthr) {
            json_decref(hin);
            goto done;
        }
        json_object_set_new(json_object_get(j, "threshold"), "ratio",
                            json_real(vkeep / vref));
        json_object_set_new(json_object_get(j, "threshold"), "hausdorff", hthr);
        json_object_set_new(j, "inside",
                            json_pack("{s:I, s:f, s:f, s:f}", "tets", (json_int_t)nin,
                                      "volume", vin, "reference_volume", vref, "ratio",
                                      vin / vref));
        json_object_set_new(j, "hausdorff", hin);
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
    rc = 0;
done:
    json_decref(j);
    free(inside);
    free(keep);
    vt_volume_destroy(mask);
    vt_mesh_destroy(m);
    return rc;
}
