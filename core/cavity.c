/* The cavity replacement (see cavity.h): the one place where the
 * topology of a mesh changes.  It checks, before writing anything, that
 * the new tets close up exactly against the outside of the old set, so an
 * operator that would tear or overlap the mesh is refused instead of
 * corrupting it.  Face keys of the outer faces and of the new tets meet in
 * one open-addressing table sized for the cavity; a collapse reads its new
 * adjacency off the old one instead (vt_cavity_apply_collapse).
 */
#include "cavity.h"

#include <stdlib.h>
#include <string.h>

#include "remesh.h"

static void sort3(vt_idx k[3])
{
    vt_idx x;
    if (k[0] > k[1])
        x = k[0], k[0] = k[1], k[1] = x;
    if (k[1] > k[2])
        x = k[1], k[1] = k[2], k[2] = x;
    if (k[0] > k[1])
        x = k[0], k[0] = k[1], k[1] = x;
}

static void tet_face_key(const vt_idx *tv, int f, vt_idx k[3])
{
    k[0] = tv[VT_FACE[f][0]];
    k[1] = tv[VT_FACE[f][1]];
    k[2] = tv[VT_FACE[f][2]];
    sort3(k);
}

/* The table slot of face key k: its entry, or the empty slot where it
 * goes (nslot a power of two, never full). */
static struct vt_face_slot *face_slot(struct vt_face_slot *hs, int nslot,
                                      const vt_idx k[3])
{
    uint32_t h = (uint32_t)k[0] * 0x9E3779B1u ^ (uint32_t)k[1] * 0x85EBCA77u ^
                 (uint32_t)k[2] * 0xC2B2AE3Du;
    for (uint32_t s = (h ^ h >> 15) & (uint32_t)(nslot - 1);;
         s = (s + 1) & (uint32_t)(nslot - 1)) {
        struct vt_face_slot *e = &hs[s];
        if (e->n < 0 || (e->k[0] == k[0] && e->k[1] == k[1] && e->k[2] == k[2]))
            return e;
    }
}

/* Whether face k belongs to a live tet outside the cavity (its tets carry
 * the current tet mark). */
static bool face_outside(struct vt_remesh *r, const vt_idx k[3])
{
    struct vt_mesh *m = r->m;
    if (m->v2t[k[0]] == VT_NONE)
        return false;
    int n = vt_mesh_ball(m, k[0], &r->scratch.ball2,
                         &r->scratch.ball2_cap); /* rare: boundary only */
    for (int i = 0; i < n; i++) {
        vt_idx t = r->scratch.ball2[i];
        if (r->scratch.tmark[t] == r->scratch.tgen)
            continue;
        int hits = 0;
        for (int j = 0; j < 4; j++)
            hits += m->tv[4 * t + j] == k[1] || m->tv[4 * t + j] == k[2];
        if (hits == 2)
            return true;
    }
    return n < 0; /* allocation failure: refuse, to be safe */
}

static enum vt_status cavity_write(struct vt_remesh *r, const vt_idx *old, int nold,
                                   const vt_idx *new_tv, int nnew, const double *newq,
                                   int nf);

static bool in_box(const double *x, const double lo[3], const double hi[3])
{
    return x[0] >= lo[0] && x[0] <= hi[0] && x[1] >= lo[1] && x[1] <= hi[1] &&
           x[2] >= lo[2] && x[2] <= hi[2];
}

bool vt_cavity_within(const struct vt_mesh *m, const vt_idx *old, int nold,
                      const double lo[3], const double hi[3])
{
    for (int i = 0; i < nold; i++)
        for (int k = 0; k < 4; k++)
            if (!in_box(&m->xyz[3 * m->tv[4 * old[i] + k]], lo, hi))
                return false;
    /* a neighbour across face f shares that face's three vertices, just
     * checked: only its own fourth one, opposite its face (slot a), is new */
    for (int i = 0; i < nold; i++)
        for (int f = 0; f < 4; f++) {
            vt_idx a = m->tadj[4 * old[i] + f];
            if (a != VT_NONE && !in_box(&m->xyz[3 * m->tv[a]], lo, hi))
                return false;
        }
    return true;
}

enum vt_status vt_cavity_apply(struct vt_remesh *r, const vt_idx *old, int nold,
                               const vt_idx *new_tv, int nnew, const double *newq)
{
    struct vt_mesh *m = r->m;
    if (nold > VT_CAVITY_MAX || nnew > VT_CAVITY_MAX)
        return VT_EINVALIDMESH;
    if (r->box_lo && !vt_cavity_within(m, old, nold, r->box_lo, r->box_hi)) {
        r->deferred = true;
        return VT_EINVALIDMESH;
    }
    /* mark the old tets: a face whose neighbour is unmarked is outer */
    if (vt_remesh_tmark_begin(r) != VT_OK)
        return VT_ENOMEM;
    for (int i = 0; i < nold; i++)
        r->scratch.tmark[old[i]] = r->scratch.tgen;
    int nf = 0;
    for (int i = 0; i < nold; i++)
        for (int f = 0; f < 4; f++) {
            vt_idx a = m->tadj[4 * old[i] + f];
            if (a == VT_NONE || r->scratch.tmark[a / 4] == r->scratch.tgen)
                continue;
            tet_face_key(&m->tv[4 * old[i]], f, r->scratch.faces[nf].k);
            r->scratch.faces[nf].outer = a;
            r->scratch.faces[nf].used = 0;
            nf++;
        }
    /* Every face key, outer and new, in one open-addressing table sized
     * for this cavity: an outer face must be matched by exactly one new
     * face, a face not on the outside by a second new face (internal) or
     * by none (then it must be a box face no outer tet holds). */
    int nslot = 16;
    while (nslot < 2 * (nf + 4 * nnew))
        nslot *= 2;
    struct vt_face_slot *hs = r->scratch.fslot;
    for (int s = 0; s < nslot; s++)
        hs[s].n = -1;
    for (int j = 0; j < nf; j++) {
        struct vt_face_slot *h = face_slot(hs, nslot, r->scratch.faces[j].k);
        if (h->n >= 0)
            return VT_EINVALIDMESH; /* the same face outside twice */
        *h = (struct vt_face_slot){{r->scratch.faces[j].k[0], r->scratch.faces[j].k[1],
                                    r->scratch.faces[j].k[2]},
                                   j,
                                   0,
                                   {-1, -1}};
    }
    vt_idx *keys = r->scratch.newkeys;
    for (int i = 0; i < 4 * nnew; i++) {
        vt_idx *k = &keys[3 * i];
        tet_face_key(&new_tv[4 * (i / 4)], i % 4, k);
        struct vt_face_slot *h = face_slot(hs, nslot, k);
        if (h->n < 0)
            *h = (struct vt_face_slot){{k[0], k[1], k[2]}, -1, 0, {-1, -1}};
        if (h->n == 2)
            return VT_EINVALIDMESH; /* a face in three tets */
        h->face[h->n++] = i;
    }
    /* newadj[4i+f]: >= 0 outer slot, -2 - (4j+g) internal, VT_NONE boundary. */
    for (int i = 0; i < 4 * nnew; i++) {
        const vt_idx *k = &keys[3 * i];
        const struct vt_face_slot *h = face_slot(hs, nslot, k);
        if (h->outer >= 0) {
            if (h->n != 1)
                return VT_EINVALIDMESH;
            r->scratch.faces[h->outer].used = 1;
            r->scratch.newadj[i] = r->scratch.faces[h->outer].outer;
        } else if (h->n == 2) {
            r->scratch.newadj[i] = -2 - h->face[h->face[0] == i];
        } else {
            uint8_t common = m->vbnd[k[0]] & m->vbnd[k[1]] & m->vbnd[k[2]];
            if (!common || face_outside(r, k))
                return VT_EINVALIDMESH;
            r->scratch.newadj[i] = VT_NONE;
        }
    }
    for (int j = 0; j < nf; j++)
        if (r->scratch.faces[j].used != 1)
            return VT_EINVALIDMESH;
    return cavity_write(r, old, nold, new_tv, nnew, newq, nf);
}

/* The write half of a cavity rewrite, once r->scratch.newadj holds the new tets'
 * adjacency (as vt_cavity_apply codes it) and r->scratch.faces[0..nf) the outer
 * faces in the order of the old tets and their faces. */
static enum vt_status cavity_write(struct vt_remesh *r, const vt_idx *old, int nold,
                                   const vt_idx *new_tv, int nnew, const double *newq,
                                   int nf)
{
    struct vt_mesh *m = r->m;
    /* Checked: now write.  Reserve first so that nothing can fail midway;
     * free before adding so that the new tets reuse the slots.  The new
     * tets take free slots first (vt_mesh_add_tet pops the free list), so
     * only those beyond the free ones and the old ones need new room: a
     * swap on a full 5.8 M-tet grid must not double its arrays. */
    int64_t extra = (int64_t)nnew - nold - (int64_t)m->nt_free;
    if (extra > 0 && r->worker) {
        r->deferred = true;
        return VT_EINVALIDMESH;
    }
    vt_idx need = m->nt + (vt_idx)(extra > 0 ? extra : 0);
    if (vt_remesh_vmark_begin(r) != VT_OK || /* for the v2t repair below */
        vt_mesh_reserve(m, m->nv, need) != VT_OK ||
        (r->cache.tq && vt_remesh_cover_tets(r, need) != VT_OK))
        return VT_ENOMEM;
    if (r->record_created && r->ncreated + nnew > r->created_cap) {
        int64_t nc = 2 * (r->ncreated + nnew) + 256;
        vt_idx *p = realloc(r->created, (size_t)nc * sizeof *p);
        if (!p)
            return VT_ENOMEM;
        r->created = p;
        r->created_cap = nc;
    }
    vt_idx oldv[4 * VT_CAVITY_MAX];
    int noldv = 0;
    for (int i = 0; i < nold; i++) {
        for (int k = 0; k < 4; k++)
            oldv[noldv++] = m->tv[4 * old[i] + k];
        vt_mesh_free_tet(m, old[i]);
    }
    /* the swap memo: every vertex of an old tet (a collapse drops tets
     * whose other vertices need not appear in any new one) and the new
     * vertex of a split */
    r->clock++;
    for (int i = 0; i < noldv; i++)
        vt_remesh_changed(r, oldv[i]);
    for (int i = 0; i < 4 * nnew; i++)
        vt_remesh_changed(r, new_tv[i]);
    vt_idx ids[VT_CAVITY_MAX];
    for (int i = 0; i < nnew; i++) {
        vt_mesh_add_tet(m, &new_tv[4 * i], &ids[i]); /* capacity reserved above */
        if (r->cache.tq) {
            r->cache.tq[ids[i]] = newq ? newq[i] : vt_remesh_tet_quality(m, ids[i]);
            r->cache.tnc[ids[i]] = -1;
            r->cache.tswapfail[ids[i]] = 0;
        }
        if (r->record_created)
            r->created[r->ncreated++] = ids[i];
    }
    for (int i = 0; i < nnew; i++)
        for (int f = 0; f < 4; f++) {
            vt_idx a = r->scratch.newadj[4 * i + f];
            vt_idx slot = 4 * ids[i] + f;
            if (a == VT_NONE) {
                m->tadj[slot] = VT_NONE;
            } else if (a >= 0) {
                m->tadj[slot] = a;
                m->tadj[a] = slot;
            } else {
                int pj = -2 - a;
                m->tadj[slot] = 4 * ids[pj / 4] + pj % 4;
            }
            vt_remesh_touch(r, new_tv[4 * i + f]);
        }
    /* Vertices of the old tets whose v2t died: point them at the outer
     * neighbour of the first outer face that holds them (marked pending,
     * then one walk over the faces). */
    int npending = 0;
    for (int i = 0; i < noldv; i++) {
        vt_idx v = oldv[i];
        if (m->vflag[v] & VT_VDEAD)
            continue;
        vt_idx t = m->v2t[v];
        if (t != VT_NONE && vt_mesh_tet_live(m, t) &&
            (m->tv[4 * t] == v || m->tv[4 * t + 1] == v || m->tv[4 * t + 2] == v ||
             m->tv[4 * t + 3] == v))
            continue;
        m->v2t[v] = VT_NONE;
        r->scratch.vmark[v] = r->scratch.vgen;
        npending++;
    }
    for (int j = 0; j < nf && npending > 0; j++)
        for (int c = 0; c < 3; c++) {
            vt_idx v = r->scratch.faces[j].k[c];
            if (r->scratch.vmark[v] == r->scratch.vgen && m->v2t[v] == VT_NONE) {
                m->v2t[v] = r->scratch.faces[j].outer / 4;
                npending--;
            }
        }
    return VT_OK;
}

static bool holds(const vt_idx *tv, vt_idx v)
{
    return tv[0] == v || tv[1] == v || tv[2] == v || tv[3] == v;
}

static int index_in(const vt_idx *tv, vt_idx v)
{
    return tv[0] == v ? 0 : tv[1] == v ? 1 : tv[2] == v ? 2 : 3;
}

enum vt_status vt_cavity_apply_collapse(struct vt_remesh *r,
                                        const struct vt_cavity_plan *pl, vt_idx a,
                                        vt_idx b)
{
    struct vt_mesh *m = r->m;
    const vt_idx *old = pl->old;
    int nold = pl->nold, nnew = pl->nnew;
    if (nold > VT_CAVITY_MAX || nnew > VT_CAVITY_MAX)
        return VT_EINVALIDMESH;
    /* The outer faces, in vt_cavity_apply's order: the cavity is a's ball,
     * so a neighbour is outside exactly when it does not hold a. */
    int nf = 0;
    for (int i = 0; i < nold; i++)
        for (int f = 0; f < 4; f++) {
            vt_idx o = m->tadj[4 * old[i] + f];
            if (o == VT_NONE || holds(&m->tv[4 * (o / 4)], a))
                continue;
            for (int c = 0; c < 3; c++)
                r->scratch.faces[nf].k[c] = m->tv[4 * old[i] + VT_FACE[f][c]];
            r->scratch.faces[nf].outer = o;
            nf++;
        }
    /* New tet j is old tet src[j] (the j-th not holding b) with a turned
     * into b, its vertices in the same places: across face f it meets
     * - what the old tet met, when that is outside, the box, or another
     *   surviving tet (then that tet's new self);
     * - through a dying tet T = abxy (its face opposite b), the neighbour of
     *   T's face opposite a, which is outside or the box.
     * A dying tet whose face opposite b is on the box while its face
     * opposite a has an outside neighbour would leave that face unmatched:
     * refused, as vt_cavity_apply refuses it.  So is a face (a x y) on the
     * box whose image (b x y) an outside tet already holds. */
    vt_idx src[VT_CAVITY_MAX];
    int nsrc = 0;
    bool marked = false;
    for (int i = 0; i < nold; i++) {
        const vt_idx *tv = &m->tv[4 * old[i]];
        if (!holds(tv, b)) {
            src[nsrc++] = old[i];
            continue;
        }
        if (m->tadj[4 * old[i] + index_in(tv, b)] == VT_NONE &&
            m->tadj[4 * old[i] + index_in(tv, a)] != VT_NONE)
            return VT_EINVALIDMESH;
    }
    if (nsrc != nnew)
        return VT_EINVALIDMESH;
    for (int j = 0; j < nnew; j++)
        for (int f = 0; f < 4; f++) {
            vt_idx o = m->tadj[4 * src[j] + f];
            vt_idx *na = &r->scratch.newadj[4 * j + f];
            if (o == VT_NONE) {
                *na = VT_NONE;
                if (m->tv[4 * src[j] + f] == a)
                    continue; /* the face without a: unchanged */
                vt_idx k[3];
                tet_face_key(&pl->newtv[4 * j], f, k);
                if (!marked) {
                    if (vt_remesh_tmark_begin(r) != VT_OK)
                        return VT_ENOMEM;
                    for (int i = 0; i < nold; i++)
                        r->scratch.tmark[old[i]] = r->scratch.tgen;
                    marked = true;
                }
                if (face_outside(r, k))
                    return VT_EINVALIDMESH;
                continue;
            }
            const vt_idx *ot = &m->tv[4 * (o / 4)];
            if (!holds(ot, a)) {
                *na = o;
            } else if (holds(ot, b)) {
                *na = m->tadj[o - o % 4 + index_in(ot, a)];
            } else {
                int jj = 0;
                while (src[jj] != o / 4)
                    jj++;
                *na = -2 - (4 * jj + o % 4);
            }
        }
    return cavity_write(r, old, nold, pl->newtv, nnew, pl->q, nf);
}
