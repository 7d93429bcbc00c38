/* The cavity replacement: the one place where the topology of a mesh
 * changes (ADAPTATION-NOTES.md, "Data that makes the operators cheap").
 * Every operator gathers a cavity (the ball of a vertex or the shell of an
 * edge), plans the tets that replace it, and hands old and new tets to
 * vt_cavity_apply(), which checks that the new set closes up exactly
 * against the outside of the old one and then rewires the adjacency
 * locally; on any mismatch nothing is changed and the operation is simply
 * refused.  The caches of the remesh context (qualities, swap memo, touched
 * stamps, created tets) follow every rewrite.  remesh.h includes this
 * header.
 */
#ifndef VT_CAVITY_H
#define VT_CAVITY_H

#include <stdbool.h>

#include "mesh.h"
#include "status.h"

struct vt_remesh;

/* Most tets a cavity may hold; larger balls are left alone. */
#define VT_CAVITY_MAX 512

struct vt_cavity_face {
    vt_idx k[3];  /* sorted vertex ids */
    vt_idx outer; /* 4*tet+face of the outside neighbour */
    int used;
};

/* A face key in vt_cavity_apply's table: the outer face holding it (index
 * into faces, or -1) and the n <= 2 new faces (4*tet+face) that have it;
 * n < 0 marks an empty slot. */
struct vt_face_slot {
    vt_idx k[3];
    int outer, n;
    int face[2];
};

/* Slots of vt_cavity_apply's face table: at least twice the faces of the
 * largest cavity, old outer ones and new ones. */
#define VT_FSLOTS (2 * (4 * VT_CAVITY_MAX + 4 * VT_CAVITY_MAX))

/* A prepared replacement: the old tets and the new ones, with the worst
 * quality of the new set. */
struct vt_cavity_plan {
    int nold, nnew;
    double qmin;
    vt_idx old[VT_CAVITY_MAX];
    vt_idx newtv[4 * VT_CAVITY_MAX];
    double q[VT_CAVITY_MAX]; /* quality of each new tet, when the operator has it */
};

/* Replaces the old tets (all live, distinct) by the nnew tets of new_tv
 * (4 ids each, positively oriented, already checked valid).  The outer
 * faces of the old set must each be matched by exactly one new face; a new
 * face matched by nothing must lie on a box plane and must not be a face of
 * any tet outside the cavity.  On any mismatch nothing is changed and
 * VT_EINVALIDMESH is returned (the operator is simply refused).  Touches
 * (stamps) every vertex of the new tets.  newq, when not NULL, holds the
 * qualities of the new tets for the cache (else they are evaluated). */
enum vt_status vt_cavity_apply(struct vt_remesh *r, const vt_idx *old, int nold,
                               const vt_idx *new_tv, int nnew, const double *newq);

/* vt_cavity_apply for the collapse of a into b planned in pl (its old
 * tets a's ball, its new ones the tets not holding b with a turned into
 * b, in the order of the ball): the same checks and the same result,
 * with the new adjacency read off the old one instead of matched by face
 * keys. */
enum vt_status vt_cavity_apply_collapse(struct vt_remesh *r,
                                        const struct vt_cavity_plan *pl, vt_idx a,
                                        vt_idx b);

/* Whether the old tets of a rewrite and their outer neighbours, whose
 * adjacency it changes, have all their vertices in the box.  The old tets
 * are checked first: only once their vertices are known to be in the box
 * is reading a neighbour across one of their faces known to be safe (see
 * vt_op_collapse_in). */
bool vt_cavity_within(const struct vt_mesh *m, const vt_idx *old, int nold,
                      const double lo[3], const double hi[3]);

#endif
