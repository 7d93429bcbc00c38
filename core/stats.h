/* Statistics of a mesh against a background metric (DESIGN.md section 6):
 * integrated metric edge lengths, metric quality and non-conformity (the
 * paper's Eq. 9), as the progress hook and the reports carry them.
 *
 * Everything here is a pure function of the mesh and the field: the
 * numbers are bitwise the same for any thread count (per-item work in
 * fixed chunks, sums reduced in chunk order).
 */
#ifndef VT_STATS_H
#define VT_STATS_H

#include <stdint.h>

#include "edgelength.h"
#include "mesh.h"
#include "metric.h"
#include "params.h"
#include "status.h"

#define VT_HIST_BINS 20

enum vt_phase {
    VT_PHASE_INIT = 0,
    VT_PHASE_SMOOTH,
    VT_PHASE_REFINE,
    VT_PHASE_COARSEN,
    VT_PHASE_DONE
};

/* "init", "smooth", "refine", "coarsen", "done". */
const char *vt_phase_name(enum vt_phase ph);

struct vt_stats {
    int64_t nv, nt;
    /* metric edge lengths, integrated against the background field */
    int64_t n_edges;
    double len_mean, len_std, len_min, len_max;
    double len_in_band;  /* share within [1/sqrt2, sqrt2] */
    double len_hist_max; /* histogram covers [0, len_hist_max) in VT_HIST_BINS bins */
    int64_t len_hist[VT_HIST_BINS];
    /* metric quality in [0,1] */
    double q_min, q_mean;
    int64_t q_hist[VT_HIST_BINS];
    /* non-conformity, paper Eq. 9, over the tets where it is finite; tets
     * whose M_K does not exist (flat in the metric) are counted apart */
    double nc_mean, nc_median, nc_max;
    int64_t nc_infinite;
    /* operations done so far (whole run) */
    int64_t n_split, n_collapse, n_swap, n_move;
    double elapsed_s;
    int stage, nstages, iteration;
    double telm; /* TELM of the stage (solved when the job names target_tets) */
    /* A run of several stages: the TELM each stage ran at, of the stages
     * run so far (n_stage_telms).  A target's correction reruns the last
     * stage at another TELM and keeps the earlier ones as they ran, so that
     * these, given back as `stages`, give the same mesh where telm alone
     * (with first_stage or the stages scaled from it) does not. */
    double stage_telms[VT_MAX_STAGES];
    int n_stage_telms;
    double predicted_tets; /* the count predicted for a target_tets job; 0 otherwise */
    enum vt_phase phase;
    double progress; /* in [0,1], never decreases within a run */
};

/* Statistics of mesh m against field f (edge lengths integrated along each
 * edge), with nthreads threads (result independent of nthreads).  Fills the
 * geometric fields of st; leaves the counters and phase fields alone. */
enum vt_status vt_stats_compute(const struct vt_mesh *m, const struct vt_metric_field *f,
                                int nthreads, struct vt_stats *st);

/* Per-tet quality and non-conformity arrays (nt entries each, caller-owned
 * output buffers of length m->nt) for writers; either may be NULL. */
void vt_mesh_cell_measures(const struct vt_mesh *m, double *quality, double *nonconf);

/* Integrated metric lengths of the ne edges in pairs, on nthreads threads. */
enum vt_status vt_edge_lengths(const struct vt_mesh *m, const struct vt_length_accel *acc,
                               const vt_idx *pairs, int64_t ne, int nthreads,
                               double *len);

/* The counts (nv, nt, n_edges) and the length statistics of st only (the
 * others left as they are), from the integrated lengths of m's ne edges. */
enum vt_status vt_stats_lengths_only(const struct vt_mesh *m, const double *len,
                                     int64_t ne, int nthreads, struct vt_stats *st);

/* The statistics of m given the integrated lengths of its ne edges and, if
 * not NULL, the qualities of its tets and their non-conformities (per
 * slot, vt_remesh's caches tq and tnc: a negative tnc entry is measured
 * and stored). */
enum vt_status vt_stats_from_lengths(const struct vt_mesh *m, const double *len,
                                     int64_t ne, const double *tq, double *tnc,
                                     int nthreads, struct vt_stats *st);

#endif
