/* Tests of the volume module: the NIfTI reader on files whose header bytes
 * are built here (so each field can be corrupted on its own), the writer by
 * round trip, and trilinear sampling.
 *
 * Every malformed case asserts the status code and that the message names
 * the offending field.  Files live in a mkdtemp directory per test. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
/* cmocka needs the four headers above first. */
#include <cmocka.h>

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zlib.h>

#include <nifti1.h>
#include <nifti2.h>

#include "volume.h"

struct fix {
    char dir[64];
    char path[160];
};

static int setup(void **state)
{
    struct fix *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    snprintf(f->dir, sizeof f->dir, "/tmp/vt_volume_test.XXXXXX");
    if (!mkdtemp(f->dir)) {
        free(f);
        return -1;
    }
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    struct fix *f = *state;
    DIR *d = opendir(f->dir);
    if (d) {
        struct dirent *e;
        char p[400];
        while ((e = readdir(d)) != NULL) {
            if (strcmp(e->d_name, ".") == 0 || strcmp(e->d_name, "..") == 0)
                continue;
            snprintf(p, sizeof p, "%s/%s", f->dir, e->d_name);
            unlink(p);
        }
        closedir(d);
    }
    rmdir(f->dir);
    free(f);
    return 0;
}

static const char *path_in(void **state, const char *name)
{
    struct fix *f = *state;
    snprintf(f->path, sizeof f->path, "%s/%s", f->dir, name);
    return f->path;
}

static bool has_suffix(const char *s, const char *suf)
{
    size_t n = strlen(s), m = strlen(suf);
    return n >= m && strcmp(s + n - m, suf) == 0;
}

/* Writes hdr, zeros up to data_at, then the data; gzip when the name says. */
static void write_raw(const char *path, const void *hdr, size_t hlen, size_t data_at,
                      const void *data, size_t dlen)
{
    size_t total = (data_at > hlen ? data_at : hlen) + dlen;
    unsigned char *buf = calloc(1, total);
    assert_non_null(buf);
    memcpy(buf, hdr, hlen);
    if (dlen)
        memcpy(buf + (data_at > hlen ? data_at : hlen), data, dlen);
    if (has_suffix(path, ".gz")) {
        gzFile g = gzopen(path, "wb");
        assert_non_null(g);
        assert_int_equal(gzwrite(g, buf, (unsigned)total), (int)total);
        assert_int_equal(gzclose(g), Z_OK);
    } else {
        FILE *fp = fopen(path, "wb");
        assert_non_null(fp);
        assert_int_equal(fwrite(buf, 1, total, fp), total);
        assert_int_equal(fclose(fp), 0);
    }
    free(buf);
}

static void h1_init(struct nifti_1_header *h, int nx, int ny, int nz, int dt, int bitpix)
{
    memset(h, 0, sizeof *h);
    h->sizeof_hdr = 348;
    h->dim[0] = 3;
    h->dim[1] = (short)nx;
    h->dim[2] = (short)ny;
    h->dim[3] = (short)nz;
    for (int d = 4; d < 8; d++)
        h->dim[d] = 1;
    for (int d = 0; d < 8; d++)
        h->pixdim[d] = 1.0f;
    h->datatype = (short)dt;
    h->bitpix = (short)bitpix;
    h->vox_offset = 352.0f;
    memcpy(h->magic, "n+1", 4);
}

static void h2_init(struct nifti_2_header *h, int64_t nx, int64_t ny, int64_t nz, int dt,
                    int bitpix)
{
    memset(h, 0, sizeof *h);
    h->sizeof_hdr = 540;
    memcpy(h->magic, "n+2\0\r\n\032\n", 8);
    h->dim[0] = 3;
    h->dim[1] = nx;
    h->dim[2] = ny;
    h->dim[3] = nz;
    for (int d = 4; d < 8; d++)
        h->dim[d] = 1;
    for (int d = 0; d < 8; d++)
        h->pixdim[d] = 1.0;
    h->datatype = (int16_t)dt;
    h->bitpix = (int16_t)bitpix;
    h->vox_offset = 544;
}

static void write1(const char *path, const struct nifti_1_header *h, const void *data,
                   size_t dlen)
{
    write_raw(path, h, sizeof *h, 352, data, dlen);
}

/* Reads path expecting failure with code; returns the message. */
static void expect_fail(const char *path, const struct vt_volume_read_opts *opts,
                        enum vt_status code, const char *needle)
{
    struct vt_volume *vol = NULL;
    struct vt_error err = {0};
    enum vt_status st = vt_volume_read(&vol, path, opts, &err);
    if (st != code || !strstr(err.msg, needle))
        print_error("status %s, message \"%s\"; wanted %s containing \"%s\"\n",
                    vt_status_name(st), err.msg, vt_status_name(code), needle);
    assert_int_equal(st, code);
    assert_int_equal(err.code, code);
    assert_non_null(strstr(err.msg, needle));
    assert_null(vol);
}

static struct vt_volume *expect_read(const char *path,
                                     const struct vt_volume_read_opts *opts)
{
    struct vt_volume *vol = NULL;
    struct vt_error err = {0};
    enum vt_status st = vt_volume_read(&vol, path, opts, &err);
    if (st != VT_OK)
        print_error("read failed: %s: %s\n", vt_status_name(st), err.msg);
    assert_int_equal(st, VT_OK);
    assert_non_null(vol);
    return vol;
}

static void swap_n(void *p, size_t size, size_t count)
{
    unsigned char *b = p;
    for (size_t c = 0; c < count; c++, b += size)
        for (size_t i = 0; i < size / 2; i++) {
            unsigned char t = b[i];
            b[i] = b[size - 1 - i];
            b[size - 1 - i] = t;
        }
}

/* Byte-swaps every numeric field the reader uses, as a big-endian writer
 * would have stored them. */
static void swap_h1(struct nifti_1_header *h)
{
    swap_n(&h->sizeof_hdr, 4, 1);
    swap_n(h->dim, 2, 8);
    swap_n(&h->datatype, 2, 1);
    swap_n(&h->bitpix, 2, 1);
    swap_n(h->pixdim, 4, 8);
    swap_n(&h->vox_offset, 4, 1);
    swap_n(&h->scl_slope, 4, 1);
    swap_n(&h->scl_inter, 4, 1);
    swap_n(&h->qform_code, 2, 1);
    swap_n(&h->sform_code, 2, 1);
    swap_n(&h->quatern_b, 4, 1);
    swap_n(&h->quatern_c, 4, 1);
    swap_n(&h->quatern_d, 4, 1);
    swap_n(&h->qoffset_x, 4, 1);
    swap_n(&h->qoffset_y, 4, 1);
    swap_n(&h->qoffset_z, 4, 1);
    swap_n(h->srow_x, 4, 4);
    swap_n(h->srow_y, 4, 4);
    swap_n(h->srow_z, 4, 4);
}

/* ------------------------------------------------------------ malformed */

static const int16_t k_i16_8[8] = {1, 2, 3, 4, 5, 6, 7, 8};

static void test_truncated_nii(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "trunc.nii");
    write1(p, &h, k_i16_8, 15); /* 16 bytes needed */
    expect_fail(p, NULL, VT_EFORMAT, "truncated");
    expect_fail(p, NULL, VT_EFORMAT, "vox_offset");
}

static void test_truncated_gz(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "trunc.nii.gz");
    write1(p, &h, k_i16_8, 10);
    expect_fail(p, NULL, VT_EFORMAT, "data truncated: read 10 of 16");
}

static void test_corrupt_gzip_stream(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "corrupt.nii.gz");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    /* Flip bytes in the middle of the deflate stream. */
    FILE *fp = fopen(p, "r+b");
    assert_non_null(fp);
    assert_int_equal(fseek(fp, 20, SEEK_SET), 0);
    unsigned char junk[16];
    memset(junk, 0xA5, sizeof junk);
    assert_int_equal(fwrite(junk, 1, sizeof junk, fp), sizeof junk);
    fclose(fp);
    expect_fail(p, NULL, VT_EFORMAT, "gzip");
    /* zlib puts the file name in its messages; ours never carry paths. */
    struct fix *f = *state;
    struct vt_volume *v = NULL;
    struct vt_error err = {0};
    assert_int_equal(vt_volume_read(&v, p, NULL, &err), VT_EFORMAT);
    assert_null(strstr(err.msg, f->dir));
    assert_int_equal(vt_volume_read(&v, f->dir, NULL, &err), VT_EIO);
    assert_non_null(strstr(err.msg, "Is a directory"));
    assert_null(strstr(err.msg, f->dir));
    assert_null(v);
}

static void test_bad_magic(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    memcpy(h.magic, "n+3", 4);
    const char *p = path_in(state, "magic.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "magic");

    memcpy(h.magic, "ni1", 4);
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EUNSUPPORTED, "two-file");

    struct nifti_2_header h2;
    h2_init(&h2, 2, 2, 2, DT_INT16, 16);
    h2.magic[5] = 'X';
    write_raw(p, &h2, sizeof h2, 544, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "magic");
}

static void test_sizeof_hdr(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    h.sizeof_hdr = 349;
    const char *p = path_in(state, "size.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "sizeof_hdr = 349");

    /* Empty file and a header cut short. */
    write_raw(p, "", 0, 0, NULL, 0);
    expect_fail(p, NULL, VT_EFORMAT, "sizeof_hdr");
    h.sizeof_hdr = 348;
    write_raw(p, &h, 200, 0, NULL, 0);
    expect_fail(p, NULL, VT_EFORMAT, "truncated header");
    expect_fail(path_in(state, "missing.nii"), NULL, VT_EIO, "cannot open");
}

static void test_dim0(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "dim0.nii");
    h.dim[0] = 0;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "dim[0] = 0");
    h.dim[0] = 8;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "dim[0] = 8");
}

static void test_zero_dim(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 0, 2, DT_INT16, 16);
    const char *p = path_in(state, "zero.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "dim[2] = 0");
}

static void test_negative_dim(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, -2, DT_INT16, 16);
    const char *p = path_in(state, "neg.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "dim[3] = -2");
}

/* 32767^3 voxels (35 TB) in a tiny file: refused before any allocation. */
static void test_huge_dims(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 32767, 32767, 32767, DT_UINT8, 8);
    const char *p = path_in(state, "huge.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "exceeds the file size");
    const char *pz = path_in(state, "huge.nii.gz");
    write1(pz, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(pz, NULL, VT_EFORMAT, "gzip file of");
    /* dim[4] large too: still only voxel arithmetic, no overflow in int64. */
    h.dim[0] = 4;
    h.dim[4] = 32767;
    struct vt_volume_read_opts o = {.allow_4d = true, .t_index = 0};
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, &o, VT_EFORMAT, "vox_offset");
}

static void test_dims_overflow(void **state)
{
    const char *p = path_in(state, "ovf.nii");
    struct nifti_2_header h;
    /* 2^30 * 2^30 * 2^30 voxels overflows int64. */
    h2_init(&h, 1LL << 30, 1LL << 30, 1LL << 30, DT_UINT8, 8);
    write_raw(p, &h, sizeof h, 544, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_ETOOLARGE, "dim[1..4]");
    expect_fail(p, NULL, VT_ETOOLARGE, "overflows 64 bits");
    /* 2^61 voxels fit, but 8 bytes each overflow the byte count. */
    h2_init(&h, 1LL << 20, 1LL << 20, 1LL << 21, DT_FLOAT64, 64);
    write_raw(p, &h, sizeof h, 544, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_ETOOLARGE, "byte count overflows");
    /* A dimension that does not fit an int. */
    h2_init(&h, 1LL << 31, 1, 1, DT_UINT8, 8);
    write_raw(p, &h, sizeof h, 544, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_ETOOLARGE, "dim[1] = 2147483648");
}

static void test_unsupported_datatype(void **state)
{
    struct nifti_1_header h;
    const char *p = path_in(state, "dt.nii");
    float data[16] = {0};
    h1_init(&h, 2, 2, 2, DT_COMPLEX64, 64);
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EUNSUPPORTED, "datatype = 32");
    h1_init(&h, 2, 2, 2, DT_RGB24, 24);
    write1(p, &h, data, 24);
    expect_fail(p, NULL, VT_EUNSUPPORTED, "datatype = 128");
    h1_init(&h, 2, 2, 2, DT_INT64, 64);
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EUNSUPPORTED, "datatype = 1024");
    /* Supported type, wrong bitpix. */
    h1_init(&h, 2, 2, 2, DT_INT16, 32);
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EFORMAT, "bitpix = 32");
}

static void test_nan_inf_voxel(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 3, 3, 2, DT_FLOAT32, 32);
    float data[18];
    for (int i = 0; i < 18; i++)
        data[i] = (float)i;
    data[1 + 3 * (2 + 3 * 1)] = NAN; /* (1,2,1) */
    const char *p = path_in(state, "nan.nii");
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EFORMAT, "voxel (i,j,k) = (1,2,1) is NaN");
    data[1 + 3 * (2 + 3 * 1)] = 0;
    data[2 + 3 * (0 + 3 * 1)] = -INFINITY; /* (2,0,1) */
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EFORMAT, "voxel (i,j,k) = (2,0,1) is Inf");
    /* float64 beyond the float range */
    double d[8] = {0, 0, 0, 1e300, 0, 0, 0, 0};
    h1_init(&h, 2, 2, 2, DT_FLOAT64, 64);
    write1(p, &h, d, sizeof d);
    expect_fail(p, NULL, VT_EFORMAT, "(1,1,0)");
    expect_fail(p, NULL, VT_EFORMAT, "float range");
}

static void test_vox_offset(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "off.nii");
    h.vox_offset = 4096;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "vox_offset 4096");
    const char *pz = path_in(state, "off.nii.gz");
    write1(pz, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(pz, NULL, VT_EFORMAT, "vox_offset");
    h.vox_offset = 100;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "vox_offset = 100");
    h.vox_offset = 352.5f;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "vox_offset = 352.5");
}

static void test_pixdim(void **state)
{
    struct nifti_1_header h;
    const char *p = path_in(state, "pix.nii");
    const float bad[3] = {0.0f, -1.0f, NAN};
    for (int i = 0; i < 3; i++) {
        h1_init(&h, 2, 2, 2, DT_INT16, 16);
        h.pixdim[2] = bad[i];
        write1(p, &h, k_i16_8, sizeof k_i16_8);
        expect_fail(p, NULL, VT_EFORMAT, "pixdim[2]");
    }
}

static void test_4d(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 1, 1, DT_INT16, 16);
    h.dim[0] = 4;
    h.dim[4] = 3;
    const int16_t data[6] = {10, 11, 20, 21, 30, 31};
    const char *p = path_in(state, "4d.nii");
    write1(p, &h, data, sizeof data);
    expect_fail(p, NULL, VT_EUNSUPPORTED, "dim[4] = 3");
    struct vt_volume_read_opts o = {.allow_4d = true, .t_index = 1};
    struct vt_volume *v = expect_read(p, &o);
    assert_int_equal(v->nx, 2);
    assert_true(v->data[0] == 20.0f && v->data[1] == 21.0f);
    vt_volume_destroy(v);
    o.t_index = 2;
    v = expect_read(p, &o);
    assert_true(v->data[0] == 30.0f && v->data[1] == 31.0f);
    vt_volume_destroy(v);
    o.t_index = 3;
    expect_fail(p, &o, VT_ERANGE, "t_index = 3");
    o.t_index = -1;
    expect_fail(p, &o, VT_ERANGE, "t_index = -1");
    /* dim[4] ignored when dim[0] = 3 (the standard's rule). */
    h.dim[0] = 3;
    write1(p, &h, data, sizeof data);
    v = expect_read(p, NULL);
    assert_true(v->data[0] == 10.0f && v->data[1] == 11.0f);
    vt_volume_destroy(v);
    /* 4D and gzip: the chosen volume is found through gzseek. */
    h.dim[0] = 4;
    const char *pz = path_in(state, "4d.nii.gz");
    write1(pz, &h, data, sizeof data);
    o.t_index = 2;
    v = expect_read(pz, &o);
    assert_true(v->data[0] == 30.0f && v->data[1] == 31.0f);
    vt_volume_destroy(v);
}

static void test_dim5(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 1, 1, DT_INT16, 16);
    h.dim[0] = 5;
    h.dim[5] = 2;
    const char *p = path_in(state, "5d.nii");
    write1(p, &h, k_i16_8, 8);
    struct vt_volume_read_opts o = {.allow_4d = true};
    expect_fail(p, &o, VT_EUNSUPPORTED, "dim[5] = 2");
}

static void test_max_voxels(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "max.nii");
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    struct vt_volume_read_opts o = {.max_voxels = 7};
    expect_fail(p, &o, VT_ETOOLARGE, "max_voxels = 7");
    o.max_voxels = 8;
    vt_volume_destroy(expect_read(p, &o));
}

/* ------------------------------------------------------------- positive */

static void check_type(void **state, int dt, int bitpix, const void *data, size_t len,
                       const float *expect, int n)
{
    struct nifti_1_header h;
    h1_init(&h, n, 1, 1, dt, bitpix);
    const char *p = path_in(state, "type.nii");
    write1(p, &h, data, len);
    struct vt_volume *v = expect_read(p, NULL);
    assert_int_equal(v->datatype, dt);
    assert_int_equal(v->nifti_version, 1);
    float lo = expect[0], hi = expect[0];
    for (int i = 0; i < n; i++) {
        assert_true(v->data[i] == expect[i]);
        lo = fminf(lo, expect[i]);
        hi = fmaxf(hi, expect[i]);
    }
    assert_true(v->vmin == lo && v->vmax == hi);
    vt_volume_destroy(v);
}

static void test_datatypes(void **state)
{
    const uint8_t u8[4] = {0, 1, 200, 255};
    const float fu8[4] = {0, 1, 200, 255};
    check_type(state, DT_UINT8, 8, u8, sizeof u8, fu8, 4);
    const int8_t i8[4] = {-128, -1, 0, 127};
    const float fi8[4] = {-128, -1, 0, 127};
    check_type(state, DT_INT8, 8, i8, sizeof i8, fi8, 4);
    const int16_t i16[4] = {-32768, -2, 3, 32767};
    const float fi16[4] = {-32768, -2, 3, 32767};
    check_type(state, DT_INT16, 16, i16, sizeof i16, fi16, 4);
    const uint16_t u16[4] = {0, 7, 40000, 65535};
    const float fu16[4] = {0, 7, 40000, 65535};
    check_type(state, DT_UINT16, 16, u16, sizeof u16, fu16, 4);
    const int32_t i32[4] = {-2000000000, -5, 16777216, 123456};
    const float fi32[4] = {-2000000000.0f, -5, 16777216.0f, 123456};
    check_type(state, DT_INT32, 32, i32, sizeof i32, fi32, 4);
    const uint32_t u32[4] = {0, 9, 4000000000u, 65536};
    const float fu32[4] = {0, 9, 4000000000.0f, 65536};
    check_type(state, DT_UINT32, 32, u32, sizeof u32, fu32, 4);
    const float f32[4] = {-1.5f, 0.25f, 3.0e30f, -7.0e-20f};
    check_type(state, DT_FLOAT32, 32, f32, sizeof f32, f32, 4);
    const double f64[4] = {-0.125, 1e10, 2.5, -3e-3};
    const float ff64[4] = {-0.125f, 1e10f, 2.5f, (float)-3e-3};
    check_type(state, DT_FLOAT64, 64, f64, sizeof f64, ff64, 4);
}

static void test_scaling(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 4, 1, 1, DT_INT16, 16);
    const int16_t d[4] = {0, 1, -2, 100};
    const char *p = path_in(state, "scl.nii");
    h.scl_slope = 2.0f;
    h.scl_inter = -3.0f;
    write1(p, &h, d, sizeof d);
    struct vt_volume *v = expect_read(p, NULL);
    const float e[4] = {-3, -1, -7, 197};
    for (int i = 0; i < 4; i++)
        assert_true(v->data[i] == e[i]);
    assert_true(v->vmin == -7.0f && v->vmax == 197.0f);
    vt_volume_destroy(v);
    /* slope 0 and non-finite slope mean "no scaling": inter is ignored too. */
    const float slopes[2] = {0.0f, NAN};
    for (int s = 0; s < 2; s++) {
        h.scl_slope = slopes[s];
        h.scl_inter = 50.0f;
        write1(p, &h, d, sizeof d);
        v = expect_read(p, NULL);
        for (int i = 0; i < 4; i++)
            assert_true(v->data[i] == (float)d[i]);
        vt_volume_destroy(v);
    }
}

static void assert_affine(const struct vt_volume *v, const double e[3][4], double tol)
{
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 4; c++) {
            if (fabs(v->affine[r][c] - e[r][c]) > tol)
                print_error("affine[%d][%d] = %.9g, expected %.9g\n", r, c,
                            v->affine[r][c], e[r][c]);
            assert_true(fabs(v->affine[r][c] - e[r][c]) <= tol);
        }
}

static void set_srow(struct nifti_1_header *h, const double a[3][4])
{
    for (int c = 0; c < 4; c++) {
        h->srow_x[c] = (float)a[0][c];
        h->srow_y[c] = (float)a[1][c];
        h->srow_z[c] = (float)a[2][c];
    }
}

/* qform: 90 degrees about z (b=c=0, d=sin 45), pixdim (2,3,4), qfac -1:
 * R = [[0,-1,0],[1,0,0],[0,0,1]], affine = R diag(2,3,-4) + offset. */
static const double k_qaff[3][4] = {{0, -3, 0, 10}, {2, 0, 0, 20}, {0, 0, -4, 30}};

static void set_qform(struct nifti_1_header *h)
{
    h->qform_code = 1;
    h->quatern_b = 0;
    h->quatern_c = 0;
    h->quatern_d = (float)sqrt(0.5);
    h->qoffset_x = 10;
    h->qoffset_y = 20;
    h->qoffset_z = 30;
    h->pixdim[0] = -1;
    h->pixdim[1] = 2;
    h->pixdim[2] = 3;
    h->pixdim[3] = 4;
}

static void test_transforms(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_INT16, 16);
    const char *p = path_in(state, "xf.nii");
    const double saff[3][4] = {{-2, 0, 0, 90}, {0, 3, 0.5, -126}, {0, 0, 4, -72}};
    set_qform(&h);
    h.sform_code = 2;
    set_srow(&h, saff);
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    struct vt_volume *v = expect_read(p, NULL);
    assert_affine(v, saff, 0); /* sform preferred; these values are exact floats */
    vt_volume_destroy(v);

    h.sform_code = 0;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    v = expect_read(p, NULL);
    assert_affine(v, k_qaff, 1e-6); /* float quaternion: ~1e-7 per entry */
    assert_true(v->spacing_mm[0] == 2 && v->spacing_mm[1] == 3 && v->spacing_mm[2] == 4);
    double pt[3] = {2, 3, 4}, s[3]; /* voxel (1,1,1) */
    vt_volume_to_scanner(v, pt, s);
    assert_true(fabs(s[0] - 7) < 1e-6 && fabs(s[1] - 22) < 1e-6 &&
                fabs(s[2] - 26) < 1e-6);
    vt_volume_destroy(v);

    h.qform_code = 0;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    v = expect_read(p, NULL);
    const double diag[3][4] = {{2, 0, 0, 0}, {0, 3, 0, 0}, {0, 0, 4, 0}};
    assert_affine(v, diag, 0);
    vt_volume_destroy(v);

    h.sform_code = 1;
    h.srow_y[2] = INFINITY;
    write1(p, &h, k_i16_8, sizeof k_i16_8);
    expect_fail(p, NULL, VT_EFORMAT, "srow_y[2]");
}

static void test_nifti2(void **state)
{
    struct nifti_2_header h;
    h2_init(&h, 3, 2, 2, DT_INT16, 16);
    h.pixdim[1] = 0.5;
    h.pixdim[2] = 0.75;
    h.pixdim[3] = 2.5;
    h.sform_code = 1;
    const double a[3][4] = {{0.5, 0, 0, -1.25}, {0, 0.75, 0, 2.5}, {0, 0, 2.5, 3.75}};
    memcpy(h.srow_x, a[0], sizeof h.srow_x);
    memcpy(h.srow_y, a[1], sizeof h.srow_y);
    memcpy(h.srow_z, a[2], sizeof h.srow_z);
    h.scl_slope = 0.5;
    h.scl_inter = 1;
    int16_t d[12];
    for (int i = 0; i < 12; i++)
        d[i] = (int16_t)(i * 3 - 10);
    const char *p = path_in(state, "v2.nii");
    write_raw(p, &h, sizeof h, 544, d, sizeof d);
    struct vt_volume *v = expect_read(p, NULL);
    assert_int_equal(v->nifti_version, 2);
    assert_int_equal(v->nx, 3);
    assert_int_equal(v->ny, 2);
    assert_int_equal(v->nz, 2);
    assert_true(v->spacing_mm[0] == 0.5 && v->spacing_mm[1] == 0.75 &&
                v->spacing_mm[2] == 2.5);
    assert_affine(v, a, 0);
    for (int i = 0; i < 12; i++)
        assert_true(v->data[i] == (float)(0.5 * (i * 3 - 10) + 1));
    vt_volume_destroy(v);
    /* Byte-swapped NIfTI-2: every 2/4/8-byte field and the data reversed. */
    int64_t dims[8];
    memcpy(dims, h.dim, sizeof dims);
    swap_n(&h.sizeof_hdr, 4, 1);
    swap_n(&h.datatype, 2, 1);
    swap_n(&h.bitpix, 2, 1);
    swap_n(h.dim, 8, 8);
    swap_n(h.pixdim, 8, 8);
    swap_n(&h.vox_offset, 8, 1);
    swap_n(&h.scl_slope, 8, 1);
    swap_n(&h.scl_inter, 8, 1);
    swap_n(&h.sform_code, 4, 1);
    swap_n(h.srow_x, 8, 4);
    swap_n(h.srow_y, 8, 4);
    swap_n(h.srow_z, 8, 4);
    swap_n(d, 2, 12);
    write_raw(p, &h, sizeof h, 544, d, sizeof d);
    v = expect_read(p, NULL);
    assert_int_equal(v->nx * v->ny * v->nz, dims[1] * dims[2] * dims[3]);
    assert_affine(v, a, 0);
    for (int i = 0; i < 12; i++)
        assert_true(v->data[i] == (float)(0.5 * (i * 3 - 10) + 1));
    vt_volume_destroy(v);
}

static void test_byteswapped(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 2, 2, 2, DT_FLOAT32, 32);
    set_qform(&h);
    h.scl_slope = 4;
    h.scl_inter = 1;
    float d[8] = {0.5f, -1, 2, 3, 4, 5, 6, 1e6f};
    swap_h1(&h);
    swap_n(d, 4, 8);
    const char *p = path_in(state, "be.nii");
    write1(p, &h, d, sizeof d);
    struct vt_volume *v = expect_read(p, NULL);
    const float e[8] = {3, -3, 9, 13, 17, 21, 25, 4000001};
    for (int i = 0; i < 8; i++)
        assert_true(v->data[i] == e[i]);
    assert_affine(v, k_qaff, 1e-6);
    vt_volume_destroy(v);
}

static void test_anisotropic_gz_2d(void **state)
{
    struct nifti_1_header h;
    h1_init(&h, 4, 3, 2, DT_UINT8, 8);
    h.pixdim[1] = 1;
    h.pixdim[2] = 1;
    h.pixdim[3] = 3;
    uint8_t d[24];
    for (int i = 0; i < 24; i++)
        d[i] = (uint8_t)(i * 10);
    const char *p = path_in(state, "aniso.nii.gz");
    write1(p, &h, d, sizeof d);
    struct vt_volume *v = expect_read(p, NULL);
    assert_true(v->spacing_mm[0] == 1 && v->spacing_mm[1] == 1 && v->spacing_mm[2] == 3);
    double hi[3];
    vt_volume_box(v, hi);
    assert_true(hi[0] == 3 && hi[1] == 2 && hi[2] == 3);
    for (int i = 0; i < 24; i++)
        assert_true(v->data[i] == (float)(i * 10));
    assert_true(v->vmin == 0 && v->vmax == 230);
    vt_volume_destroy(v);
    /* A 2D image: dim[0] = 2, pixdim[3] unused (0) is accepted. */
    h1_init(&h, 4, 3, 7, DT_UINT8, 8);
    h.dim[0] = 2;
    h.pixdim[3] = 0;
    write1(p, &h, d, 12);
    v = expect_read(p, NULL);
    assert_int_equal(v->nz, 1);
    assert_true(v->spacing_mm[2] == 1.0);
    vt_volume_destroy(v);
}

/* ---------------------------------------------------------------- write */

static struct vt_volume *linear_volume(void)
{
    const double sp[3] = {1.5, 0.75, 3};
    struct vt_volume *v = NULL;
    assert_int_equal(vt_volume_create(&v, 5, 4, 3, sp), VT_OK);
    for (int k = 0; k < 3; k++)
        for (int j = 0; j < 4; j++)
            for (int i = 0; i < 5; i++)
                v->data[i + 5 * (j + 4 * k)] =
                    (float)(1 + 2 * (i * 1.5) - 3 * (j * 0.75) + 0.5 * (k * 3));
    vt_volume_update_range(v);
    return v;
}

static void read_header(const char *path, struct nifti_1_header *h)
{
    gzFile g = gzopen(path, "rb");
    assert_non_null(g);
    assert_int_equal(gzread(g, h, sizeof *h), (int)sizeof *h);
    gzclose(g);
}

static void test_write_roundtrip(void **state)
{
    struct vt_volume *v = linear_volume();
    /* Rotation about x by 90 degrees, times diag(spacing), plus offset. */
    const double a[3][4] = {{1.5, 0, 0, -10}, {0, 0, -3, 20}, {0, 0.75, 0, 5}};
    memcpy(v->affine, a, sizeof a);
    const char *names[2] = {"rt.nii", "rt.nii.gz"};
    for (int n = 0; n < 2; n++) {
        const char *p = path_in(state, names[n]);
        struct vt_error err = {0};
        assert_int_equal(vt_volume_write(v, p, &err), VT_OK);
        struct nifti_1_header h;
        read_header(p, &h);
        assert_int_equal(h.sizeof_hdr, 348);
        assert_int_equal(h.datatype, DT_FLOAT32);
        assert_int_equal(h.bitpix, 32);
        assert_int_equal(h.sform_code, 2);
        assert_int_equal(h.qform_code, 2);
        assert_true(h.pixdim[1] == 1.5f && h.pixdim[2] == 0.75f && h.pixdim[3] == 3.0f);
        assert_int_equal(h.dim[0], 3);
        assert_true(h.dim[1] == 5 && h.dim[2] == 4 && h.dim[3] == 3);
        struct vt_volume *r = expect_read(p, NULL);
        assert_int_equal(r->nx, 5);
        assert_int_equal(r->ny, 4);
        assert_int_equal(r->nz, 3);
        assert_memory_equal(r->data, v->data, 60 * sizeof(float));
        assert_true(r->vmin == v->vmin && r->vmax == v->vmax);
        assert_affine(r, a, 0);
        vt_volume_destroy(r);
        /* The qform alone must give the same transform. */
        FILE *fp = NULL;
        if (n == 0) {
            h.sform_code = 0;
            fp = fopen(p, "r+b");
            assert_non_null(fp);
            assert_int_equal(fwrite(&h, sizeof h, 1, fp), 1);
            fclose(fp);
            r = expect_read(p, NULL);
            assert_affine(r, a, 1e-5);
            vt_volume_destroy(r);
        }
    }
    /* A sheared affine has no quaternion: qform_code 0, sform still exact. */
    v->affine[0][1] = 0.5;
    const char *p = path_in(state, "shear.nii");
    assert_int_equal(vt_volume_write(v, p, NULL), VT_OK);
    struct nifti_1_header h;
    read_header(p, &h);
    assert_int_equal(h.qform_code, 0);
    struct vt_volume *r = expect_read(p, NULL);
    assert_true(r->affine[0][1] == 0.5);
    vt_volume_destroy(r);
    vt_volume_destroy(v);
}

static void test_write_errors(void **state)
{
    struct vt_volume *v = linear_volume();
    struct vt_error err = {0};
    assert_int_equal(vt_volume_write(v, path_in(state, "no/such/dir.nii"), &err), VT_EIO);
    assert_non_null(strstr(err.msg, "cannot create"));
    assert_int_equal(vt_volume_write(v, path_in(state, "x.img"), &err), VT_EINVAL);
    assert_non_null(strstr(err.msg, ".nii"));
    assert_int_equal(vt_volume_write(NULL, "x.nii", &err), VT_EINVAL);
    vt_volume_destroy(v);
}

/* ------------------------------------------------------------- sampling */

static double linear_field(const double p[3])
{
    return 1 + 2 * p[0] - 3 * p[1] + 0.5 * p[2];
}

static void test_sample_linear(void **state)
{
    (void)state;
    struct vt_volume *v = linear_volume();
    double hi[3];
    vt_volume_box(v, hi);
    assert_true(hi[0] == 6 && hi[1] == 2.25 && hi[2] == 6);
    /* Deterministic points across the box, including faces and corners. */
    uint64_t s = 12345;
    for (int n = 0; n < 500; n++) {
        double p[3];
        for (int d = 0; d < 3; d++) {
            s = s * 6364136223846793005ULL + 1442695040888963407ULL;
            p[d] = (double)(s >> 11) / 9007199254740992.0 * hi[d];
        }
        /* trilinear is exact for a linear field; float storage: ~1e-6 */
        assert_true(fabs(vt_volume_sample(v, p) - linear_field(p)) < 1e-5);
    }
    const double corner[3] = {6, 2.25, 6};
    assert_true(fabs(vt_volume_sample(v, corner) - linear_field(corner)) < 1e-5);
    /* Outside: clamped to the nearest box point. */
    const double out[3] = {-5, 10, 3.3}, cl[3] = {0, 2.25, 3.3};
    assert_true(fabs(vt_volume_sample(v, out) - linear_field(cl)) < 1e-5);
    /* Voxel centres give the stored values exactly. */
    const double c[3] = {3, 1.5, 3};
    assert_true(vt_volume_sample(v, c) == v->data[2 + 5 * (2 + 4 * 1)]);
    vt_volume_destroy(v);
}

static void test_create_and_misc(void **state)
{
    (void)state;
    struct vt_volume *v = NULL;
    const double sp[3] = {1, 2, 3}, bad[3] = {1, 0, 3};
    assert_int_equal(vt_volume_create(&v, 0, 2, 2, sp), VT_EINVAL);
    assert_int_equal(vt_volume_create(&v, 2, 2, 2, bad), VT_EINVAL);
    assert_null(v);
    assert_int_equal(vt_volume_create(&v, 3, 1, 1, sp), VT_OK);
    assert_true(v->affine[0][0] == 1 && v->affine[1][1] == 2 && v->affine[2][2] == 3);
    assert_true(v->affine[0][3] == 0 && v->datatype == 0 && v->nifti_version == 0);
    v->data[0] = 4;
    v->data[1] = -2;
    v->data[2] = 1;
    vt_volume_update_range(v);
    assert_true(v->vmin == -2 && v->vmax == 4);
    assert_true(fabsf(vt_volume_norm(v, 1) - 0.5f) < 1e-7f);
    /* Single-voxel axes: sampling varies only along x. */
    const double p[3] = {0.5, 7, -3};
    assert_true(fabsf(vt_volume_sample(v, p) - 1.0f) < 1e-6f);
    double s[3];
    v->affine[0][3] = 100;
    vt_volume_to_scanner(v, (const double[3]){2, 0, 0}, s);
    assert_true(s[0] == 102 && s[1] == 0 && s[2] == 0);
    vt_volume_destroy(v);
    vt_volume_destroy(NULL);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
#define T(f) cmocka_unit_test_setup_teardown(f, setup, teardown)
        T(test_truncated_nii),
        T(test_truncated_gz),
        T(test_corrupt_gzip_stream),
        T(test_bad_magic),
        T(test_sizeof_hdr),
        T(test_dim0),
        T(test_zero_dim),
        T(test_negative_dim),
        T(test_huge_dims),
        T(test_dims_overflow),
        T(test_unsupported_datatype),
        T(test_nan_inf_voxel),
        T(test_vox_offset),
        T(test_pixdim),
        T(test_4d),
        T(test_dim5),
        T(test_max_voxels),
        T(test_datatypes),
        T(test_scaling),
        T(test_transforms),
        T(test_nifti2),
        T(test_byteswapped),
        T(test_anisotropic_gz_2d),
        T(test_write_roundtrip),
        T(test_write_errors),
        T(test_sample_linear),
        T(test_create_and_misc),
#undef T
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
