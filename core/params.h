/* Parameters of a meshing job: one struct, one table, one validator.
 *
 * Every threshold and cap of the paper's Table I is a parameter with the
 * table's value as default.  The descriptor table VT_PARAM_TABLE names each
 * field, its JSON key, type, default and documentation, so the API layer
 * can parse and report parameters generically (unknown keys refused) and
 * the command line can print them; vt_params_validate() is the only place
 * that states the rules, with a message naming the field and the rule.
 *
 * Sizes hmin_mm / hmax_mm / coarse_mm may be 0, meaning "automatic from the
 * volume": vt_params_resolve() fills them in (hmin = the smallest voxel
 * spacing, hmax = box_extent_max * max(1/2, telm/72) with the largest stage
 * telm, coarse = min(hmax, box_extent_max / 6)) and reports the values
 * applied.  Likewise first_stage and metric_source are automatic by
 * default: an anisotropic job without stages runs a first stage at 0.6 of
 * its TELM and fits the metric of the second on that stage's mesh; an
 * isotropic one runs one stage on the image's metric.
 */
#ifndef VT_PARAMS_H
#define VT_PARAMS_H

#include <stdbool.h>
#include <stddef.h>

#include "metric.h"
#include "status.h"
#include "volume.h"

#define VT_MAX_STAGES 8

enum vt_initial { VT_INITIAL_COARSE = 0, VT_INITIAL_DUAL = 1 };
/* VT_METRIC_SOURCE_AUTO: "mesh" anisotropic, "image" isotropic
 * (vt_params_resolve). */
enum vt_metric_source {
    VT_METRIC_SOURCE_AUTO = 0,
    VT_METRIC_SOURCE_IMAGE = 1,
    VT_METRIC_SOURCE_MESH = 2
};
/* The first stage an anisotropic job gets when it names neither stages
 * nor first_stage (first_stage VT_FIRST_STAGE_AUTO); isotropic, one
 * stage.  Measured at equal counts, tests/bench/budget.py (README). */
#define VT_FIRST_STAGE_ANISO 0.6
#define VT_FIRST_STAGE_AUTO (-1.0)

struct vt_params {
    double telm;       /* target edge length in the metric (voxels) */
    int target_tets;   /* > 0: telm (or every stage) scaled for about this many tets */
    double stretch;    /* max anisotropy ratio, >= 1 */
    double hmin_mm;    /* smallest size, 0 = auto */
    double hmax_mm;    /* largest size, 0 = auto */
    bool iso;          /* isotropic mode: stretch forced to 1 */
    int initial;       /* enum vt_initial */
    double coarse_mm;  /* spacing of the coarse initial grid, 0 = auto */
    int hessian_rings; /* 1 or 2 */
    int nstages;       /* 0: one stage at telm; else stages[0..nstages) */
    double stages[VT_MAX_STAGES];
    int metric_source;  /* enum vt_metric_source, for stages after the first */
    double first_stage; /* nstages 0: a first stage at first_stage * telm, then telm;
                           0 = one stage; VT_FIRST_STAGE_AUTO: VT_FIRST_STAGE_ANISO
                           anisotropic, 0 isotropic */

    /* Table I */
    double global_tol; /* stop when std of edge lengths < global_tol */
    int global_max;
    double move_tol; /* stop moving when mean metric displacement < move_tol */
    int move_max;
    double swap_k; /* swap candidates: quality < mean - swap_k * std */
    int swap_max;
    double refine_len; /* split edges longer than this */
    int refine_max;
    double coarsen_len; /* collapse edges shorter than this */
    int coarsen_max;
    double relaxation; /* vertex move relaxation factor, (0, 2] */

    /* Not in Table I: split only edges whose halves the coarsening keeps,
     * L > 2 coarsen_len (see vt_params_split_len) */
    bool split_guard;
    /* Not in Table I: a split whose new vertex would lie within
     * coarsen_len of a vertex c of the edge's shell removes the edge
     * instead, the shell becoming c's fan (vt_op_split); off by default,
     * on in `voxtet adapt` */
    bool split_fan;

    /* Not in Table I: the shape phase that ends every stage (optimise.h):
     * swaps, smoothing and collapses on the tets whose metric quality is
     * under shape_quality, at most shape_rounds rounds; 0 = none */
    double shape_quality;
    int shape_rounds;

    /* Not in Table I: a coarsening pass with at least this many candidate
     * edges, and the swap sweeps and the move sweeps over every vertex of
     * a mesh with at least this many vertices (a dual-grid start), run in
     * slabs on the threads (see adapt.c); 0 = never.  A different order
     * than one sequential pass, so a different mesh, but the same for any
     * thread count. */
    int bulk_min;

    int threads; /* worker threads, >= 1; output independent of it */
};

enum vt_param_type { VT_PT_DOUBLE, VT_PT_INT, VT_PT_BOOL, VT_PT_ENUM, VT_PT_STAGES };

struct vt_param_desc {
    const char *key; /* JSON key and long option name */
    enum vt_param_type type;
    size_t offset;                 /* into struct vt_params */
    const char *const *enum_names; /* VT_PT_ENUM: NULL-terminated names */
    const char *doc;
};

extern const struct vt_param_desc VT_PARAMS[];
extern const size_t VT_NPARAMS;

/* Table I defaults, telm 5, the two-ring Hessian fit, everything
 * automatic that can be. */
void vt_params_default(struct vt_params *p);

/* Looks up a descriptor by key; NULL if unknown. */
const struct vt_param_desc *vt_params_find(const char *key);

/* Sets one parameter from its text form ("5", "true", "dual", "3,5,10"),
 * as the command line gives it.  VT_EPARAM with "key: ..." in err for an
 * unknown key or a malformed value (the range rules are vt_params_validate's). */
enum vt_status vt_params_set(struct vt_params *p, const char *key, const char *value,
                             struct vt_error *err);

/* Checks every rule; VT_EPARAM with "field: rule (got value)" in err.
 * The rules: telm > 0 and <= 1000; 0 <= target_tets <= 10^9; stretch >= 1 and <= 1000;
 * hmin_mm >= 0, hmax_mm >= 0, and hmin_mm <= hmax_mm when both are set; coarse_mm >= 0;
 * hessian_rings 1 or 2; initial / metric_source known; first_stage
 * VT_FIRST_STAGE_AUTO or 0 <= first_stage <= 1; 0 <= nstages <= VT_MAX_STAGES with
 * every stage > 0; global_tol > 0; move_tol > 0; swap_k >= 0; 0 < coarsen_len < 1 <
 * refine_len <= 10; every cap >= 0 and <= 1000; bulk_min >= 0; 0 < relaxation <= 2;
 * 1 <= threads <= 256. */
enum vt_status vt_params_validate(const struct vt_params *p, struct vt_error *err);

/* Fills the automatic sizes from vol (see above), and the automatic
 * first_stage and metric_source from iso; p must be valid. */
void vt_params_resolve(struct vt_params *p, const struct vt_volume *vol);

/* The length above which the refinement splits an edge: refine_len, or
 * with split_guard at least 2 coarsen_len.  The new vertex halves the
 * edge's metric length, so an edge shorter than that would give two edges
 * the coarsening collapses again: with Table I's pair (0.7, 1.3) every
 * edge of 1.3 to 1.4 would be split and collapsed in every iteration, and
 * would leave the band [1/sqrt2, sqrt2] it was in.  A collapse is refused
 * for the mirror reason when it creates an edge longer than this length
 * (not refine_len: an edge under it is never split, and refusing the
 * collapses that make one of 1.3 to 1.4 left the short edges in place). */
double vt_params_split_len(const struct vt_params *p);

/* Stage count and the TELM of stage s: stages[s]; without stages, telm,
 * after a first stage at first_stage * telm when first_stage (resolved)
 * > 0. */
int vt_params_stage_count(const struct vt_params *p);
/* Whether a later stage of p takes its metric from a fit on the mesh. */
bool vt_params_fits_mesh(const struct vt_params *p);
double vt_params_stage_telm(const struct vt_params *p, int s);

/* Multiplies the TELM of every stage (telm and stages[]) by f. */
void vt_params_scale_telm(struct vt_params *p, double f);

/* The metric parameters of stage s (the stage's TELM, hmin, hmax and
 * stretch of p), for the metric field of that stage. */
struct vt_metric_params vt_params_metric(const struct vt_params *p, int s);

/* The parameters of a job on vol: p_in validated (vt_params_validate) into
 * *p, the volume checked to be meshable (every dimension >= 2 voxels),
 * and the automatic sizes filled in (vt_params_resolve). */
enum vt_status vt_params_for_volume(const struct vt_volume *vol,
                                    const struct vt_params *p_in, struct vt_params *p,
                                    struct vt_error *err);

#endif
