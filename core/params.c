/* Job parameters: defaults (the paper's Table I), descriptor table and the
 * one validator; see params.h. */
#include "params.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *const initial_names[] = {"coarse", "dual", NULL};
static const char *const source_names[] = {"auto", "image", "mesh", NULL};

#define P(key, type, field, names, doc)                                                  \
    {                                                                                    \
        key, type, offsetof(struct vt_params, field), names, doc                         \
    }

const struct vt_param_desc VT_PARAMS[] = {
    P("telm", VT_PT_DOUBLE, telm, NULL, "target edge length in the metric, voxels (5)"),
    P("target_tets", VT_PT_INT, target_tets, NULL,
      "about this many tetrahedra: TELM (every stage's) solved for it, 0 = use telm"),
    P("stretch", VT_PT_DOUBLE, stretch, NULL, "maximum anisotropy ratio, >= 1 (20)"),
    P("hmin", VT_PT_DOUBLE, hmin_mm, NULL, "smallest edge size in mm, 0 = auto"),
    P("hmax", VT_PT_DOUBLE, hmax_mm, NULL, "largest edge size in mm, 0 = auto"),
    P("iso", VT_PT_BOOL, iso, NULL, "isotropic mode (stretch 1)"),
    P("initial", VT_PT_ENUM, initial, initial_names, "initial mesh: coarse or dual"),
    P("coarse_spacing", VT_PT_DOUBLE, coarse_mm, NULL,
      "grid spacing of the coarse initial mesh in mm, 0 = auto"),
    P("hessian_rings", VT_PT_INT, hessian_rings, NULL,
      "rings of the quadratic fit, 1 or 2 (2)"),
    P("stages", VT_PT_STAGES, nstages, NULL,
      "list of TELM values, each stage from the last"),
    P("metric_source", VT_PT_ENUM, metric_source, source_names,
      "metric of later stages: image (background), mesh (fit on the mesh), or auto: "
      "mesh anisotropic, image isotropic (auto)"),
    P("first_stage", VT_PT_DOUBLE, first_stage, NULL,
      "without stages: a first stage at this fraction of telm, then telm; 0 = one "
      "stage, -1 = auto: 0.6 anisotropic, one stage isotropic (-1)"),
    P("global_tol", VT_PT_DOUBLE, global_tol, NULL, "global loop: std of lengths (0.12)"),
    P("global_max", VT_PT_INT, global_max, NULL, "global loop: max iterations (12)"),
    P("move_tol", VT_PT_DOUBLE, move_tol, NULL, "moves: mean metric displacement (0.1)"),
    P("move_max", VT_PT_INT, move_max, NULL, "moves: max sweeps (10)"),
    P("swap_k", VT_PT_DOUBLE, swap_k, NULL, "swaps: candidates below mean - k std (2)"),
    P("swap_max", VT_PT_INT, swap_max, NULL, "swaps: max sweeps (20)"),
    P("refine_len", VT_PT_DOUBLE, refine_len, NULL, "split edges longer than this (1.3)"),
    P("refine_max", VT_PT_INT, refine_max, NULL, "refinement: max iterations (1)"),
    P("coarsen_len", VT_PT_DOUBLE, coarsen_len, NULL,
      "collapse edges shorter than this (0.7)"),
    P("coarsen_max", VT_PT_INT, coarsen_max, NULL, "coarsening: max iterations (10)"),
    P("relaxation", VT_PT_DOUBLE, relaxation, NULL, "vertex move relaxation, (0, 2] (1)"),
    P("split_guard", VT_PT_BOOL, split_guard, NULL,
      "split only edges longer than 2 coarsen_len too, so the halves stay (true)"),
    P("split_fan", VT_PT_BOOL, split_fan, NULL,
      "a split whose new vertex would be within coarsen_len of a vertex of the edge's "
      "shell removes the edge instead, the shell becoming that vertex's fan (false)"),
    P("shape_quality", VT_PT_DOUBLE, shape_quality, NULL,
      "shape phase: works on tets of metric quality under this, in [0, 1) (0.4)"),
    P("shape_rounds", VT_PT_INT, shape_rounds, NULL,
      "shape phase: most rounds of swaps, smoothing and collapses, 0 = none (6)"),
    P("bulk_min", VT_PT_INT, bulk_min, NULL,
      "coarsening passes with this many candidates, and swap and move sweeps on a "
      "mesh with this many vertices, run in slabs on the threads, 0 = never (1000000)"),
    P("threads", VT_PT_INT, threads, NULL,
      "worker threads (1 in a job, every core in the offline tool); output "
      "independent of it"),
};
#undef P

const size_t VT_NPARAMS = sizeof VT_PARAMS / sizeof VT_PARAMS[0];

void vt_params_default(struct vt_params *p)
{
    memset(p, 0, sizeof *p);
    p->telm = 5.0;
    p->stretch = 20.0;
    p->initial = VT_INITIAL_COARSE;
    p->hessian_rings = 2;
    p->metric_source = VT_METRIC_SOURCE_AUTO;
    p->first_stage = VT_FIRST_STAGE_AUTO;
    p->global_tol = 0.12;
    p->global_max = 12;
    p->move_tol = 0.1;
    p->move_max = 10;
    p->swap_k = 2.0;
    p->swap_max = 20;
    p->refine_len = 1.3;
    p->refine_max = 1;
    p->coarsen_len = 0.7;
    p->coarsen_max = 10;
    p->relaxation = 1.0;
    p->split_guard = true;
    p->split_fan = false;
    p->shape_quality = 0.4;
    p->shape_rounds = 6;
    p->bulk_min = 1000000;
    p->threads = 1;
}

const struct vt_param_desc *vt_params_find(const char *key)
{
    for (size_t i = 0; i < VT_NPARAMS; i++)
        if (strcmp(VT_PARAMS[i].key, key) == 0)
            return &VT_PARAMS[i];
    return NULL;
}

static bool parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end != '\0' || errno == ERANGE || !isfinite(v))
        return false;
    *out = v;
    return true;
}

enum vt_status vt_params_set(struct vt_params *p, const char *key, const char *value,
                             struct vt_error *err)
{
    const struct vt_param_desc *d = vt_params_find(key);
    if (!d)
        return vt_error_set(err, VT_EPARAM, "%s: unknown parameter", key);
    char *field = (char *)p + d->offset;
    double x;
    switch (d->type) {
    case VT_PT_DOUBLE:
        if (!parse_double(value, &x))
            return vt_error_set(err, VT_EPARAM, "%s: expected a number (got '%s')", key,
                                value);
        *(double *)field = x;
        return VT_OK;
    case VT_PT_INT:
        if (!parse_double(value, &x) || x != floor(x) || fabs(x) > 1e9)
            return vt_error_set(err, VT_EPARAM, "%s: expected an integer (got '%s')", key,
                                value);
        *(int *)field = (int)x;
        return VT_OK;
    case VT_PT_BOOL:
        if (!strcmp(value, "true") || !strcmp(value, "1"))
            *(bool *)field = true;
        else if (!strcmp(value, "false") || !strcmp(value, "0"))
            *(bool *)field = false;
        else
            return vt_error_set(err, VT_EPARAM, "%s: expected true or false (got '%s')",
                                key, value);
        return VT_OK;
    case VT_PT_ENUM:
        for (int i = 0; d->enum_names[i]; i++)
            if (!strcmp(value, d->enum_names[i])) {
                *(int *)field = i;
                return VT_OK;
            }
        return vt_error_set(err, VT_EPARAM, "%s: unknown value '%s'", key, value);
    case VT_PT_STAGES: {
        int n = 0;
        const char *s = value;
        while (*s) {
            char buf[64];
            size_t len = strcspn(s, ",");
            if (len == 0 || len >= sizeof buf || n >= VT_MAX_STAGES)
                return vt_error_set(err, VT_EPARAM,
                                    "stages: expected up to %d comma-separated numbers "
                                    "(got '%s')",
                                    VT_MAX_STAGES, value);
            memcpy(buf, s, len);
            buf[len] = '\0';
            if (!parse_double(buf, &p->stages[n]))
                return vt_error_set(err, VT_EPARAM, "stages: '%s' is not a number", buf);
            n++;
            s += len;
            if (*s == ',')
                s++;
        }
        p->nstages = n;
        return VT_OK;
    }
    }
    return vt_error_set(err, VT_EINTERNAL, "%s: bad descriptor", key);
}

/* A double rule: lo < v (or lo <= v when closed) and v <= hi. */
static enum vt_status check_range(struct vt_error *err, const char *key, double v,
                                  double lo, bool lo_closed, double hi)
{
    bool ok = isfinite(v) && (lo_closed ? v >= lo : v > lo) && v <= hi;
    if (ok)
        return VT_OK;
    return vt_error_set(err, VT_EPARAM, "%s: must be %s %g and <= %g (got %g)", key,
                        lo_closed ? ">=" : ">", lo, hi, v);
}

static enum vt_status check_int(struct vt_error *err, const char *key, int v, int lo,
                                int hi)
{
    if (v >= lo && v <= hi)
        return VT_OK;
    return vt_error_set(err, VT_EPARAM, "%s: must be an integer from %d to %d (got %d)",
                        key, lo, hi, v);
}

enum vt_status vt_params_validate(const struct vt_params *p, struct vt_error *err)
{
    enum vt_status st;
#define TRY(x)                                                                           \
    do {                                                                                 \
        if ((st = (x)) != VT_OK)                                                         \
            return st;                                                                   \
    } while (0)
    TRY(check_range(err, "telm", p->telm, 0, false, 1000));
    TRY(check_int(err, "target_tets", p->target_tets, 0, 1000000000));
    TRY(check_range(err, "stretch", p->stretch, 1, true, 1000));
    TRY(check_range(err, "hmin", p->hmin_mm, 0, true, 1e6));
    TRY(check_range(err, "hmax", p->hmax_mm, 0, true, 1e6));
    if (p->hmin_mm > 0 && p->hmax_mm > 0 && p->hmin_mm > p->hmax_mm)
        return vt_error_set(err, VT_EPARAM,
                            "hmin: must be <= hmax (got hmin %g, hmax %g)", p->hmin_mm,
                            p->hmax_mm);
    TRY(check_range(err, "coarse_spacing", p->coarse_mm, 0, true, 1e6));
    TRY(check_int(err, "hessian_rings", p->hessian_rings, 1, 2));
    TRY(check_int(err, "initial", p->initial, 0, 1));
    TRY(check_int(err, "metric_source", p->metric_source, 0, 2));
    TRY(check_int(err, "stages", p->nstages, 0, VT_MAX_STAGES));
    if (p->first_stage != VT_FIRST_STAGE_AUTO &&
        !(isfinite(p->first_stage) && p->first_stage >= 0 && p->first_stage <= 1))
        return vt_error_set(err, VT_EPARAM,
                            "first_stage: must be >= 0 and <= 1, or -1 for automatic "
                            "(got %g)",
                            p->first_stage);
    for (int s = 0; s < p->nstages; s++)
        if (!(isfinite(p->stages[s]) && p->stages[s] > 0 && p->stages[s] <= 1000))
            return vt_error_set(err, VT_EPARAM,
                                "stages[%d]: every stage TELM must be > 0 and <= 1000 "
                                "(got %g)",
                                s, p->stages[s]);
    TRY(check_range(err, "global_tol", p->global_tol, 0, false, 10));
    TRY(check_int(err, "global_max", p->global_max, 0, 1000));
    TRY(check_range(err, "move_tol", p->move_tol, 0, false, 10));
    TRY(check_int(err, "move_max", p->move_max, 0, 1000));
    TRY(check_range(err, "swap_k", p->swap_k, 0, true, 100));
    TRY(check_int(err, "swap_max", p->swap_max, 0, 1000));
    TRY(check_range(err, "coarsen_len", p->coarsen_len, 0, false, 1));
    if (p->coarsen_len >= 1)
        return vt_error_set(err, VT_EPARAM, "coarsen_len: must be < 1 (got %g)",
                            p->coarsen_len);
    TRY(check_range(err, "refine_len", p->refine_len, 1, false, 10));
    TRY(check_int(err, "refine_max", p->refine_max, 0, 1000));
    TRY(check_int(err, "coarsen_max", p->coarsen_max, 0, 1000));
    TRY(check_range(err, "relaxation", p->relaxation, 0, false, 2));
    TRY(check_range(err, "shape_quality", p->shape_quality, 0, true, 0.99));
    TRY(check_int(err, "shape_rounds", p->shape_rounds, 0, 1000));
    TRY(check_int(err, "bulk_min", p->bulk_min, 0, INT_MAX));
    TRY(check_int(err, "threads", p->threads, 1, 256));
#undef TRY
    return VT_OK;
}

/* first_stage with VT_FIRST_STAGE_AUTO resolved. */
static double first_stage(const struct vt_params *p)
{
    if (p->first_stage != VT_FIRST_STAGE_AUTO)
        return p->first_stage;
    return p->iso ? 0.0 : VT_FIRST_STAGE_ANISO;
}

/* metric_source with VT_METRIC_SOURCE_AUTO resolved. */
static int metric_source(const struct vt_params *p)
{
    if (p->metric_source != VT_METRIC_SOURCE_AUTO)
        return p->metric_source;
    return p->iso ? VT_METRIC_SOURCE_IMAGE : VT_METRIC_SOURCE_MESH;
}

void vt_params_resolve(struct vt_params *p, const struct vt_volume *vol)
{
    double hi[3];
    vt_volume_box(vol, hi);
    double smin = fmin(vol->spacing_mm[0], fmin(vol->spacing_mm[1], vol->spacing_mm[2]));
    double ext = fmax(hi[0], fmax(hi[1], hi[2]));
    /* hmin: one voxel, the finest detail the image holds.  hmax: half the
     * box, growing with telm beyond 36 so that coarse targets also get a
     * coarse far field; the coarse start a sixth of the box (measured at
     * equal counts on the sphere and the trunk phantoms: the elements a
     * finer far field holds are better spent at the boundaries,
     * tests/bench/budget.py). */
    double telm = p->nstages > 0 ? p->stages[0] : p->telm;
    for (int s = 1; s < p->nstages; s++)
        telm = fmax(telm, p->stages[s]);
    if (p->hmin_mm <= 0)
        p->hmin_mm = smin;
    if (p->hmax_mm <= 0)
        p->hmax_mm = fmax(ext * fmax(0.5, telm / 72.0), p->hmin_mm);
    if (p->hmin_mm > p->hmax_mm)
        p->hmin_mm = p->hmax_mm;
    if (p->coarse_mm <= 0)
        p->coarse_mm = fmin(p->hmax_mm, fmax(ext / 6.0, p->hmin_mm));
    if (p->iso)
        p->stretch = 1.0;
    p->first_stage = first_stage(p);
    p->metric_source = metric_source(p);
}

bool vt_params_fits_mesh(const struct vt_params *p)
{
    return metric_source(p) == VT_METRIC_SOURCE_MESH && vt_params_stage_count(p) > 1;
}

int vt_params_stage_count(const struct vt_params *p)
{
    return p->nstages > 0 ? p->nstages : first_stage(p) > 0 ? 2 : 1;
}

double vt_params_stage_telm(const struct vt_params *p, int s)
{
    if (p->nstages > 0)
        return p->stages[s];
    double f = first_stage(p);
    return f > 0 && s == 0 ? f * p->telm : p->telm;
}

void vt_params_scale_telm(struct vt_params *p, double f)
{
    p->telm *= f;
    for (int s = 0; s < p->nstages; s++)
        p->stages[s] *= f;
}

struct vt_metric_params vt_params_metric(const struct vt_params *p, int s)
{
    return (struct vt_metric_params){.telm = vt_params_stage_telm(p, s),
                                     .hmin_mm = p->hmin_mm,
                                     .hmax_mm = p->hmax_mm,
                                     .stretch = p->stretch};
}

enum vt_status vt_params_for_volume(const struct vt_volume *vol,
                                    const struct vt_params *p_in, struct vt_params *p,
                                    struct vt_error *err)
{
    *p = *p_in;
    enum vt_status rc = vt_params_validate(p, err);
    if (rc != VT_OK)
        return rc;
    if (vol->nx < 2 || vol->ny < 2 || vol->nz < 2)
        return vt_error_set(err, VT_EINVAL,
                            "volume: every dimension must be >= 2 voxels to mesh");
    vt_params_resolve(p, vol);
    return VT_OK;
}

double vt_params_split_len(const struct vt_params *p)
{
    return p->split_guard ? fmax(p->refine_len, 2.0 * p->coarsen_len) : p->refine_len;
}
