/* The up-front estimate of a job (see estimate.h): the metric volume of
 * every stage's field and the memory of the largest mesh of the run.
 */
#include "estimate.h"

#include <math.h>
#include <stddef.h>

#include "background.h"
#include "metric.h"
#include "remesh.h"
#include "slabs.h"

/* Adapted meshes hold more tets than a perfect unit mesh: measured on the
 * paper's sphere (TELM 2 to 20), 1.6 to 1.8 times the metric-volume count. */
#define VT_TETS_PER_UNIT 2.0

enum vt_status vt_adapt_estimate(const struct vt_volume *vol,
                                 const struct vt_params *p_in, struct vt_estimate *out,
                                 struct vt_error *err)
{
    struct vt_params p;
    enum vt_status rc = vt_params_for_volume(vol, p_in, &p, err);
    if (rc != VT_OK)
        return rc;
    double nvox = (double)vol->nx * vol->ny * vol->nz;
    double hi[3];
    vt_volume_box(vol, hi);
    /* A unit mesh has one tet per sqrt(2)/12 of metric volume, the integral
     * of sqrt(det M): a sum over the voxels of each stage's field (the
     * finest stage decides). */
    double unit = M_SQRT2 / 12.0,
           vvox = vol->spacing_mm[0] * vol->spacing_mm[1] * vol->spacing_mm[2];
    double metric_tets = 0;
    for (int s = 0; s < vt_params_stage_count(&p); s++) {
        struct vt_metric_field *f = NULL;
        if ((rc = vt_background_stage_field(vol, &p, s, &f, err)) != VT_OK)
            return rc;
        double sum = 0;
        for (size_t i = 0; i < (size_t)nvox; i++) {
            const float *m = &f->m[6 * i];
            double mm[6] = {m[0], m[1], m[2], m[3], m[4], m[5]};
            sum += sqrt(fmax(vt_sym3_det(mm), 0.0));
        }
        vt_metric_field_destroy(f);
        metric_tets = fmax(metric_tets, sum * vvox / unit);
    }
    double grid_tets;
    if (p.initial == VT_INITIAL_DUAL)
        grid_tets = 6.0 * (vol->nx - 1) * (vol->ny - 1) * (double)(vol->nz - 1);
    else
        grid_tets = 6.0 * ceil(hi[0] / p.coarse_mm) * ceil(hi[1] / p.coarse_mm) *
                    ceil(hi[2] / p.coarse_mm);
    double expected = VT_TETS_PER_UNIT * metric_tets;
    out->expected_tets = expected;
    out->expected_nv = expected / 5.5;
    /* The largest mesh of the run: the initial one, or the adapted one with
     * the refinement overshoot of a phase (half as many again). */
    double mesh_tets = fmax(grid_tets, 1.5 * expected);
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
        workers = nw * (4.0 * mesh_tets + 4.0 * mesh_tets / 5.5);
    }
    out->peak_bytes = nvox * (4.0 + 24.0) + mesh_tets * 128.0 + mesh_tets / 5.5 * 90.0 +
                      lcache + workers;
    return VT_OK;
}
