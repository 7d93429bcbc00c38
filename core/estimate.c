/* The up-front estimate of a job (see estimate.h): the predicted tet count
 * from the metric complexity of the last stage, the memory of the largest
 * mesh of the run, and the TELM solve of a target tet count.
 */
#include "estimate.h"

#include <math.h>
#include <stddef.h>

#include "background.h"
#include "remesh.h"
#include "slabs.h"

/* Volume of the unit regular tet: a unit mesh has C / UNIT_TET tets. */
#define UNIT_TET (M_SQRT2 / 12.0)
/* Vertices of an adapted mesh per tet (measured: 5.3 to 5.8). */
#define TETS_PER_VERTEX 5.5
/* The TELM solve stops once its bracket or its log count is this close
 * (in log TELM and log count), or after VT_SOLVE_ITERS evaluations. */
#define VT_SOLVE_TOL 1e-12
#define VT_SOLVE_ITERS 100

/* The tets of a mesh adapted to stage s of p: from the complexity, or
 * for an isotropic one from the complexity at the sizes it resolves (the
 * spectrum must have them: 0 otherwise). */
static double stage_tets(const struct vt_spectrum *sp, const struct vt_params *p, int s)
{
    struct vt_metric_params mp = vt_params_metric(p, s);
    if (p->iso)
        return VT_TETS_PER_UNIT_ISO * vt_spectrum_resolved(sp, &mp) / UNIT_TET;
    return VT_TETS_PER_UNIT_ANISO * vt_spectrum_complexity(sp, &mp) / UNIT_TET;
}

double vt_estimate_tets(const struct vt_spectrum *sp, const struct vt_params *p)
{
    return stage_tets(sp, p, vt_params_stage_count(p) - 1);
}

/* p_user with every stage's TELM multiplied by f, resolved on hdr. */
static void scaled(const struct vt_params *p_user, const struct vt_volume *hdr, double f,
                   struct vt_params *out)
{
    *out = *p_user;
    vt_params_scale_telm(out, f);
    vt_params_resolve(out, hdr);
}

void vt_estimate_solve(const struct vt_spectrum *sp, struct vt_params *p)
{
    if (p->target_tets <= 0)
        return;
    struct vt_volume hdr;
    vt_spectrum_grid(sp, &hdr);
    /* the factor applies to the TELM of the last stage (the count's) */
    double t_last = vt_params_stage_telm(p, vt_params_stage_count(p) - 1);
    double lo = log(0.2 / t_last), hi = log(1000.0 / t_last);
    /* every stage stays within the validator's (0, 1000] */
    for (int s = 0; s < p->nstages; s++)
        hi = fmin(hi, log(1000.0 / p->stages[s]));
    /* g(x) = log count(e^x) - log target falls with x; regula falsi with
     * the Illinois rule on the bracket: log count is close to linear in
     * log TELM (slope about -3 between the clamps), so a handful of
     * evaluations of the spectrum reach the root where plain bisection
     * takes fifty.  The root is pinned to VT_SOLVE_TOL, far below any
     * count's meaning, so that the TELM does not depend on the path: a
     * job stored with its solved TELM and the automatic sizes resolved
     * (the server's) is solved again by its worker from another start
     * and another bracket, and a TELM off by 1e-6 of itself was enough
     * for another mesh (the isotropic trunk at 30,000: 27,999 tets in
     * four runs against 31,414 in three from the same parameters). */
    struct vt_params q;
    double goal = log((double)p->target_tets);
    scaled(p, &hdr, exp(lo), &q);
    double glo = log(fmax(vt_estimate_tets(sp, &q), 1e-300)) - goal;
    scaled(p, &hdr, exp(hi), &q);
    double ghi = log(fmax(vt_estimate_tets(sp, &q), 1e-300)) - goal;
    double x = glo <= 0 ? lo : hi; /* out of reach: the nearest end */
    if (glo > 0 && ghi < 0) {
        int side = 0;
        for (int it = 0; it < VT_SOLVE_ITERS && hi - lo > VT_SOLVE_TOL; it++) {
            x = (lo * ghi - hi * glo) / (ghi - glo);
            if (!(x > lo && x < hi))
                x = 0.5 * (lo + hi);
            scaled(p, &hdr, exp(x), &q);
            double g = log(fmax(vt_estimate_tets(sp, &q), 1e-300)) - goal;
            if (fabs(g) < VT_SOLVE_TOL)
                break;
            if (g > 0) {
                lo = x, glo = g;
                if (side == 1)
                    ghi *= 0.5;
                side = 1;
            } else {
                hi = x, ghi = g;
                if (side == -1)
                    glo *= 0.5;
                side = -1;
            }
        }
    }
    vt_params_scale_telm(p, exp(x));
}

void vt_estimate_settle(const struct vt_spectrum *sp, struct vt_params *p)
{
    struct vt_volume hdr;
    vt_spectrum_grid(sp, &hdr);
    vt_estimate_solve(sp, p);
    vt_params_resolve(p, &hdr);
}

/* The points of the grid vt_background_fit_mesh resamples a fitted metric
 * on, for a volume of grid hdr and box hi. */
static double fit_grid_points(const struct vt_volume *hdr, const double hi[3])
{
    int n[3];
    double sp[3];
    if (vt_background_grid(hi, vt_background_fit_n_max(hdr), n, sp) != VT_OK)
        return 0;
    return (double)n[0] * n[1] * n[2];
}

enum vt_status vt_estimate_job(const struct vt_spectrum *sp, const struct vt_params *p_in,
                               struct vt_estimate *out, struct vt_error *err)
{
    struct vt_volume hdr;
    vt_spectrum_grid(sp, &hdr);
    struct vt_params p;
    enum vt_status rc = vt_params_for_volume(&hdr, p_in, &p, err);
    if (rc != VT_OK)
        return rc;
    if (p.target_tets > 0) {
        p = *p_in;
        vt_estimate_settle(sp, &p);
    }
    double nvox = (double)hdr.nx * hdr.ny * hdr.nz;
    double hi[3];
    vt_volume_box(&hdr, hi);
    int last = vt_params_stage_count(&p) - 1;
    struct vt_metric_params mp = vt_params_metric(&p, last);
    out->telm = mp.telm;
    out->complexity = vt_spectrum_complexity(sp, &mp);
    out->resolved = p.iso ? vt_spectrum_resolved(sp, &mp) : 0;
    double expected = vt_estimate_tets(sp, &p);
    /* an earlier, finer stage may be the largest mesh of the run */
    double largest = expected, before_last = 0;
    for (int s = 0; s < last; s++) {
        before_last = stage_tets(sp, &p, s);
        largest = fmax(largest, before_last);
    }
    /* a target_tets run keeps the mesh its last stage starts from (for a
     * restart): connectivity and adjacency 32 B per tet, 82 B per vertex */
    double kept = p.target_tets > 0 ? before_last * (32.0 + 82.0 / TETS_PER_VERTEX) : 0;
    double grid_tets;
    if (p.initial == VT_INITIAL_DUAL)
        grid_tets = 6.0 * (hdr.nx - 1) * (hdr.ny - 1) * (double)(hdr.nz - 1);
    else
        grid_tets = 6.0 * ceil(hi[0] / p.coarse_mm) * ceil(hi[1] / p.coarse_mm) *
                    ceil(hi[2] / p.coarse_mm);
    out->expected_tets = expected;
    out->expected_nv = expected / TETS_PER_VERTEX;
    /* The largest mesh of the run: the initial one, or the adapted one with
     * the refinement overshoot of a phase (half as many again). */
    double mesh_tets = fmax(grid_tets, 1.5 * largest);
    out->largest_tets = mesh_tets;
    /* volume 4 B + field 24 B per voxel; per tet: connectivity and
     * adjacency 32 B, the quality and non-conformity caches, swap memo and
     * visit marks 24 B, statistics and edge work arrays ~72 B (measured on
     * the 100^3 dual grid on 2 threads: 837 MiB at peak, 884 MiB
     * estimated); per vertex ~90 B. */
    /* the length cache: two slots per edge (1.2 per tet), up to its cap */
    double lcache = fmin(2.4 * mesh_tets, (double)((size_t)1 << VT_LSLOTS_MAX_LOG2)) *
                    (double)sizeof(struct vt_len_slot);
    /* a bulk coarsening pass (about 1.2 edges per tet, nearly all short on
     * a dual grid): per slab worker, tet and vertex marks (a worker has no
     * length cache) */
    double workers = 0;
    if (p.bulk_min > 0 && 1.2 * mesh_tets >= p.bulk_min) {
        int nw = p.threads < VT_SLABS / 2 ? p.threads : VT_SLABS / 2;
        workers = nw * (4.0 * mesh_tets + 4.0 * mesh_tets / TETS_PER_VERTEX);
    }
    /* The background: the image field, 24 B a voxel; or, for the later
     * stages of metric_source "mesh", the fit resampled on a grid of the
     * volume's largest dimension along the box's longest side, isotropic
     * (vt_background_fit_mesh), which the image field is freed for: per
     * point, its intensity 4 B, metric 24 B and a hit mark.  A volume of
     * thick slices gets more points than voxels there: the 352x352x70 trunk
     * at 1x1x3 mm gets a 352x352x208 grid, 747 MB (852 MB peak resident,
     * against 331 MB with the image field only). */
    double background = nvox * 24.0;
    if (last > 0 && p.metric_source == VT_METRIC_SOURCE_MESH)
        background = fmax(background, 29.0 * fit_grid_points(&hdr, hi));
    out->peak_bytes = nvox * 4.0 + background + mesh_tets * 128.0 +
                      mesh_tets / TETS_PER_VERTEX * 90.0 + lcache + workers + kept;
    return VT_OK;
}

enum vt_status vt_adapt_estimate(const struct vt_volume *vol, const struct vt_params *p,
                                 struct vt_estimate *out, struct vt_error *err)
{
    struct vt_params q;
    enum vt_status rc = vt_params_for_volume(vol, p, &q, err);
    if (rc != VT_OK)
        return rc;
    struct vt_spectrum *sp = NULL;
    if ((rc = vt_spectrum_create(&sp, vol, q.hessian_rings, q.threads, q.iso)) != VT_OK)
        return vt_error_set(err, rc, "Hessian spectrum: %s", vt_status_message(rc));
    rc = vt_estimate_job(sp, p, out, err);
    vt_spectrum_destroy(sp);
    return rc;
}
