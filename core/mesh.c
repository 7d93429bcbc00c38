/* Tetrahedral mesh of a box: storage, adjacency, traversal, invariants.
 *
 * The arrays grow geometrically; callers keep indices, never pointers.
 * Adjacency is rebuilt in O(nt) by bucketing faces under their smallest
 * vertex (a counting sort), then pairing inside each bucket, which stays
 * small (a vertex is the smallest of a few dozen faces at most).  The
 * operators in adapt_*.c maintain adjacency locally afterwards.
 */
#include "mesh.h"

#include <math.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "parallel.h"

const int VT_FACE[4][3] = {{1, 2, 3}, {0, 2, 3}, {0, 1, 3}, {0, 1, 2}};

static enum vt_status grow(void **p, size_t elem, vt_idx n)
{
    void *q = vt_big_realloc(*p, elem * (size_t)(n > 0 ? n : 1));
    if (!q)
        return VT_ENOMEM;
    *p = q;
    return VT_OK;
}

enum vt_status vt_mesh_reserve(struct vt_mesh *m, vt_idx nv, vt_idx nt)
{
    if (nv > m->nv_cap) {
        vt_idx cap = m->nv_cap * 2 > nv ? m->nv_cap * 2 : nv;
        if (grow((void **)&m->xyz, 3 * sizeof(double), cap) ||
            grow((void **)&m->met, 6 * sizeof(double), cap) ||
            grow((void **)&m->val, sizeof(float), cap) ||
            grow((void **)&m->vbnd, sizeof(uint8_t), cap) ||
            grow((void **)&m->vflag, sizeof(uint8_t), cap) ||
            grow((void **)&m->v2t, sizeof(vt_idx), cap))
            return VT_ENOMEM;
        m->nv_cap = cap;
    }
    if (nt > m->nt_cap) {
        vt_idx cap = m->nt_cap * 2 > nt ? m->nt_cap * 2 : nt;
        if (grow((void **)&m->tv, 4 * sizeof(vt_idx), cap) ||
            grow((void **)&m->tadj, 4 * sizeof(vt_idx), cap))
            return VT_ENOMEM;
        m->nt_cap = cap;
    }
    return VT_OK;
}

enum vt_status vt_mesh_create(struct vt_mesh **out, const double box_hi[3], vt_idx nv_cap,
                              vt_idx nt_cap)
{
    struct vt_mesh *m = calloc(1, sizeof *m);
    if (!m)
        return VT_ENOMEM;
    memcpy(m->box_hi, box_hi, sizeof m->box_hi);
    m->free_head = m->free_tail = VT_NONE;
    if (vt_mesh_reserve(m, nv_cap > 0 ? nv_cap : 16, nt_cap > 0 ? nt_cap : 16)) {
        vt_mesh_destroy(m);
        return VT_ENOMEM;
    }
    *out = m;
    return VT_OK;
}

enum vt_status vt_mesh_clone(const struct vt_mesh *m, struct vt_mesh **out)
{
    struct vt_mesh *c;
    enum vt_status st = vt_mesh_create(&c, m->box_hi, m->nv, m->nt);
    if (st != VT_OK)
        return st;
    c->nv = m->nv;
    c->nt = m->nt;
    c->nt_free = m->nt_free;
    c->free_head = m->free_head;
    c->free_tail = m->free_tail;
    size_t nv = (size_t)m->nv, nt = (size_t)m->nt;
    memcpy(c->xyz, m->xyz, nv * 3 * sizeof *m->xyz);
    memcpy(c->met, m->met, nv * 6 * sizeof *m->met);
    memcpy(c->val, m->val, nv * sizeof *m->val);
    memcpy(c->vbnd, m->vbnd, nv * sizeof *m->vbnd);
    memcpy(c->vflag, m->vflag, nv * sizeof *m->vflag);
    memcpy(c->v2t, m->v2t, nv * sizeof *m->v2t);
    memcpy(c->tv, m->tv, nt * 4 * sizeof *m->tv);
    memcpy(c->tadj, m->tadj, nt * 4 * sizeof *m->tadj);
    *out = c;
    return VT_OK;
}

void vt_mesh_destroy(struct vt_mesh *m)
{
    if (!m)
        return;
    free(m->xyz);
    free(m->met);
    free(m->val);
    free(m->vbnd);
    free(m->vflag);
    free(m->v2t);
    free(m->tv);
    free(m->tadj);
    free(m);
}

vt_idx vt_mesh_nv_live(const struct vt_mesh *m)
{
    vt_idx n = 0;
    for (vt_idx v = 0; v < m->nv; v++)
        n += !(m->vflag[v] & VT_VDEAD);
    return n;
}

uint8_t vt_mesh_box_planes(const struct vt_mesh *m, const double p[3], double tol)
{
    uint8_t b = 0;
    for (int d = 0; d < 3; d++) {
        if (fabs(p[d]) <= tol)
            b |= (uint8_t)(1u << (2 * d));
        if (fabs(p[d] - m->box_hi[d]) <= tol)
            b |= (uint8_t)(1u << (2 * d + 1));
    }
    return b;
}

/* Plane tolerance: vertices are placed on planes exactly (coordinates are
 * copied, never recomputed), so this only absorbs input rounding. */
double vt_mesh_plane_tol(const struct vt_mesh *m)
{
    return 1e-9 * fmax(m->box_hi[0], fmax(m->box_hi[1], m->box_hi[2]));
}

/* Writes vertex slot v (within capacity): position snapped to its box
 * planes, metric (identity when NULL), intensity, no flag. */
static void set_vertex(struct vt_mesh *m, vt_idx v, const double p[3],
                       const double met[6], float val)
{
    static const double ident[6] = {1, 0, 0, 1, 0, 1};
    memcpy(&m->xyz[3 * v], p, 3 * sizeof(double));
    memcpy(&m->met[6 * v], met ? met : ident, 6 * sizeof(double));
    m->val[v] = val;
    m->vbnd[v] = vt_mesh_box_planes(m, p, vt_mesh_plane_tol(m));
    /* Snap to the planes so that later plane tests are exact. */
    for (int d = 0; d < 3; d++) {
        if (m->vbnd[v] & (1u << (2 * d)))
            m->xyz[3 * v + d] = 0.0;
        if (m->vbnd[v] & (1u << (2 * d + 1)))
            m->xyz[3 * v + d] = m->box_hi[d];
    }
    m->vflag[v] = 0;
}

enum vt_status vt_mesh_add_vertex(struct vt_mesh *m, const double p[3],
                                  const double met[6], float val, vt_idx *out)
{
    if (m->nv == INT32_MAX)
        return VT_ENOMEM;
    if (vt_mesh_reserve(m, m->nv + 1, m->nt))
        return VT_ENOMEM;
    vt_idx v = m->nv++;
    set_vertex(m, v, p, met, val);
    m->v2t[v] = VT_NONE;
    *out = v;
    return VT_OK;
}

enum vt_status vt_mesh_add_tet(struct vt_mesh *m, const vt_idx v[4], vt_idx *out)
{
    vt_idx t;
    if (m->free_head != VT_NONE) {
        t = m->free_head;
        m->free_head = m->tadj[4 * t];
        m->nt_free--;
        if (m->free_head == VT_NONE)
            m->free_tail = VT_NONE;
    } else {
        if (m->nt == INT32_MAX / 4)
            return VT_ENOMEM;
        if (vt_mesh_reserve(m, m->nv, m->nt + 1))
            return VT_ENOMEM;
        t = m->nt++;
    }
    for (int i = 0; i < 4; i++) {
        m->tv[4 * t + i] = v[i];
        m->tadj[4 * t + i] = VT_NONE;
        m->v2t[v[i]] = t;
    }
    *out = t;
    return VT_OK;
}

void vt_mesh_free_tet(struct vt_mesh *m, vt_idx t)
{
    for (int i = 0; i < 4; i++) {
        m->tv[4 * t + i] = VT_NONE;
        m->tadj[4 * t + i] = VT_NONE;
    }
    if (m->free_head == VT_NONE)
        m->free_tail = t;
    m->tadj[4 * t] = m->free_head;
    m->free_head = t;
    m->nt_free++;
}

/* The three vertices of face f of tet t, sorted ascending. */
static void face_key(const struct vt_mesh *m, vt_idx t, int f, vt_idx k[3])
{
    vt_idx a = m->tv[4 * t + VT_FACE[f][0]], b = m->tv[4 * t + VT_FACE[f][1]],
           c = m->tv[4 * t + VT_FACE[f][2]], x;
    if (a > b)
        x = a, a = b, b = x;
    if (b > c)
        x = b, b = c, c = x;
    if (a > b)
        x = a, a = b, b = x;
    k[0] = a, k[1] = b, k[2] = c;
}

enum vt_status vt_mesh_build_adjacency(struct vt_mesh *m, struct vt_error *err)
{
    enum vt_status st = VT_OK;
    size_t nf = 4 * (size_t)m->nt;
    vt_idx *start = calloc((size_t)m->nv + 1, sizeof *start);
    vt_idx *slot = malloc((nf > 0 ? nf : 1) * sizeof *slot);
    uint64_t *key = NULL; /* a bucket's face keys, key_cap of them */
    vt_idx key_cap = 0;
    if (!start || !slot) {
        st = vt_error_set(err, VT_ENOMEM, "adjacency: out of memory for %zu faces", nf);
        goto fail;
    }
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        for (int f = 0; f < 4; f++) {
            vt_idx k[3];
            face_key(m, t, f, k);
            start[k[0] + 1]++;
            m->tadj[4 * t + f] = VT_NONE;
        }
        for (int i = 0; i < 4; i++)
            m->v2t[m->tv[4 * t + i]] = t;
    }
    for (vt_idx v = 0; v < m->nv; v++)
        start[v + 1] += start[v];
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        for (int f = 0; f < 4; f++) {
            vt_idx k[3];
            face_key(m, t, f, k);
            slot[start[k[0]]++] = 4 * t + f;
        }
    }
    /* start[v] now marks the end of bucket v; bucket v begins at start[v-1].
     * The faces of a bucket share their smallest vertex; the other two of
     * each are keyed once into key (one 64-bit word a face), then matched
     * pairwise. */
    for (vt_idx v = 0; v < m->nv; v++) {
        vt_idx lo = v > 0 ? start[v - 1] : 0, hi = start[v];
        if (hi - lo > key_cap) {
            size_t cap = 2 * (size_t)(hi - lo);
            uint64_t *p = realloc(key, cap * sizeof *p);
            if (!p) {
                st = vt_error_set(err, VT_ENOMEM, "adjacency: out of memory");
                goto fail;
            }
            key = p;
            key_cap = (vt_idx)cap;
        }
        for (vt_idx i = lo; i < hi; i++) {
            vt_idx k[3];
            face_key(m, slot[i] / 4, slot[i] % 4, k);
            key[i - lo] = (uint64_t)(uint32_t)k[1] << 32 | (uint32_t)k[2];
        }
        for (vt_idx i = lo; i < hi; i++) {
            vt_idx tf = slot[i];
            if (m->tadj[tf] != VT_NONE)
                continue;
            for (vt_idx j = i + 1; j < hi; j++) {
                if (key[j - lo] != key[i - lo])
                    continue;
                vt_idx tg = slot[j];
                if (m->tadj[tf] != VT_NONE || m->tadj[tg] != VT_NONE) {
                    vt_idx k[3];
                    face_key(m, tf / 4, tf % 4, k);
                    st = vt_error_set(err, VT_EINVALIDMESH,
                                      "face (%d %d %d) is shared by more than two tets",
                                      k[0], k[1], k[2]);
                    goto fail;
                }
                m->tadj[tf] = tg;
                m->tadj[tg] = tf;
            }
        }
    }
fail:
    free(start);
    free(slot);
    free(key);
    return st;
}

enum vt_status vt_mesh_compact(struct vt_mesh *m, vt_idx **vmap_out, vt_idx **tmap_out)
{
    vt_idx *vmap = malloc(((size_t)m->nv + 1) * sizeof *vmap);
    vt_idx *tmap = malloc(((size_t)m->nt + 1) * sizeof *tmap);
    if (!vmap || !tmap) {
        free(vmap);
        free(tmap);
        return VT_ENOMEM;
    }
    vt_idx nv = 0, nt = 0;
    for (vt_idx v = 0; v < m->nv; v++) {
        if (m->vflag[v] & VT_VDEAD) {
            vmap[v] = VT_NONE;
            continue;
        }
        vmap[v] = nv;
        if (nv != v) {
            memcpy(&m->xyz[3 * nv], &m->xyz[3 * v], 3 * sizeof(double));
            memcpy(&m->met[6 * nv], &m->met[6 * v], 6 * sizeof(double));
            m->val[nv] = m->val[v];
            m->vbnd[nv] = m->vbnd[v];
            m->vflag[nv] = m->vflag[v];
        }
        nv++;
    }
    for (vt_idx t = 0; t < m->nt; t++)
        tmap[t] = vt_mesh_tet_live(m, t) ? nt++ : VT_NONE;
    for (vt_idx t = 0; t < m->nt; t++) {
        vt_idx u = tmap[t];
        if (u == VT_NONE)
            continue;
        for (int i = 0; i < 4; i++) {
            vt_idx a = m->tadj[4 * t + i];
            m->tv[4 * u + i] = vmap[m->tv[4 * t + i]];
            m->tadj[4 * u + i] = a == VT_NONE ? VT_NONE : 4 * tmap[a / 4] + a % 4;
        }
    }
    m->nv = nv;
    m->nt = nt;
    m->nt_free = 0;
    m->free_head = m->free_tail = VT_NONE;
    for (vt_idx v = 0; v < nv; v++)
        m->v2t[v] = VT_NONE;
    for (vt_idx t = 0; t < nt; t++)
        for (int i = 0; i < 4; i++)
            m->v2t[m->tv[4 * t + i]] = t;
    if (vmap_out)
        *vmap_out = vmap;
    else
        free(vmap);
    if (tmap_out)
        *tmap_out = tmap;
    else
        free(tmap);
    return VT_OK;
}

/* The volume of the tet with edges u, v, w from its first vertex. */
static inline double volume_uvw(const double u[3], const double v[3], const double w[3])
{
    return (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0]) +
            u[2] * (v[0] * w[1] - v[1] * w[0])) /
           6.0;
}

static inline void edges_from(const double *a, const double *b, const double *c,
                              const double *d, double u[3], double v[3], double w[3])
{
    for (int i = 0; i < 3; i++) {
        u[i] = b[i] - a[i];
        v[i] = c[i] - a[i];
        w[i] = d[i] - a[i];
    }
}

double vt_tet_volume_pts(const double *a, const double *b, const double *c,
                         const double *d)
{
    double u[3], v[3], w[3];
    edges_from(a, b, c, d, u, v, w);
    return volume_uvw(u, v, w);
}

double vt_mesh_tet_volume(const struct vt_mesh *m, vt_idx t)
{
    const vt_idx *v = &m->tv[4 * t];
    return vt_tet_volume_pts(&m->xyz[3 * v[0]], &m->xyz[3 * v[1]], &m->xyz[3 * v[2]],
                             &m->xyz[3 * v[3]]);
}

double vt_mesh_volume(const struct vt_mesh *m)
{
    double s = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        if (vt_mesh_tet_live(m, t))
            s += vt_mesh_tet_volume(m, t);
    return s;
}

/* The squared longest edge of the tet p.  A plain comparison, not fmax():
 * the same result (the running maximum starts at 0 and a NaN square is
 * passed over either way) without a library call per edge, which matters
 * in a test that runs for every tet of every planned cavity. */
static inline double longest2(const double *const p[4])
{
    double l2 = 0;
    for (int i = 0; i < 4; i++)
        for (int j = i + 1; j < 4; j++) {
            double d2 = 0;
            for (int k = 0; k < 3; k++)
                d2 += (p[i][k] - p[j][k]) * (p[i][k] - p[j][k]);
            l2 = d2 > l2 ? d2 : l2;
        }
    return l2;
}

static double longest_edge2(const struct vt_mesh *m, vt_idx t)
{
    const vt_idx *v = &m->tv[4 * t];
    const double *p[4] = {&m->xyz[3 * v[0]], &m->xyz[3 * v[1]], &m->xyz[3 * v[2]],
                          &m->xyz[3 * v[3]]};
    return longest2(p);
}

static inline double norm2(const double e[3])
{
    return e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
}

bool vt_mesh_tet_valid_pts(const double *a, const double *b, const double *c,
                           const double *d)
{
    double u[3], v[3], w[3];
    edges_from(a, b, c, d, u, v, w);
    double vol = volume_uvw(u, v, w);
    if (vol <= 0)
        return false; /* inverted or flat: no need for the tolerance */
    /* Quick acceptance: no edge is longer than twice the longest of the
     * three from a, so 4 r2 bounds the squared longest edge; 4.5 r2 bounds
     * it with room for rounding.  The tolerance is monotone in the bound,
     * so a volume above it at the bound is above it at the longest edge,
     * and the answer is the exact test's.  Nearly every tet passes here. */
    double r2 = norm2(u), s2 = norm2(v), t2 = norm2(w);
    r2 = s2 > r2 ? s2 : r2;
    r2 = t2 > r2 ? t2 : r2;
    double bound = 4.5 * r2;
    if (vol > VT_VOLUME_RTOL * bound * sqrt(bound))
        return true;
    const double *p[4] = {a, b, c, d};
    double l2 = longest2(p);
    return vol > VT_VOLUME_RTOL * l2 * sqrt(l2);
}

static enum vt_status check_tet(const struct vt_mesh *m, vt_idx t, struct vt_error *err)
{
    const vt_idx *v = &m->tv[4 * t];
    for (int i = 0; i < 4; i++) {
        if (v[i] < 0 || v[i] >= m->nv || (m->vflag[v[i]] & VT_VDEAD))
            return vt_error_set(err, VT_EINVALIDMESH, "tet %d: vertex %d is not live", t,
                                v[i]);
        for (int j = 0; j < i; j++)
            if (v[i] == v[j])
                return vt_error_set(err, VT_EINVALIDMESH, "tet %d: repeated vertex %d", t,
                                    v[i]);
    }
    double vol = vt_mesh_tet_volume(m, t), l2 = longest_edge2(m, t);
    if (!(vol > VT_VOLUME_RTOL * l2 * sqrt(l2)))
        return vt_error_set(err, VT_EINVALIDMESH,
                            "tet %d (%d %d %d %d): volume %.3g is not positive above the "
                            "tolerance",
                            t, v[0], v[1], v[2], v[3], vol);
    for (int f = 0; f < 4; f++) {
        vt_idx a = m->tadj[4 * t + f];
        vt_idx k[3], kn[3];
        face_key(m, t, f, k);
        if (a == VT_NONE) {
            uint8_t common = m->vbnd[k[0]] & m->vbnd[k[1]] & m->vbnd[k[2]];
            if (!common)
                return vt_error_set(
                    err, VT_EINVALIDMESH,
                    "tet %d face %d (%d %d %d) is on the boundary but not on "
                    "a box plane",
                    t, f, k[0], k[1], k[2]);
            continue;
        }
        vt_idx n = a / 4;
        if (n < 0 || n >= m->nt || !vt_mesh_tet_live(m, n) || n == t)
            return vt_error_set(err, VT_EINVALIDMESH, "tet %d face %d: bad neighbour %d",
                                t, f, n);
        if (m->tadj[a] != 4 * t + f)
            return vt_error_set(err, VT_EINVALIDMESH,
                                "tet %d face %d: adjacency not symmetric (tet %d)", t, f,
                                n);
        face_key(m, n, a % 4, kn);
        if (memcmp(k, kn, sizeof k) != 0)
            return vt_error_set(err, VT_EINVALIDMESH,
                                "tet %d face %d and tet %d face %d do not share vertices",
                                t, f, n, a % 4);
    }
    return VT_OK;
}

enum vt_status vt_mesh_check(const struct vt_mesh *m, struct vt_error *err)
{
    enum vt_status st;
    double tol = vt_mesh_plane_tol(m);
    for (vt_idx v = 0; v < m->nv; v++) {
        if (m->vflag[v] & VT_VDEAD)
            continue;
        const double *p = &m->xyz[3 * v];
        for (int d = 0; d < 3; d++) {
            if (p[d] < -tol || p[d] > m->box_hi[d] + tol)
                return vt_error_set(err, VT_EINVALIDMESH, "vertex %d is outside the box",
                                    v);
            if (((m->vbnd[v] >> (2 * d)) & 1) && p[d] != 0.0)
                return vt_error_set(err, VT_EINVALIDMESH,
                                    "vertex %d left its plane x%d = 0 (at %.17g)", v, d,
                                    p[d]);
            if (((m->vbnd[v] >> (2 * d + 1)) & 1) && p[d] != m->box_hi[d])
                return vt_error_set(err, VT_EINVALIDMESH,
                                    "vertex %d left its plane x%d = hi (at %.17g)", v, d,
                                    p[d]);
        }
        if (vt_mesh_box_planes(m, p, tol) != m->vbnd[v])
            return vt_error_set(err, VT_EINVALIDMESH,
                                "vertex %d lies on box planes %#x but is classed %#x", v,
                                vt_mesh_box_planes(m, p, tol), m->vbnd[v]);
        vt_idx t = m->v2t[v];
        if (t == VT_NONE || t < 0 || t >= m->nt || !vt_mesh_tet_live(m, t) ||
            (m->tv[4 * t] != v && m->tv[4 * t + 1] != v && m->tv[4 * t + 2] != v &&
             m->tv[4 * t + 3] != v))
            return vt_error_set(err, VT_EINVALIDMESH,
                                "vertex %d: v2t does not point to an "
                                "incident tet",
                                v);
    }
    /* the free list: nt_free dead slots, ending at free_tail */
    vt_idx last = VT_NONE, nfree = 0;
    for (vt_idx t = m->free_head; t != VT_NONE; t = m->tadj[4 * t]) {
        if (t < 0 || t >= m->nt || vt_mesh_tet_live(m, t) || nfree == m->nt_free)
            return vt_error_set(
                err, VT_EINVALIDMESH,
                "free list: slot %d after %d free ones is not a free slot", t, nfree);
        last = t;
        nfree++;
    }
    if (nfree != m->nt_free || last != m->free_tail)
        return vt_error_set(
            err, VT_EINVALIDMESH,
            "free list: %d slots ending at %d, the mesh says %d ending at %d", nfree,
            last, m->nt_free, m->free_tail);
    double vol = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        if ((st = check_tet(m, t, err)) != VT_OK)
            return st;
        vol += vt_mesh_tet_volume(m, t);
    }
    double box = m->box_hi[0] * m->box_hi[1] * m->box_hi[2];
    if (fabs(vol - box) > 1e-9 * box)
        return vt_error_set(err, VT_EINVALIDMESH,
                            "total volume %.15g differs from the box volume %.15g", vol,
                            box);
    return VT_OK;
}

/* Across face f of Kuhn tet q of a cell: tet nq, face nf of the cell at
 * offset dc (a face inside the cell has dc = 0; one on a cell face has a
 * single unit offset, and at the box it has no neighbour). */
struct grid_nb {
    int dc[3], q, f;
};

/* The neighbour table of the six Kuhn tets, found by matching face corners
 * (offsets from the cell's corner 000) over the cell and its neighbours. */
static void grid_neighbours(int off[6][4][3], struct grid_nb nb[6][4])
{
    for (int q = 0; q < 6; q++)
        for (int f = 0; f < 4; f++) {
            const int *a[3] = {off[q][VT_FACE[f][0]], off[q][VT_FACE[f][1]],
                               off[q][VT_FACE[f][2]]};
            nb[q][f] = (struct grid_nb){{0, 0, 0}, -1, -1};
            for (int dz = -1; dz <= 1; dz++)
                for (int dy = -1; dy <= 1; dy++)
                    for (int dx = -1; dx <= 1; dx++)
                        for (int q2 = 0; q2 < 6; q2++)
                            for (int f2 = 0; f2 < 4; f2++) {
                                if (dx == 0 && dy == 0 && dz == 0 && q2 == q)
                                    continue;
                                const int d[3] = {dx, dy, dz};
                                int same = 0;
                                for (int u = 0; u < 3; u++)
                                    for (int w = 0; w < 3; w++) {
                                        const int *b = off[q2][VT_FACE[f2][w]];
                                        same += a[u][0] == b[0] + d[0] &&
                                                a[u][1] == b[1] + d[1] &&
                                                a[u][2] == b[2] + d[2];
                                    }
                                if (same == 3)
                                    nb[q][f] = (struct grid_nb){{dx, dy, dz}, q2, f2};
                            }
        }
}

/* A grid being written: vertex layer k and cell layer k are written on
 * their own (grid_vertices, grid_tets), so the layers go on any thread. */
struct grid_job {
    struct vt_mesh *m;
    int n[3], nc[3];
    double h[3];
    int off[6][4][3];
    struct grid_nb nb[6][4];
    int last_q[8]; /* the last Kuhn tet holding the cell's corner dx + 2 dy + 4 dz */
};

static int64_t grid_cell(const struct grid_job *g, int i, int j, int k)
{
    return i + (int64_t)g->nc[0] * (j + (int64_t)g->nc[1] * k);
}

/* Vertex layers [begin, end), with v2t the last tet holding each vertex
 * (the one adding the tets in order would leave): its highest cell, the
 * one at min(i, nc - 1) on each axis, and the last Kuhn tet there. */
static void grid_vertices(void *ctx, int64_t chunk, int64_t begin, int64_t end)
{
    struct grid_job *g = ctx;
    struct vt_mesh *m = g->m;
    const double *hi = m->box_hi;
    (void)chunk;
    for (int k = (int)begin; k < (int)end; k++)
        for (int j = 0; j < g->n[1]; j++)
            for (int i = 0; i < g->n[0]; i++) {
                /* The last layer is placed at hi exactly, not at (n-1)*h. */
                double p[3] = {i == g->n[0] - 1 ? hi[0] : i * g->h[0],
                               j == g->n[1] - 1 ? hi[1] : j * g->h[1],
                               k == g->n[2] - 1 ? hi[2] : k * g->h[2]};
                vt_idx v = (vt_idx)(i + (int64_t)g->n[0] * (j + (int64_t)g->n[1] * k));
                set_vertex(m, v, p, NULL, 0.0f);
                int ci = i < g->nc[0] ? i : g->nc[0] - 1,
                    cj = j < g->nc[1] ? j : g->nc[1] - 1,
                    ck = k < g->nc[2] ? k : g->nc[2] - 1;
                int corner = (i - ci) + 2 * (j - cj) + 4 * (k - ck);
                m->v2t[v] = (vt_idx)(6 * grid_cell(g, ci, cj, ck) + g->last_q[corner]);
            }
}

/* Cell layers [begin, end): tet 6c + q of cell c = i + nc0 (j + nc1 k),
 * written in place with its adjacency: the same tets and slots as adding
 * them one by one and matching their faces, without the face sort of a
 * general mesh. */
static void grid_tets(void *ctx, int64_t chunk, int64_t begin, int64_t end)
{
    struct grid_job *g = ctx;
    struct vt_mesh *m = g->m;
    const int *n = g->n, *nc = g->nc;
    (void)chunk;
    for (int k = (int)begin; k < (int)end; k++)
        for (int j = 0; j < nc[1]; j++)
            for (int i = 0; i < nc[0]; i++) {
                const int c[3] = {i, j, k};
                int64_t cell = grid_cell(g, i, j, k);
                for (int q = 0; q < 6; q++) {
                    int64_t t = 6 * cell + q;
                    for (int s = 0; s < 4; s++)
                        m->tv[4 * t + s] =
                            (vt_idx)((i + g->off[q][s][0]) +
                                     (int64_t)n[0] *
                                         ((j + g->off[q][s][1]) +
                                          (int64_t)n[1] * (k + g->off[q][s][2])));
                    for (int f = 0; f < 4; f++) {
                        const struct grid_nb *e = &g->nb[q][f];
                        bool inside = true;
                        for (int d = 0; d < 3; d++)
                            inside =
                                inside && c[d] + e->dc[d] >= 0 && c[d] + e->dc[d] < nc[d];
                        int64_t other =
                            cell + e->dc[0] +
                            (int64_t)nc[0] * (e->dc[1] + (int64_t)nc[1] * e->dc[2]);
                        m->tadj[4 * t + f] =
                            inside ? (vt_idx)(4 * (6 * other + e->q) + e->f) : VT_NONE;
                    }
                }
            }
}

enum vt_status vt_mesh_grid_threads(struct vt_mesh **out, const double hi[3],
                                    const int n[3], int nthreads)
{
    for (int d = 0; d < 3; d++)
        if (n[d] < 2 || !(hi[d] > 0))
            return VT_EINVAL;
    int64_t nv = (int64_t)n[0] * n[1] * n[2];
    int64_t nt = 6 * (int64_t)(n[0] - 1) * (n[1] - 1) * (n[2] - 1);
    if (nv >= INT32_MAX || nt >= INT32_MAX / 4)
        return VT_ETOOLARGE;
    /* Room for the first splits: an adaptation that adds a few vertices
     * to a fine grid would otherwise double every array at once.  Slots
     * never used are never touched, so they cost no memory. */
    int64_t nv_cap = nv + nv / 16, nt_cap = nt + nt / 16;
    struct vt_mesh *m;
    enum vt_status st = vt_mesh_create(&m, hi, (vt_idx)(nv_cap < INT32_MAX ? nv_cap : nv),
                                       (vt_idx)(nt_cap < INT32_MAX / 4 ? nt_cap : nt));
    if (st)
        return st;
    struct grid_job g = {.m = m};
    for (int d = 0; d < 3; d++) {
        g.n[d] = n[d];
        g.nc[d] = n[d] - 1;
        g.h[d] = hi[d] / (n[d] - 1);
    }
    /* Kuhn split: one tet per axis permutation, walking from corner 000 to
     * corner 111 of the cell; the same diagonal everywhere is conforming. */
    static const int perm[6][3] = {{0, 1, 2}, {0, 2, 1}, {1, 0, 2},
                                   {1, 2, 0}, {2, 0, 1}, {2, 1, 0}};
    for (int q = 0; q < 6; q++) {
        int c[3] = {0, 0, 0};
        memcpy(g.off[q][0], c, sizeof c);
        for (int s = 0; s < 3; s++) {
            c[perm[q][s]] = 1;
            memcpy(g.off[q][s + 1], c, sizeof c);
        }
        double pts[4][3];
        for (int s = 0; s < 4; s++)
            for (int d = 0; d < 3; d++)
                pts[s][d] = g.off[q][s][d];
        if (vt_tet_volume_pts(pts[0], pts[1], pts[2], pts[3]) < 0) {
            int tmp[3];
            memcpy(tmp, g.off[q][2], sizeof tmp);
            memcpy(g.off[q][2], g.off[q][3], sizeof tmp);
            memcpy(g.off[q][3], tmp, sizeof tmp);
        }
        for (int s = 0; s < 4; s++)
            g.last_q[g.off[q][s][0] + 2 * g.off[q][s][1] + 4 * g.off[q][s][2]] = q;
    }
    grid_neighbours(g.off, g.nb);
    m->nv = (vt_idx)nv;
    m->nt = (vt_idx)nt;
    vt_parallel_for(nthreads, n[2], 1, grid_vertices, &g);
    vt_parallel_for(nthreads, g.nc[2], 1, grid_tets, &g);
    *out = m;
    return VT_OK;
}

enum vt_status vt_mesh_grid(struct vt_mesh **out, const double hi[3], const int n[3])
{
    return vt_mesh_grid_threads(out, hi, n, 1);
}

/* Index of vertex v in tet t, or -1. */
static inline int local_index(const struct vt_mesh *m, vt_idx t, vt_idx v)
{
    for (int i = 0; i < 4; i++)
        if (m->tv[4 * t + i] == v)
            return i;
    return -1;
}

static int push(vt_idx **arr, int *cap, int n, vt_idx x)
{
    if (n >= *cap) {
        int nc = *cap > 0 ? 2 * *cap : 64;
        vt_idx *p = realloc(*arr, (size_t)nc * sizeof *p);
        if (!p)
            return -1;
        *arr = p;
        *cap = nc;
    }
    (*arr)[n] = x;
    return n + 1;
}

int vt_mesh_ball(const struct vt_mesh *m, vt_idx v, vt_idx **ball, int *cap)
{
    vt_idx t0 = m->v2t[v];
    if (t0 == VT_NONE)
        return 0;
    int n = push(ball, cap, 0, t0);
    /* Breadth-first over the faces containing v; balls are small (tens of
     * tets), so a linear membership test beats any marking scheme. */
    for (int head = 0; n > 0 && head < n; head++) {
        vt_idx t = (*ball)[head];
        int iv = local_index(m, t, v);
        for (int f = 0; f < 4; f++) {
            if (f == iv)
                continue;
            vt_idx a = m->tadj[4 * t + f];
            if (a == VT_NONE)
                continue;
            vt_idx u = a / 4;
            bool seen = false;
            for (int k = 0; k < n && !seen; k++)
                seen = (*ball)[k] == u;
            if (!seen && (n = push(ball, cap, n, u)) < 0)
                return -1;
        }
    }
    return n;
}

/* The vertex of t that is none of a, b, x. */
static vt_idx fourth(const struct vt_mesh *m, vt_idx t, vt_idx a, vt_idx b, vt_idx x)
{
    for (int i = 0; i < 4; i++) {
        vt_idx v = m->tv[4 * t + i];
        if (v != a && v != b && v != x)
            return v;
    }
    return VT_NONE;
}

/* Turns around edge ab from t0, leaving each tet through the face opposite
 * x (x being the vertex of the face we entered by), appending the tets met
 * until the boundary (returns 1) or t0 again (returns 0); -1 on ENOMEM. */
static int turn(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx t0, vt_idx x,
                vt_idx **arr, int *cap, int *n)
{
    vt_idx t = t0;
    for (;;) {
        vt_idx y = fourth(m, t, a, b, x);
        vt_idx nb = m->tadj[4 * t + local_index(m, t, x)];
        if (nb == VT_NONE)
            return 1;
        t = nb / 4;
        if (t == t0)
            return 0;
        if ((*n = push(arr, cap, *n, t)) < 0)
            return -1;
        x = y;
    }
}

int vt_mesh_shell(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx **shell, int *cap,
                  bool *open)
{
    *open = false;
    vt_idx *bl = NULL;
    int bcap = 0, nb = vt_mesh_ball(m, a, &bl, &bcap);
    vt_idx t0 = VT_NONE;
    for (int i = 0; i < nb && t0 == VT_NONE; i++)
        if (local_index(m, bl[i], b) >= 0)
            t0 = bl[i];
    free(bl);
    if (nb < 0)
        return -1;
    if (t0 == VT_NONE)
        return 0;
    return vt_mesh_shell_at(m, t0, a, b, shell, cap, open);
}

int vt_mesh_shell_at(const struct vt_mesh *m, vt_idx t0, vt_idx a, vt_idx b,
                     vt_idx **shell, int *cap, bool *open)
{
    *open = false;
    vt_idx c = fourth(m, t0, a, b, VT_NONE), d = fourth(m, t0, a, b, c);
    int n = push(shell, cap, 0, t0);
    if (n < 0)
        return -1;
    int r = turn(m, a, b, t0, c, shell, cap, &n);
    if (r <= 0)
        return r < 0 ? -1 : n;
    /* A fan: collect the other side, then put it in front, reversed, so
     * that consecutive tets share a face throughout. */
    *open = true;
    int n0 = n;
    if (turn(m, a, b, t0, d, shell, cap, &n) < 0)
        return -1;
    int nr = n - n0;
    vt_idx *s = *shell, tmp;
    for (int i = 0, j = n - 1; i < j; i++, j--)
        tmp = s[i], s[i] = s[j], s[j] = tmp;
    /* Now the far side comes first in continuous order, followed by the
     * near side reversed: reverse that tail back. */
    for (int i = nr, j = n - 1; i < j; i++, j--)
        tmp = s[i], s[i] = s[j], s[j] = tmp;
    return n;
}

/* vt_mesh_edges() in steps: the tets in one slice per thread, every edge
 * bucketed under its smaller vertex (a counting sort whose slices fill
 * their own parts of each bucket), then each bucket sorted and
 * deduplicated.  The result is the sorted set of edges, the same for any
 * slicing. */
struct edges_job {
    const struct vt_mesh *m;
    int64_t **cnt;  /* per slice, per vertex: count, then fill place */
    int64_t *start; /* bucket v is [start[v], start[v + 1]) */
    vt_idx *other;  /* the larger ends */
    int64_t *out;   /* distinct edges of bucket v, then where they go */
    vt_idx *pairs;
    bool fill; /* edges_scan: fill the buckets (else count) */
};

static const int EDGE[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};

/* Over slice s of the tets: counts each edge in its bucket, or (fill)
 * writes its larger end at the slice's next place in the bucket. */
static void edges_scan(void *ctx, int64_t s, int64_t begin, int64_t end)
{
    struct edges_job *x = ctx;
    const struct vt_mesh *m = x->m;
    int64_t *cnt = x->cnt[s];
    for (int64_t t = begin; t < end; t++) {
        if (!vt_mesh_tet_live(m, (vt_idx)t))
            continue;
        for (int e = 0; e < 6; e++) {
            vt_idx a = m->tv[4 * t + EDGE[e][0]], b = m->tv[4 * t + EDGE[e][1]];
            if (x->fill)
                x->other[cnt[a < b ? a : b]++] = a < b ? b : a;
            else
                cnt[a < b ? a : b]++;
        }
    }
}

static void edges_dedup(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct edges_job *x = ctx;
    (void)c;
    vt_idx *o = x->other;
    for (int64_t v = begin; v < end; v++) {
        /* Insertion into the sorted distinct prefix o[lo, k), which never
         * passes the entry read (k <= i): a bucket holds each of its few
         * distinct ends once per tet around the edge (about 35 entries for
         * 7 ends in a grid), so dropping repeats as they come saves most
         * of the shifting of a plain insertion sort. */
        int64_t lo = x->start[v], hi = x->start[v + 1], k = lo;
        for (int64_t i = lo; i < hi; i++) {
            vt_idx y = o[i];
            int64_t j = k;
            while (j > lo && o[j - 1] > y)
                j--;
            if (j > lo && o[j - 1] == y)
                continue;
            for (int64_t q = k; q > j; q--)
                o[q] = o[q - 1];
            o[j] = y;
            k++;
        }
        x->out[v] = k - lo;
    }
}

static void edges_write(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct edges_job *x = ctx;
    (void)c;
    for (int64_t v = begin; v < end; v++) {
        int64_t o = x->out[v], n = x->out[v + 1] - o;
        for (int64_t i = 0; i < n; i++) {
            x->pairs[2 * (o + i)] = (vt_idx)v;
            x->pairs[2 * (o + i) + 1] = x->other[x->start[v] + i];
        }
    }
}

/* The buckets filled (x->start, x->other over x->m's vertices): each
 * sorted and deduplicated, then written out as the pairs (a malloc'ed
 * array of 2 * *ne ids; x->out is the scratch of nv + 1 counts). */
static enum vt_status edges_finish(struct edges_job *x, int nthreads, vt_idx **pairs_out,
                                   int64_t *ne_out)
{
    int64_t nv = x->m->nv;
    vt_parallel_for(nthreads, nv, 65536, edges_dedup, x);
    int64_t ne = 0;
    for (int64_t v = 0; v < nv; v++) {
        int64_t c = x->out[v];
        x->out[v] = ne;
        ne += c;
    }
    x->out[nv] = ne;
    if (!(x->pairs = vt_big_malloc(((size_t)2 * ne + 2) * sizeof *x->pairs)))
        return VT_ENOMEM;
    vt_parallel_for(nthreads, nv, 65536, edges_write, x);
    *pairs_out = x->pairs;
    *ne_out = ne;
    return VT_OK;
}

enum vt_status vt_mesh_edges_threads(const struct vt_mesh *m, int nthreads,
                                     vt_idx **pairs_out, int64_t *ne_out)
{
    int ns = nthreads < 1 ? 1 : nthreads > 64 ? 64 : nthreads;
    int64_t nv = m->nv, slice = ((int64_t)m->nt + ns - 1) / ns;
    if (slice < 1)
        slice = 1;
    ns = (int)vt_parallel_nchunks(m->nt, slice);
    int64_t *cnt[64] = {NULL};
    struct edges_job x = {m, cnt, NULL, NULL, NULL, NULL, false};
    enum vt_status rc = VT_ENOMEM;
    x.start = malloc(((size_t)nv + 1) * sizeof *x.start);
    x.out = malloc(((size_t)nv + 1) * sizeof *x.out);
    x.other = vt_big_malloc(((size_t)6 * m->nt + 1) * sizeof *x.other);
    if (!x.start || !x.out || !x.other)
        goto done;
    for (int s = 0; s < ns; s++)
        if (!(cnt[s] = calloc((size_t)nv + 1, sizeof *cnt[s])))
            goto done;
    vt_parallel_for(ns, m->nt, slice, edges_scan, &x);
    int64_t total = 0;
    for (int64_t v = 0; v < nv; v++) {
        x.start[v] = total;
        for (int s = 0; s < ns; s++) {
            int64_t c = cnt[s][v];
            cnt[s][v] = total;
            total += c;
        }
    }
    x.start[nv] = total;
    x.fill = true;
    vt_parallel_for(ns, m->nt, slice, edges_scan, &x);
    rc = edges_finish(&x, nthreads, pairs_out, ne_out);
done:
    for (int s = 0; s < ns; s++)
        free(cnt[s]);
    free(x.start);
    free(x.out);
    free(x.other);
    return rc;
}

enum vt_status vt_mesh_edges(const struct vt_mesh *m, vt_idx **pairs_out, int64_t *ne_out)
{
    return vt_mesh_edges_threads(m, 1, pairs_out, ne_out);
}

/* vt_mesh_edges_around() in steps: each vertex of the set lists the
 * distinct other ends of the edges of its ball that it owns (those whose
 * other end is outside the set, or inside it and larger, so that each
 * edge has one owner), counted in a first pass and written in a second;
 * then the pairs go into the buckets of vt_mesh_edges_threads() under
 * their smaller end. */
struct around_job {
    const struct vt_mesh *m;
    const vt_idx *verts;
    const uint8_t *in; /* nv marks of the set */
    int64_t *cnt;      /* per vertex of the set: owned edges, then their place */
    vt_idx *other;     /* the owned edges' other ends, in set order */
    atomic_int failed;
    bool fill;
};

static void around_chunk(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct around_job *x = ctx;
    const struct vt_mesh *m = x->m;
    (void)c;
    vt_idx *ball = NULL, *nb = NULL;
    int cap = 0, ncap = 0;
    for (int64_t i = begin; i < end; i++) {
        vt_idx v = x->verts[i];
        int nt = vt_mesh_ball(m, v, &ball, &cap), n = 0;
        if (nt < 0) {
            atomic_store(&x->failed, 1);
            break;
        }
        for (int k = 0; k < nt; k++)
            for (int q = 0; q < 4; q++) {
                vt_idx w = m->tv[4 * ball[k] + q];
                if (w == v || (x->in[w] && w < v))
                    continue;
                bool seen = false;
                for (int j = 0; j < n && !seen; j++)
                    seen = nb[j] == w;
                if (!seen && (n = push(&nb, &ncap, n, w)) < 0) {
                    atomic_store(&x->failed, 1);
                    goto out;
                }
            }
        if (x->fill) {
            /* a vertex whose neighbours are all earlier ones of the set owns
             * no edge, and nb may still be NULL */
            if (n > 0)
                memcpy(x->other + x->cnt[i], nb, (size_t)n * sizeof *nb);
        } else
            x->cnt[i] = n;
    }
out:
    free(ball);
    free(nb);
}

enum vt_status vt_mesh_edges_around(const struct vt_mesh *m, const vt_idx *verts,
                                    int64_t n, int nthreads, vt_idx **pairs_out,
                                    int64_t *ne_out)
{
    enum { CHUNK = 1024 };
    struct around_job x = {.m = m, .verts = verts};
    atomic_init(&x.failed, 0);
    uint8_t *in = calloc((size_t)m->nv + 1, 1);
    int64_t *start = calloc((size_t)m->nv + 2, sizeof *start);
    int64_t *out = malloc(((size_t)m->nv + 1) * sizeof *out);
    vt_idx *b = NULL;
    x.in = in;
    x.cnt = malloc(((size_t)n + 1) * sizeof *x.cnt);
    enum vt_status rc = VT_ENOMEM;
    if (!in || !start || !out || !x.cnt)
        goto done;
    for (int64_t i = 0; i < n; i++)
        in[verts[i]] = 1;
    if ((rc = vt_parallel_for(nthreads, n, CHUNK, around_chunk, &x)) != VT_OK)
        goto done;
    rc = VT_ENOMEM;
    if (atomic_load(&x.failed))
        goto done;
    int64_t ne = 0;
    for (int64_t i = 0; i < n; i++) {
        int64_t k = x.cnt[i];
        x.cnt[i] = ne;
        ne += k;
    }
    x.other = malloc(((size_t)ne + 1) * sizeof *x.other);
    b = malloc(((size_t)ne + 1) * sizeof *b);
    if (!x.other || !b)
        goto done;
    x.fill = true;
    if ((rc = vt_parallel_for(nthreads, n, CHUNK, around_chunk, &x)) != VT_OK)
        goto done;
    rc = VT_ENOMEM;
    if (atomic_load(&x.failed))
        goto done;
    /* each pair into the bucket of its smaller end (start[a + 2] counts,
     * then start[a + 1] is the next place of bucket a), then sorted and
     * written as vt_mesh_edges() does */
    for (int64_t i = 0; i < n; i++)
        for (int64_t k = x.cnt[i], e = i + 1 < n ? x.cnt[i + 1] : ne; k < e; k++) {
            vt_idx v = verts[i], w = x.other[k];
            start[(v < w ? v : w) + 2]++;
        }
    for (vt_idx v = 0; v < m->nv; v++)
        start[v + 2] += start[v + 1];
    for (int64_t i = 0; i < n; i++)
        for (int64_t k = x.cnt[i], e = i + 1 < n ? x.cnt[i + 1] : ne; k < e; k++) {
            vt_idx v = verts[i], w = x.other[k], a = v < w ? v : w;
            b[start[a + 1]++] = v < w ? w : v;
        }
    struct edges_job ej = {.m = m, .start = start, .other = b, .out = out};
    rc = edges_finish(&ej, nthreads, pairs_out, ne_out);
done:
    free(in);
    free(start);
    free(out);
    free(x.cnt);
    free(x.other);
    free(b);
    return rc;
}
