/* Volumes: NIfTI-1/2 reading and writing, trilinear sampling.
 *
 * A NIfTI file is untrusted input (it may come over HTTP), so the reader
 * never hands a header to a library that could print, abort or allocate
 * from an unchecked size.  It reads the first 540 bytes itself through
 * zlib's gz* functions (which read plain files transparently), decodes the
 * fields at the offsets of niftilib's own header structs (nifti1.h,
 * nifti2.h), swapping bytes when sizeof_hdr says the file was written on
 * the other endianness, and checks every field it is going to use: magic,
 * dim[0] in 1..7, every used dim >= 1, voxel and byte counts with explicit
 * overflow checks, datatype and bitpix, pixdim, vox_offset against the file
 * size, the scaling and the transforms.  Only then is memory allocated and
 * the data streamed in 1 MiB chunks, converted to float in original units
 * (scl_slope/scl_inter applied; slope 0 or non-finite means "no scaling",
 * as the standard says) and checked for NaN/Inf.  Gzip files hide their
 * uncompressed size, so truncation there is detected by a short gzread;
 * before allocating, the request is also bounded by the largest expansion
 * deflate can achieve (about 1032:1), so a tiny .nii.gz cannot make the
 * reader allocate terabytes.  niftilib is used only for pure arithmetic
 * (quaternion <-> matrix) and the datatype names.
 *
 * The affine is the sform when sform_code > 0, else the qform when
 * qform_code > 0 (NIfTI method 2), else diag(pixdim) (method 1).
 * The writer emits NIfTI-1 float32, sform code 2 (aligned) holding the
 * affine and a qform holding the same transform when it is a rotation times
 * diag(spacing) (code 0 otherwise), so round trips are exact up to float.
 */
#include "volume.h"

#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <zlib.h>

#include <nifti2_io.h>

#define HDR1_SIZE 348
#define HDR2_SIZE 540
#define CHUNK_BYTES (1 << 20)
/* Deflate cannot expand data by more than about 1032:1; used only as an
 * upper bound before allocating for a gzip file. */
#define GZ_MAX_RATIO 1032

/* Header fields after decoding, whatever the version and byte order. */
struct nii_hdr {
    int version;  /* 1 or 2 */
    int hdr_size; /* 348 or 540 */
    bool swap;    /* file byte order differs from ours */
    int64_t dim[8];
    double pixdim[8];
    int datatype, bitpix;
    double vox_offset;
    double scl_slope, scl_inter;
    int qform_code, sform_code;
    double quatern[3], qoffset[3];
    double srow[3][4];
};

/* ---------------------------------------------------------------- bytes */

static void swap_bytes(void *p, int n)
{
    unsigned char *b = p;
    for (int i = 0; i < n / 2; i++) {
        unsigned char t = b[i];
        b[i] = b[n - 1 - i];
        b[n - 1 - i] = t;
    }
}

static int64_t get_int(const unsigned char *buf, size_t off, int size, bool swap)
{
    unsigned char b[8];
    memcpy(b, buf + off, (size_t)size);
    if (swap)
        swap_bytes(b, size);
    if (size == 2) {
        int16_t v;
        memcpy(&v, b, 2);
        return v;
    }
    if (size == 4) {
        int32_t v;
        memcpy(&v, b, 4);
        return v;
    }
    int64_t v;
    memcpy(&v, b, 8);
    return v;
}

static double get_real(const unsigned char *buf, size_t off, int size, bool swap)
{
    unsigned char b[8];
    memcpy(b, buf + off, (size_t)size);
    if (swap)
        swap_bytes(b, size);
    if (size == 4) {
        float v;
        memcpy(&v, b, 4);
        return v;
    }
    double v;
    memcpy(&v, b, 8);
    return v;
}

/* ------------------------------------------------------------- datatypes */

/* Bytes per voxel of a supported datatype, 0 for any other. */
static int datatype_bytes(int dt)
{
    switch (dt) {
    case DT_UINT8:
    case DT_INT8:
        return 1;
    case DT_INT16:
    case DT_UINT16:
        return 2;
    case DT_INT32:
    case DT_UINT32:
    case DT_FLOAT32:
        return 4;
    case DT_FLOAT64:
        return 8;
    default:
        return 0;
    }
}

static double voxel_value(const unsigned char *p, int dt, bool swap)
{
    unsigned char b[8];
    int n = datatype_bytes(dt);
    memcpy(b, p, (size_t)n);
    if (swap)
        swap_bytes(b, n);
    switch (dt) {
    case DT_UINT8:
        return b[0];
    case DT_INT8:
        return (signed char)b[0];
    case DT_INT16: {
        int16_t v;
        memcpy(&v, b, 2);
        return v;
    }
    case DT_UINT16: {
        uint16_t v;
        memcpy(&v, b, 2);
        return v;
    }
    case DT_INT32: {
        int32_t v;
        memcpy(&v, b, 4);
        return v;
    }
    case DT_UINT32: {
        uint32_t v;
        memcpy(&v, b, 4);
        return v;
    }
    case DT_FLOAT32: {
        float v;
        memcpy(&v, b, 4);
        return v;
    }
    default: {
        double v;
        memcpy(&v, b, 8);
        return v;
    }
    }
}

/* ---------------------------------------------------------------- header */

/* Decodes sizeof_hdr and magic: which version, which byte order. */
static enum vt_status detect_version(struct nii_hdr *h, const unsigned char *buf, int got,
                                     struct vt_error *err)
{
    if (got < 4)
        return vt_error_set(err, VT_EFORMAT,
                            "sizeof_hdr: file has %d bytes, too short for a NIfTI header",
                            got);
    int32_t native = (int32_t)get_int(buf, 0, 4, false);
    int32_t swapped = (int32_t)get_int(buf, 0, 4, true);
    if (native == HDR1_SIZE || native == HDR2_SIZE) {
        h->swap = false;
        h->hdr_size = native;
    } else if (swapped == HDR1_SIZE || swapped == HDR2_SIZE) {
        h->swap = true;
        h->hdr_size = swapped;
    } else {
        return vt_error_set(err, VT_EFORMAT,
                            "sizeof_hdr = %d: expected 348 (NIfTI-1) or 540 (NIfTI-2), "
                            "in either byte order",
                            (int)native);
    }
    h->version = h->hdr_size == HDR1_SIZE ? 1 : 2;
    if (got < h->hdr_size)
        return vt_error_set(err, VT_EFORMAT,
                            "sizeof_hdr = %d but the file ends after %d bytes "
                            "(truncated header)",
                            h->hdr_size, got);
    if (h->version == 1) {
        const char *m = (const char *)buf + offsetof(struct nifti_1_header, magic);
        if (memcmp(m, "ni1", 4) == 0)
            return vt_error_set(err, VT_EUNSUPPORTED,
                                "magic \"ni1\": the two-file .hdr/.img form of NIfTI-1 "
                                "is not supported; convert it to a single .nii");
        if (memcmp(m, "n+1", 4) != 0)
            return vt_error_set(err, VT_EFORMAT,
                                "magic = %02x %02x %02x %02x: a NIfTI-1 file needs "
                                "\"n+1\\0\"",
                                (unsigned char)m[0], (unsigned char)m[1],
                                (unsigned char)m[2], (unsigned char)m[3]);
    } else {
        const char *m = (const char *)buf + offsetof(struct nifti_2_header, magic);
        if (memcmp(m, "ni2\0\r\n\032\n", 8) == 0)
            return vt_error_set(err, VT_EUNSUPPORTED,
                                "magic \"ni2\": the two-file .hdr/.img form of NIfTI-2 "
                                "is not supported; convert it to a single .nii");
        if (memcmp(m, "n+2\0\r\n\032\n", 8) != 0)
            return vt_error_set(err, VT_EFORMAT,
                                "magic = %02x %02x %02x %02x ...: a NIfTI-2 file needs "
                                "\"n+2\\0\\r\\n\\032\\n\"",
                                (unsigned char)m[0], (unsigned char)m[1],
                                (unsigned char)m[2], (unsigned char)m[3]);
    }
    return VT_OK;
}

#define F1(field) offsetof(struct nifti_1_header, field)
#define F2(field) offsetof(struct nifti_2_header, field)

static void decode_v1(struct nii_hdr *h, const unsigned char *b)
{
    bool s = h->swap;
    for (int d = 0; d < 8; d++) {
        h->dim[d] = get_int(b, F1(dim) + 2 * (size_t)d, 2, s);
        h->pixdim[d] = get_real(b, F1(pixdim) + 4 * (size_t)d, 4, s);
    }
    h->datatype = (int)get_int(b, F1(datatype), 2, s);
    h->bitpix = (int)get_int(b, F1(bitpix), 2, s);
    h->vox_offset = get_real(b, F1(vox_offset), 4, s);
    h->scl_slope = get_real(b, F1(scl_slope), 4, s);
    h->scl_inter = get_real(b, F1(scl_inter), 4, s);
    h->qform_code = (int)get_int(b, F1(qform_code), 2, s);
    h->sform_code = (int)get_int(b, F1(sform_code), 2, s);
    h->quatern[0] = get_real(b, F1(quatern_b), 4, s);
    h->quatern[1] = get_real(b, F1(quatern_c), 4, s);
    h->quatern[2] = get_real(b, F1(quatern_d), 4, s);
    h->qoffset[0] = get_real(b, F1(qoffset_x), 4, s);
    h->qoffset[1] = get_real(b, F1(qoffset_y), 4, s);
    h->qoffset[2] = get_real(b, F1(qoffset_z), 4, s);
    for (int c = 0; c < 4; c++) {
        h->srow[0][c] = get_real(b, F1(srow_x) + 4 * (size_t)c, 4, s);
        h->srow[1][c] = get_real(b, F1(srow_y) + 4 * (size_t)c, 4, s);
        h->srow[2][c] = get_real(b, F1(srow_z) + 4 * (size_t)c, 4, s);
    }
}

static void decode_v2(struct nii_hdr *h, const unsigned char *b)
{
    bool s = h->swap;
    for (int d = 0; d < 8; d++) {
        h->dim[d] = get_int(b, F2(dim) + 8 * (size_t)d, 8, s);
        h->pixdim[d] = get_real(b, F2(pixdim) + 8 * (size_t)d, 8, s);
    }
    h->datatype = (int)get_int(b, F2(datatype), 2, s);
    h->bitpix = (int)get_int(b, F2(bitpix), 2, s);
    h->vox_offset = (double)get_int(b, F2(vox_offset), 8, s);
    h->scl_slope = get_real(b, F2(scl_slope), 8, s);
    h->scl_inter = get_real(b, F2(scl_inter), 8, s);
    h->qform_code = (int)get_int(b, F2(qform_code), 4, s);
    h->sform_code = (int)get_int(b, F2(sform_code), 4, s);
    h->quatern[0] = get_real(b, F2(quatern_b), 8, s);
    h->quatern[1] = get_real(b, F2(quatern_c), 8, s);
    h->quatern[2] = get_real(b, F2(quatern_d), 8, s);
    h->qoffset[0] = get_real(b, F2(qoffset_x), 8, s);
    h->qoffset[1] = get_real(b, F2(qoffset_y), 8, s);
    h->qoffset[2] = get_real(b, F2(qoffset_z), 8, s);
    for (int c = 0; c < 4; c++) {
        h->srow[0][c] = get_real(b, F2(srow_x) + 8 * (size_t)c, 8, s);
        h->srow[1][c] = get_real(b, F2(srow_y) + 8 * (size_t)c, 8, s);
        h->srow[2][c] = get_real(b, F2(srow_z) + 8 * (size_t)c, 8, s);
    }
}

/* The geometry of the data: what is read, how much, and where. */
struct nii_layout {
    int n[3];
    int64_t nt, t;     /* volumes in the file, volume taken */
    int64_t nvox;      /* voxels of one 3D volume */
    int64_t bytes3d;   /* bytes of one 3D volume */
    int64_t bytes_all; /* bytes of all volumes */
    int64_t offset;    /* vox_offset as an integer */
    int bpv;           /* bytes per voxel */
    double spacing[3];
};

static enum vt_status check_dims(const struct nii_hdr *h,
                                 const struct vt_volume_read_opts *opts,
                                 struct nii_layout *lay, struct vt_error *err)
{
    int64_t ndim = h->dim[0];
    if (ndim < 1 || ndim > 7)
        return vt_error_set(err, VT_EFORMAT, "dim[0] = %lld: must be in 1..7",
                            (long long)ndim);
    int64_t dim[8];
    for (int d = 1; d < 8; d++) {
        dim[d] = d <= ndim ? h->dim[d] : 1;
        if (dim[d] < 1)
            return vt_error_set(err, VT_EFORMAT,
                                "dim[%d] = %lld: every used dimension must be >= 1", d,
                                (long long)dim[d]);
    }
    for (int d = 5; d < 8; d++)
        if (dim[d] > 1)
            return vt_error_set(err, VT_EUNSUPPORTED,
                                "dim[%d] = %lld: dimensions beyond the 4th are not "
                                "supported",
                                d, (long long)dim[d]);
    for (int d = 1; d <= 3; d++) {
        if (dim[d] > INT_MAX)
            return vt_error_set(err, VT_ETOOLARGE, "dim[%d] = %lld exceeds %d", d,
                                (long long)dim[d], INT_MAX);
        lay->n[d - 1] = (int)dim[d];
    }
    lay->nt = dim[4];
    bool allow = opts && opts->allow_4d;
    if (lay->nt > 1 && !allow)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "dim[4] = %lld: 4D file refused (allow_4d with t_index "
                            "selects one volume)",
                            (long long)lay->nt);
    lay->t = allow ? opts->t_index : 0;
    if (lay->t < 0 || lay->t >= lay->nt)
        return vt_error_set(err, VT_ERANGE, "t_index = %lld out of range: dim[4] = %lld",
                            (long long)lay->t, (long long)lay->nt);
    int64_t v = 0, all = 0;
    bool ovf = __builtin_mul_overflow(dim[1], dim[2], &v);
    ovf = ovf || __builtin_mul_overflow(v, dim[3], &v);
    ovf = ovf || __builtin_mul_overflow(v, dim[4], &all);
    if (ovf)
        return vt_error_set(err, VT_ETOOLARGE,
                            "dim[1..4] = %lld x %lld x %lld x %lld: the voxel count "
                            "overflows 64 bits",
                            (long long)dim[1], (long long)dim[2], (long long)dim[3],
                            (long long)dim[4]);
    lay->nvox = v;
    if (opts && opts->max_voxels > 0 && v > opts->max_voxels)
        return vt_error_set(err, VT_ETOOLARGE,
                            "dim[1..3] = %lld x %lld x %lld: %lld voxels exceed the "
                            "limit max_voxels = %lld",
                            (long long)dim[1], (long long)dim[2], (long long)dim[3],
                            (long long)v, (long long)opts->max_voxels);
    lay->bpv = datatype_bytes(h->datatype);
    if (lay->bpv == 0)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "datatype = %d (%s) is not supported; supported: uint8, "
                            "int8, int16, uint16, int32, uint32, float32, float64",
                            h->datatype, nifti_datatype_string(h->datatype));
    if (h->bitpix != 8 * lay->bpv)
        return vt_error_set(
            err, VT_EFORMAT, "bitpix = %d does not match datatype %d (%s, %d bits)",
            h->bitpix, h->datatype, nifti_datatype_string(h->datatype), 8 * lay->bpv);
    size_t fbytes;
    if (__builtin_mul_overflow(v, (int64_t)lay->bpv, &lay->bytes3d) ||
        __builtin_mul_overflow(all, (int64_t)lay->bpv, &lay->bytes_all) ||
        __builtin_mul_overflow((size_t)v, sizeof(float), &fbytes))
        return vt_error_set(err, VT_ETOOLARGE,
                            "dim[1..4] = %lld x %lld x %lld x %lld: the byte count "
                            "overflows",
                            (long long)dim[1], (long long)dim[2], (long long)dim[3],
                            (long long)dim[4]);
    return VT_OK;
}

static enum vt_status check_pixdim(const struct nii_hdr *h, struct nii_layout *lay,
                                   struct vt_error *err)
{
    for (int d = 1; d <= 3; d++) {
        double p = h->pixdim[d];
        bool ok = isfinite(p) && p > 0;
        if (!ok && d > h->dim[0]) {
            /* An unused axis carries no spacing; any positive value does. */
            p = 1.0;
            ok = true;
        }
        if (!ok)
            return vt_error_set(err, VT_EFORMAT,
                                "pixdim[%d] = %g: voxel spacing must be positive and "
                                "finite",
                                d, p);
        lay->spacing[d - 1] = fabs(p);
    }
    return VT_OK;
}

/* vox_offset is a float in NIfTI-1: it must still name a whole byte. */
static enum vt_status check_offset(const struct nii_hdr *h, struct nii_layout *lay,
                                   struct vt_error *err)
{
    double o = h->vox_offset;
    if (!isfinite(o) || o < h->hdr_size || o != floor(o) || o > 9.0e15)
        return vt_error_set(err, VT_EFORMAT,
                            "vox_offset = %g: must be a whole number >= sizeof_hdr (%d)",
                            o, h->hdr_size);
    lay->offset = (int64_t)o;
    int64_t end;
    if (__builtin_add_overflow(lay->offset, lay->bytes_all, &end))
        return vt_error_set(err, VT_ETOOLARGE,
                            "vox_offset = %lld plus %lld data bytes overflows",
                            (long long)lay->offset, (long long)lay->bytes_all);
    return VT_OK;
}

/* Plain file: the data must fit exactly.  Gzip: bounded by deflate's ratio. */
static enum vt_status check_file_size(const struct nii_layout *lay, const char *path,
                                      bool plain, struct vt_error *err)
{
    struct stat st;
    if (stat(path, &st) != 0)
        return vt_error_set(err, VT_EIO, "cannot stat the file: %s", strerror(errno));
    int64_t size = (int64_t)st.st_size;
    int64_t need = lay->offset + lay->bytes_all;
    if (plain && need > size)
        return vt_error_set(err, VT_EFORMAT,
                            "data truncated: vox_offset %lld + %lld data bytes = %lld "
                            "exceeds the file size %lld",
                            (long long)lay->offset, (long long)lay->bytes_all,
                            (long long)need, (long long)size);
    if (!plain && need / GZ_MAX_RATIO > size + 1024)
        return vt_error_set(err, VT_EFORMAT,
                            "data truncated: vox_offset %lld + %lld data bytes cannot "
                            "be held by a gzip file of %lld bytes",
                            (long long)lay->offset, (long long)lay->bytes_all,
                            (long long)size);
    return VT_OK;
}

static enum vt_status make_affine(const struct nii_hdr *h, const struct nii_layout *lay,
                                  double a[3][4], struct vt_error *err)
{
    static const char axis[3] = {'x', 'y', 'z'};
    if (h->sform_code > 0) {
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 4; c++) {
                if (!isfinite(h->srow[r][c]))
                    return vt_error_set(err, VT_EFORMAT,
                                        "srow_%c[%d] = %g: the sform must be finite",
                                        axis[r], c, h->srow[r][c]);
                a[r][c] = h->srow[r][c];
            }
        return VT_OK;
    }
    if (h->qform_code > 0) {
        double q2 = 0;
        for (int i = 0; i < 3; i++) {
            if (!isfinite(h->quatern[i]) || !isfinite(h->qoffset[i]))
                return vt_error_set(err, VT_EFORMAT,
                                    "quatern_%c / qoffset_%c: the qform must be finite",
                                    "bcd"[i], axis[i]);
            q2 += h->quatern[i] * h->quatern[i];
        }
        /* Stored as floats, so b^2+c^2+d^2 may exceed 1 by rounding only. */
        if (q2 > 1.0 + 1e-5)
            return vt_error_set(err, VT_EFORMAT,
                                "quatern_b,c,d: b^2+c^2+d^2 = %g exceeds 1", q2);
        double qfac = h->pixdim[0] < 0 ? -1.0 : 1.0;
        nifti_dmat44 m = nifti_quatern_to_dmat44(
            h->quatern[0], h->quatern[1], h->quatern[2], h->qoffset[0], h->qoffset[1],
            h->qoffset[2], lay->spacing[0], lay->spacing[1], lay->spacing[2], qfac);
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 4; c++)
                a[r][c] = m.m[r][c];
        return VT_OK;
    }
    memset(a, 0, sizeof(double) * 12);
    for (int d = 0; d < 3; d++)
        a[d][d] = lay->spacing[d];
    return VT_OK;
}

/* ------------------------------------------------------------------ data */

static enum vt_status bad_voxel(int64_t idx, const int n[3], double raw, double v,
                                struct vt_error *err)
{
    int64_t i = idx % n[0], j = (idx / n[0]) % n[1], k = idx / ((int64_t)n[0] * n[1]);
    if (!isfinite(raw))
        return vt_error_set(err, VT_EFORMAT,
                            "voxel (i,j,k) = (%lld,%lld,%lld) is %s: NaN/Inf voxels are "
                            "refused",
                            (long long)i, (long long)j, (long long)k,
                            isnan(raw) ? "NaN" : "Inf");
    return vt_error_set(err, VT_EFORMAT,
                        "voxel (i,j,k) = (%lld,%lld,%lld): value %g (raw %g, after "
                        "scl_slope/scl_inter) is outside the float range",
                        (long long)i, (long long)j, (long long)k, v, raw);
}

/* zlib's gzerror() starts its message with the file name; messages here
 * never carry paths (they may reach an HTTP client), so that is cut off.
 * System errors give VT_EIO, a corrupt stream VT_EFORMAT. */
static enum vt_status gz_fail(gzFile f, const char *path, enum vt_status code,
                              const char *what, struct vt_error *err)
{
    int zerr = Z_OK;
    const char *msg = gzerror(f, &zerr);
    if (zerr == Z_ERRNO)
        return vt_error_set(err, VT_EIO, "error %s: %s", what, strerror(errno));
    size_t n = strlen(path);
    if (msg && strncmp(msg, path, n) == 0 && msg[n] == ':')
        for (msg += n + 1; *msg == ' ';)
            msg++;
    return vt_error_set(err, code, "gzip stream error %s: %s", what,
                        msg && *msg ? msg : "unknown zlib error");
}

static enum vt_status read_data(gzFile f, const char *path, const struct nii_hdr *h,
                                const struct nii_layout *lay, float *out,
                                struct vt_error *err)
{
    int64_t start = lay->offset + lay->t * lay->bytes3d;
    if (gzseek(f, (z_off_t)start, SEEK_SET) != (z_off_t)start)
        return vt_error_set(err, VT_EFORMAT,
                            "data truncated: cannot reach vox_offset %lld (+ volume "
                            "%lld)",
                            (long long)lay->offset, (long long)lay->t);
    double slope = h->scl_slope, inter = h->scl_inter;
    bool scale = isfinite(slope) && slope != 0;
    if (scale && !isfinite(inter))
        inter = 0;
    unsigned char *buf = malloc(CHUNK_BYTES);
    if (!buf)
        return vt_error_set(err, VT_ENOMEM, "out of memory for the read buffer");
    enum vt_status st = VT_OK;
    int64_t done = 0, idx = 0;
    while (done < lay->bytes3d) {
        int64_t want = lay->bytes3d - done;
        if (want > CHUNK_BYTES)
            want = CHUNK_BYTES;
        int got = gzread(f, buf, (unsigned)want);
        if (got < 0) {
            st = gz_fail(f, path, VT_EFORMAT, "reading the data", err);
            goto fail;
        }
        if (got < want) {
            st = vt_error_set(err, VT_EFORMAT,
                              "data truncated: read %lld of %lld data bytes after "
                              "vox_offset %lld",
                              (long long)(done + got), (long long)lay->bytes3d,
                              (long long)lay->offset);
            goto fail;
        }
        for (int64_t b = 0; b < want; b += lay->bpv, idx++) {
            double raw = voxel_value(buf + b, h->datatype, h->swap);
            double v = scale ? raw * slope + inter : raw;
            if (!isfinite(v) || fabs(v) > FLT_MAX) {
                st = bad_voxel(idx, lay->n, raw, v, err);
                goto fail;
            }
            out[idx] = (float)v;
        }
        done += want;
    }
fail:
    free(buf);
    return st;
}

static enum vt_status parse_header(gzFile f, const char *path,
                                   const struct vt_volume_read_opts *opts,
                                   struct nii_hdr *h, struct nii_layout *lay,
                                   struct vt_error *err)
{
    unsigned char buf[HDR2_SIZE];
    memset(buf, 0, sizeof buf);
    int got = gzread(f, buf, sizeof buf);
    if (got < 0)
        return gz_fail(f, path, VT_EFORMAT, "reading the header", err);
    enum vt_status st = detect_version(h, buf, got, err);
    if (st != VT_OK)
        return st;
    if (h->version == 1)
        decode_v1(h, buf);
    else
        decode_v2(h, buf);
    if ((st = check_dims(h, opts, lay, err)) != VT_OK ||
        (st = check_pixdim(h, lay, err)) != VT_OK ||
        (st = check_offset(h, lay, err)) != VT_OK)
        return st;
    return check_file_size(lay, path, gzdirect(f) == 1, err);
}

enum vt_status vt_volume_read(struct vt_volume **out, const char *path,
                              const struct vt_volume_read_opts *opts,
                              struct vt_error *err)
{
    if (!out || !path)
        return vt_error_set(err, VT_EINVAL, "vt_volume_read: NULL argument");
    gzFile f = gzopen(path, "rb");
    if (!f)
        return vt_error_set(err, VT_EIO, "cannot open the file: %s",
                            errno ? strerror(errno) : "out of memory");
    gzbuffer(f, 256 * 1024);
    struct vt_volume *vol = NULL;
    struct nii_hdr h;
    struct nii_layout lay;
    memset(&h, 0, sizeof h);
    memset(&lay, 0, sizeof lay);
    enum vt_status st = parse_header(f, path, opts, &h, &lay, err);
    if (st != VT_OK)
        goto fail;
    if ((st = vt_volume_create(&vol, lay.n[0], lay.n[1], lay.n[2], lay.spacing)) !=
        VT_OK) {
        vt_error_set(err, st, "cannot allocate %lld voxels: %s", (long long)lay.nvox,
                     vt_status_message(st));
        goto fail;
    }
    if ((st = make_affine(&h, &lay, vol->affine, err)) != VT_OK ||
        (st = read_data(f, path, &h, &lay, vol->data, err)) != VT_OK)
        goto fail;
    vol->datatype = h.datatype;
    vol->nifti_version = h.version;
    vt_volume_update_range(vol);
    gzclose(f);
    *out = vol;
    return VT_OK;
fail:
    vt_volume_destroy(vol);
    gzclose(f);
    return st;
}

/* ----------------------------------------------------------------- write */

static bool ends_with(const char *s, const char *suffix)
{
    size_t n = strlen(s), m = strlen(suffix);
    return n >= m && strcmp(s + n - m, suffix) == 0;
}

/* qform only when the affine is a rotation (or reflection) times
 * diag(spacing): then the quaternion holds the same transform. */
static void fill_qform(const struct vt_volume *vol, struct nifti_1_header *hd)
{
    double col[3][3];
    for (int c = 0; c < 3; c++)
        for (int r = 0; r < 3; r++)
            col[c][r] = vol->affine[r][c];
    for (int c = 0; c < 3; c++) {
        double n =
            sqrt(col[c][0] * col[c][0] + col[c][1] * col[c][1] + col[c][2] * col[c][2]);
        if (!(fabs(n - vol->spacing_mm[c]) <= 1e-6 * vol->spacing_mm[c]))
            return;
        for (int c2 = 0; c2 < c; c2++) {
            double dot =
                col[c][0] * col[c2][0] + col[c][1] * col[c2][1] + col[c][2] * col[c2][2];
            if (fabs(dot) > 1e-6 * vol->spacing_mm[c] * vol->spacing_mm[c2])
                return;
        }
    }
    nifti_dmat44 m;
    memset(&m, 0, sizeof m);
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 4; c++)
            m.m[r][c] = vol->affine[r][c];
    m.m[3][3] = 1;
    double qb, qc, qd, qx, qy, qz, dx, dy, dz, qfac;
    nifti_dmat44_to_quatern(m, &qb, &qc, &qd, &qx, &qy, &qz, &dx, &dy, &dz, &qfac);
    hd->qform_code = NIFTI_XFORM_ALIGNED_ANAT;
    hd->quatern_b = (float)qb;
    hd->quatern_c = (float)qc;
    hd->quatern_d = (float)qd;
    hd->qoffset_x = (float)qx;
    hd->qoffset_y = (float)qy;
    hd->qoffset_z = (float)qz;
    hd->pixdim[0] = qfac < 0 ? -1.0f : 1.0f;
}

static void fill_header(const struct vt_volume *vol, struct nifti_1_header *hd)
{
    memset(hd, 0, sizeof *hd);
    hd->sizeof_hdr = HDR1_SIZE;
    hd->dim[0] = 3;
    hd->dim[1] = (short)vol->nx;
    hd->dim[2] = (short)vol->ny;
    hd->dim[3] = (short)vol->nz;
    for (int d = 4; d < 8; d++)
        hd->dim[d] = 1;
    hd->datatype = DT_FLOAT32;
    hd->bitpix = 32;
    hd->pixdim[0] = 1.0f;
    for (int d = 0; d < 3; d++)
        hd->pixdim[d + 1] = (float)vol->spacing_mm[d];
    hd->vox_offset = 352.0f;
    hd->scl_slope = 1.0f;
    hd->scl_inter = 0.0f;
    hd->xyzt_units = NIFTI_UNITS_MM;
    hd->cal_min = vol->vmin;
    hd->cal_max = vol->vmax;
    snprintf(hd->descrip, sizeof hd->descrip, "voxtet");
    hd->sform_code = NIFTI_XFORM_ALIGNED_ANAT;
    for (int c = 0; c < 4; c++) {
        hd->srow_x[c] = (float)vol->affine[0][c];
        hd->srow_y[c] = (float)vol->affine[1][c];
        hd->srow_z[c] = (float)vol->affine[2][c];
    }
    fill_qform(vol, hd);
    memcpy(hd->magic, "n+1", 4);
}

static enum vt_status write_all(gzFile f, const char *path, const void *p, size_t n,
                                struct vt_error *err)
{
    const unsigned char *b = p;
    while (n > 0) {
        unsigned part = n > CHUNK_BYTES ? CHUNK_BYTES : (unsigned)n;
        if (gzwrite(f, b, part) != (int)part)
            return gz_fail(f, path, VT_EIO, "writing", err);
        b += part;
        n -= part;
    }
    return VT_OK;
}

enum vt_status vt_volume_write(const struct vt_volume *vol, const char *path,
                               struct vt_error *err)
{
    if (!vol || !path || !vol->data)
        return vt_error_set(err, VT_EINVAL, "vt_volume_write: NULL argument");
    if (vol->nx > SHRT_MAX || vol->ny > SHRT_MAX || vol->nz > SHRT_MAX)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "dim = %d x %d x %d: NIfTI-1 dimensions are limited to %d",
                            vol->nx, vol->ny, vol->nz, SHRT_MAX);
    bool gz = ends_with(path, ".gz");
    if (!gz && !ends_with(path, ".nii"))
        return vt_error_set(err, VT_EINVAL, "output name must end in .nii or .nii.gz");
    struct nifti_1_header hd;
    fill_header(vol, &hd);
    errno = 0;
    gzFile f = gzopen(path, gz ? "wb6" : "wbT");
    if (!f)
        return vt_error_set(err, VT_EIO, "cannot create the file: %s",
                            errno ? strerror(errno) : "out of memory");
    static const unsigned char ext[4] = {0, 0, 0, 0};
    size_t n = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    enum vt_status st = write_all(f, path, &hd, sizeof hd, err);
    if (st == VT_OK)
        st = write_all(f, path, ext, sizeof ext, err);
    if (st == VT_OK)
        st = write_all(f, path, vol->data, n * sizeof(float), err);
    int zst = gzclose(f);
    if (st == VT_OK && zst != Z_OK)
        st = vt_error_set(err, VT_EIO, "write failed when closing the file: %s",
                          zst == Z_ERRNO ? strerror(errno) : "zlib error");
    if (st != VT_OK)
        remove(path);
    return st;
}

/* ---------------------------------------------------------------- basics */

enum vt_status vt_volume_create(struct vt_volume **out, int nx, int ny, int nz,
                                const double spacing_mm[3])
{
    if (!out || !spacing_mm || nx < 1 || ny < 1 || nz < 1)
        return VT_EINVAL;
    for (int d = 0; d < 3; d++)
        if (!(isfinite(spacing_mm[d]) && spacing_mm[d] > 0))
            return VT_EINVAL;
    size_t n, bytes;
    if (__builtin_mul_overflow((size_t)nx, (size_t)ny, &n) ||
        __builtin_mul_overflow(n, (size_t)nz, &n) ||
        __builtin_mul_overflow(n, sizeof(float), &bytes))
        return VT_ENOMEM;
    struct vt_volume *vol = calloc(1, sizeof *vol);
    if (!vol)
        return VT_ENOMEM;
    vol->data = calloc(n, sizeof(float));
    if (!vol->data) {
        free(vol);
        return VT_ENOMEM;
    }
    vol->nx = nx;
    vol->ny = ny;
    vol->nz = nz;
    for (int d = 0; d < 3; d++) {
        vol->spacing_mm[d] = spacing_mm[d];
        vol->affine[d][d] = spacing_mm[d];
    }
    *out = vol;
    return VT_OK;
}

void vt_volume_destroy(struct vt_volume *vol)
{
    if (!vol)
        return;
    free(vol->data);
    free(vol);
}

void vt_volume_update_range(struct vt_volume *vol)
{
    size_t n = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    float lo = vol->data[0], hi = vol->data[0];
    for (size_t i = 1; i < n; i++) {
        float v = vol->data[i];
        lo = v < lo ? v : lo;
        hi = v > hi ? v : hi;
    }
    vol->vmin = lo;
    vol->vmax = hi;
}

void vt_volume_box(const struct vt_volume *vol, double hi[3])
{
    hi[0] = (vol->nx - 1) * vol->spacing_mm[0];
    hi[1] = (vol->ny - 1) * vol->spacing_mm[1];
    hi[2] = (vol->nz - 1) * vol->spacing_mm[2];
}

/* Cell index and fraction along one axis; a single-voxel axis has none. */
static void locate(double x, double h, int n, int *i0, double *t)
{
    double u = x / h;
    if (!(u > 0)) { /* also catches NaN */
        *i0 = 0;
        *t = 0;
        return;
    }
    if (u >= n - 1) {
        *i0 = n >= 2 ? n - 2 : 0;
        *t = n >= 2 ? 1.0 : 0.0;
        return;
    }
    int i = (int)u;
    *i0 = i;
    *t = u - i;
}

float vt_volume_sample(const struct vt_volume *vol, const double p[3])
{
    int i, j, k;
    double tx, ty, tz;
    locate(p[0], vol->spacing_mm[0], vol->nx, &i, &tx);
    locate(p[1], vol->spacing_mm[1], vol->ny, &j, &ty);
    locate(p[2], vol->spacing_mm[2], vol->nz, &k, &tz);
    size_t sx = vol->nx > 1 ? 1 : 0;
    size_t sy = vol->ny > 1 ? (size_t)vol->nx : 0;
    size_t sz = vol->nz > 1 ? (size_t)vol->nx * (size_t)vol->ny : 0;
    const float *c = vol->data + (size_t)i +
                     (size_t)vol->nx * ((size_t)j + (size_t)vol->ny * (size_t)k);
    double c00 = c[0] + tx * (c[sx] - c[0]);
    double c10 = c[sy] + tx * (c[sy + sx] - c[sy]);
    double c01 = c[sz] + tx * (c[sz + sx] - c[sz]);
    double c11 = c[sz + sy] + tx * (c[sz + sy + sx] - c[sz + sy]);
    double c0 = c00 + ty * (c10 - c00);
    double c1 = c01 + ty * (c11 - c01);
    return (float)(c0 + tz * (c1 - c0));
}

void vt_volume_to_scanner(const struct vt_volume *vol, const double p[3], double out[3])
{
    double ijk[3];
    for (int d = 0; d < 3; d++)
        ijk[d] = p[d] / vol->spacing_mm[d];
    for (int r = 0; r < 3; r++)
        out[r] = vol->affine[r][0] * ijk[0] + vol->affine[r][1] * ijk[1] +
                 vol->affine[r][2] * ijk[2] + vol->affine[r][3];
}
