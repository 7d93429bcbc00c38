/* The toolkit of the mesh formats (vtu.c, msh.c, medit.c) and of the
 * dispatcher above them (meshio.c): atomic output files, the writers'
 * preconditions and transform, the mesh builder of the readers, a
 * tokenizer, and small helpers.  Not part of the contract for other
 * modules; the contract is meshio.h.
 */
#ifndef VT_MESHIO_UTIL_H
#define VT_MESHIO_UTIL_H

#include <stdio.h>

#include "mesh.h"
#include "status.h"

/* Largest vertex or tet count a reader accepts. */
#define VT_MESHIO_MAX_COUNT 100000000

/* Extension of path after its last '.', "" if none in the last component. */
const char *vt_meshio_extension(const char *path);

/* A file being written under a temporary name. */
struct vt_meshio_out {
    FILE *f;
    char *tmp;        /* temporary path (malloc'ed) */
    const char *path; /* target, borrowed */
    int errnum;       /* first errno of a failed write, 0 if none */
};

enum vt_status vt_meshio_out_open(struct vt_meshio_out *o, const char *path,
                                  struct vt_error *err);
/* printf into the file; a failure is remembered and reported by finish. */
void vt_meshio_out_printf(struct vt_meshio_out *o, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
void vt_meshio_out_write(struct vt_meshio_out *o, const void *buf, size_t n);
/* Flushes, fsyncs and closes; on failure removes the temporary. */
enum vt_status vt_meshio_out_finish(struct vt_meshio_out *o, struct vt_error *err);
/* Renames a finished temporary over the target; on failure removes it. */
enum vt_status vt_meshio_out_commit(struct vt_meshio_out *o, struct vt_error *err);
/* Closes (if open) and removes the temporary; safe after commit. */
void vt_meshio_out_abort(struct vt_meshio_out *o);

/* Writer preconditions: compacted, non-empty mesh. */
enum vt_status vt_meshio_check_writable(const struct vt_mesh *m, const char *path,
                                        struct vt_error *err);

/* The transform of a writer: xf (or identity) and A^-1. */
struct vt_meshio_xf {
    double a[3][4];
    double ainv[3][3];
    int flip; /* det A < 0: tets are written with two vertices swapped */
};
enum vt_status vt_meshio_xf_init(struct vt_meshio_xf *x, const double xf[3][4],
                                 const char *path, struct vt_error *err);
void vt_meshio_xf_point(const struct vt_meshio_xf *x, const double p[3], double q[3]);
/* Vertices of tet t as they go to the file, positively oriented in the
 * file's frame (0-based). */
void vt_meshio_xf_tet(const struct vt_meshio_xf *x, const struct vt_mesh *m, vt_idx t,
                      vt_idx q[4]);
/* Transformed metric as a full row-major 3x3 tensor. */
void vt_meshio_xf_metric(const struct vt_meshio_xf *x, const double met[6], double t[9]);

/* Builds a mesh from what a reader parsed (see "Readers" above).  tv is
 * modified (negative tets flipped); met (6 per vertex) and val may be NULL.
 * Indices must already be checked against nv. */
enum vt_status vt_meshio_build(vt_idx nv, double *xyz, const double *met,
                               const float *val, vt_idx nt, vt_idx *tv,
                               struct vt_mesh **out, double shift[3], const char *path,
                               struct vt_error *err);

/* true when met (xx xy xz yy yz zz) is symmetric positive definite by
 * Sylvester's criterion and finite. */
int vt_meshio_spd(const double met[6]);

/* Whitespace tokenizer over a file, with line numbers for messages. */
struct vt_meshio_tok {
    FILE *f;
    const char *path;
    long line;    /* line of the current token, 1-based */
    int comments; /* '#' starts a comment to the end of the line */
    int eof;      /* set by next when no token was left */
    int held;     /* buf holds a token given back by unget */
    char buf[256];
};
/* Next token into t->buf (a double-quoted string is one token, quotes
 * removed).  At end of file returns VT_OK with t->eof set and buf empty.
 * VT_EFORMAT for a token longer than the buffer, VT_EIO on a read error. */
enum vt_status vt_meshio_tok_next(struct vt_meshio_tok *t, struct vt_error *err);
/* Gives the current token back: the next call returns it again. */
void vt_meshio_tok_unget(struct vt_meshio_tok *t);
/* Strict conversions of t->buf; they record a message naming what was being
 * read and return the status. */
enum vt_status vt_meshio_tok_double(struct vt_meshio_tok *t, const char *what, double *x,
                                    struct vt_error *err);
enum vt_status vt_meshio_tok_long(struct vt_meshio_tok *t, const char *what, long long *x,
                                  struct vt_error *err);
/* Reads the next token as a number (a missing token is an error). */
enum vt_status vt_meshio_next_double(struct vt_meshio_tok *t, const char *what, double *x,
                                     struct vt_error *err);
enum vt_status vt_meshio_next_long(struct vt_meshio_tok *t, const char *what,
                                   long long *x, struct vt_error *err);
/* Reads a count in [0, VT_MESHIO_MAX_COUNT]. */
enum vt_status vt_meshio_next_count(struct vt_meshio_tok *t, const char *what, vt_idx *n,
                                    struct vt_error *err);

/* Text of errno value e, thread-safe (workers write meshes concurrently);
 * the text lives in the caller's struct. */
struct vt_meshio_errbuf {
    char s[128];
};
const char *vt_meshio_strerror(int e, struct vt_meshio_errbuf *b);
/* For use as a printf argument: the buffer lives until the end of the
 * enclosing block. */
#define VT_MESHIO_STRERROR(e) vt_meshio_strerror((e), &(struct vt_meshio_errbuf){{0}})

/* Grows *p (elements of elem bytes) so that it holds need elements. */
enum vt_status vt_meshio_grow(void **p, size_t *cap, size_t need, size_t elem);

#endif
