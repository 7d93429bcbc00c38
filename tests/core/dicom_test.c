/* Tests of the DICOM series reader (core/dicom.h) on files whose bytes are
 * written here: small Explicit VR Little Endian datasets with only the
 * attributes the reader takes, so each geometry case has an analytic
 * answer.  The affine is checked entry by entry against the LPS -> RAS map
 * of dicom.h (axial and sagittal, files in reverse order), the voxels
 * against the stored values times slope plus intercept, and every refusal
 * by its status and the words of its message.  (tests/cli/dicom.sh and
 * tests/api/dicom.sh test the reader on pydicom-written series, compressed
 * syntaxes and real-world files.)  Files live in a mkdtemp directory per
 * test. */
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

#include "dicom.h"

struct fix {
    char dir[64];
};

static int setup(void **state)
{
    struct fix *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    snprintf(f->dir, sizeof f->dir, "/tmp/vt_dicom_test.XXXXXX");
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
    struct dirent *e;
    char p[512];
    while (d && (e = readdir(d)) != NULL) {
        if (e->d_name[0] == '.')
            continue;
        snprintf(p, sizeof p, "%s/%s", f->dir, e->d_name);
        unlink(p);
    }
    if (d)
        closedir(d);
    rmdir(f->dir);
    free(f);
    return 0;
}

/* ---- a minimal Explicit VR Little Endian writer ---- */

struct buf {
    unsigned char b[8192];
    size_t n;
};

static void put(struct buf *o, const void *p, size_t n)
{
    assert_true(o->n + n <= sizeof o->b);
    memcpy(o->b + o->n, p, n);
    o->n += n;
}

static void put16(struct buf *o, unsigned v)
{
    unsigned char c[2] = {(unsigned char)v, (unsigned char)(v >> 8)};
    put(o, c, 2);
}

static void put32(struct buf *o, unsigned long v)
{
    unsigned char c[4] = {(unsigned char)v, (unsigned char)(v >> 8),
                          (unsigned char)(v >> 16), (unsigned char)(v >> 24)};
    put(o, c, 4);
}

/* A string element, padded to even length (UI with NUL, others space). */
static void el_str(struct buf *o, unsigned g, unsigned e, const char *vr, const char *s)
{
    size_t n = strlen(s), m = n + (n & 1);
    put16(o, g);
    put16(o, e);
    put(o, vr, 2);
    put16(o, (unsigned)m);
    put(o, s, n);
    if (m > n)
        put(o, strcmp(vr, "UI") == 0 ? "\0" : " ", 1);
}

static void el_us(struct buf *o, unsigned g, unsigned e, unsigned v)
{
    put16(o, g);
    put16(o, e);
    put(o, "US", 2);
    put16(o, 2);
    put16(o, v);
}

struct slice_spec {
    const char *uid;
    int inst;
    double ipp[3];
    double iop[6];
    int rows, cols;
    double ps[2]; /* row spacing, column spacing */
    double slope, inter;
    const int16_t *pix; /* rows*cols stored values, row-major */
};

static void write_slice(const char *dir, const char *name, const struct slice_spec *s)
{
    struct buf o = {.n = 0};
    char v[256];
    el_str(&o, 0x0008, 0x0060, "CS", "MR");
    el_str(&o, 0x0020, 0x000E, "UI", s->uid);
    snprintf(v, sizeof v, "%d", s->inst);
    el_str(&o, 0x0020, 0x0013, "IS", v);
    snprintf(v, sizeof v, "%.10g\\%.10g\\%.10g", s->ipp[0], s->ipp[1], s->ipp[2]);
    el_str(&o, 0x0020, 0x0032, "DS", v);
    snprintf(v, sizeof v, "%.8g\\%.8g\\%.8g\\%.8g\\%.8g\\%.8g", s->iop[0], s->iop[1],
             s->iop[2], s->iop[3], s->iop[4], s->iop[5]);
    el_str(&o, 0x0020, 0x0037, "DS", v);
    el_us(&o, 0x0028, 0x0002, 1);
    el_str(&o, 0x0028, 0x0004, "CS", "MONOCHROME2");
    el_us(&o, 0x0028, 0x0010, (unsigned)s->rows);
    el_us(&o, 0x0028, 0x0011, (unsigned)s->cols);
    snprintf(v, sizeof v, "%.10g\\%.10g", s->ps[0], s->ps[1]);
    el_str(&o, 0x0028, 0x0030, "DS", v);
    el_us(&o, 0x0028, 0x0100, 16);
    el_us(&o, 0x0028, 0x0101, 16);
    el_us(&o, 0x0028, 0x0102, 15);
    el_us(&o, 0x0028, 0x0103, 1);
    snprintf(v, sizeof v, "%.10g", s->inter);
    el_str(&o, 0x0028, 0x1052, "DS", v);
    snprintf(v, sizeof v, "%.10g", s->slope);
    el_str(&o, 0x0028, 0x1053, "DS", v);
    put16(&o, 0x7FE0);
    put16(&o, 0x0010);
    put(&o, "OW\0\0", 4);
    put32(&o, (unsigned long)(2 * s->rows * s->cols));
    for (int i = 0; i < s->rows * s->cols; i++)
        put16(&o, (unsigned)(uint16_t)s->pix[i]);
    char path[256];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    assert_int_equal(fwrite(o.b, 1, o.n, f), o.n);
    assert_int_equal(fclose(f), 0);
}

/* nz slices of 2 rows x 3 columns along n = X x Y from origin, step s;
 * stored value of (row j, col i, slice k) = 100k + 10j + i - 50.  Files
 * are named so that the directory order is the reverse of k. */
static void write_series(const char *dir, const char *uid, int nz, const double iop[6],
                         const double origin[3], double step, int skip_k, int dup_k)
{
    const double *X = iop, *Y = iop + 3;
    double n[3] = {X[1] * Y[2] - X[2] * Y[1], X[2] * Y[0] - X[0] * Y[2],
                   X[0] * Y[1] - X[1] * Y[0]};
    for (int k = 0; k < nz; k++) {
        if (k == skip_k)
            continue;
        int16_t pix[6];
        for (int j = 0; j < 2; j++)
            for (int i = 0; i < 3; i++)
                pix[j * 3 + i] = (int16_t)(100 * k + 10 * j + i - 50);
        struct slice_spec s = {.uid = uid,
                               .inst = k + 1,
                               .rows = 2,
                               .cols = 3,
                               .ps = {0.75, 0.5},
                               .slope = 0.5,
                               .inter = -3,
                               .pix = pix};
        memcpy(s.iop, iop, sizeof s.iop);
        for (int c = 0; c < 3; c++)
            s.ipp[c] = origin[c] + k * step * n[c];
        char name[64];
        snprintf(name, sizeof name, "%s-%02d.dcm", uid, 99 - k);
        write_slice(dir, name, &s);
        if (k == dup_k) {
            snprintf(name, sizeof name, "%s-%02d-copy.dcm", uid, 99 - k);
            s.inst = 100;
            write_slice(dir, name, &s);
        }
    }
}

static const double AXIAL[6] = {1, 0, 0, 0, 1, 0};
static const double SAGITTAL[6] = {0, 1, 0, 0, 0, -1};
static const double ORIGIN[3] = {-10.5, 20.25, 30};

static void expect_grid(const struct vt_volume *v, const double iop[6], double step)
{
    assert_int_equal(v->nx, 3);
    assert_int_equal(v->ny, 2);
    assert_int_equal(v->nz, 4);
    assert_true(fabs(v->spacing_mm[0] - 0.5) < 1e-6);
    assert_true(fabs(v->spacing_mm[1] - 0.75) < 1e-6);
    assert_true(fabs(v->spacing_mm[2] - step) < 1e-6);
    const double *X = iop, *Y = iop + 3;
    double n[3] = {X[1] * Y[2] - X[2] * Y[1], X[2] * Y[0] - X[0] * Y[2],
                   X[0] * Y[1] - X[1] * Y[0]};
    for (int r = 0; r < 3; r++) {
        double sign = r < 2 ? -1 : 1; /* LPS -> RAS */
        assert_true(fabs(v->affine[r][0] - sign * X[r] * 0.5) < 1e-6);
        assert_true(fabs(v->affine[r][1] - sign * Y[r] * 0.75) < 1e-6);
        assert_true(fabs(v->affine[r][2] - sign * n[r] * step) < 1e-6);
        assert_true(fabs(v->affine[r][3] - sign * ORIGIN[r]) < 1e-5);
    }
    for (int k = 0; k < 4; k++)
        for (int j = 0; j < 2; j++)
            for (int i = 0; i < 3; i++) {
                float want = (float)((100 * k + 10 * j + i - 50) * 0.5 - 3);
                assert_true(v->data[i + 3 * (j + 2 * k)] == want);
            }
    assert_true(v->vmin == (float)(-50 * 0.5 - 3));
    assert_true(v->vmax == (float)((300 + 12 - 50) * 0.5 - 3));
}

static void test_axial(void **state)
{
    struct fix *f = *state;
    write_series(f->dir, "1.2.3.1", 4, AXIAL, ORIGIN, 1.25, -1, -1);
    struct vt_volume *v = NULL;
    struct vt_dicom_info info;
    struct vt_error err;
    assert_int_equal(vt_dicom_read(&v, f->dir, NULL, &info, &err), VT_OK);
    expect_grid(v, AXIAL, 1.25);
    assert_string_equal(info.series.uid, "1.2.3.1");
    assert_string_equal(info.series.modality, "MR");
    assert_int_equal(info.series.nslices, 4);
    assert_int_equal(info.nlist, 1);
    assert_int_equal(info.nfiles, 4);
    assert_int_equal(info.nskipped, 0);
    vt_dicom_info_cleanup(&info);
    vt_volume_destroy(v);
}

static void test_sagittal_with_other_files(void **state)
{
    struct fix *f = *state;
    write_series(f->dir, "1.2.3.2", 4, SAGITTAL, ORIGIN, 2, -1, -1);
    char p[256];
    snprintf(p, sizeof p, "%s/README", f->dir);
    FILE *t = fopen(p, "w");
    assert_non_null(t);
    fputs("not a DICOM file\n", t);
    fclose(t);
    struct vt_volume *v = NULL;
    struct vt_dicom_info info;
    struct vt_error err;
    assert_int_equal(vt_dicom_read(&v, f->dir, NULL, &info, &err), VT_OK);
    expect_grid(v, SAGITTAL, 2);
    assert_int_equal(info.nfiles, 5);
    assert_int_equal(info.nskipped, 1);
    vt_dicom_info_cleanup(&info);
    vt_volume_destroy(v);
}

static void expect_refusal(const char *dir, const struct vt_dicom_opts *o,
                           enum vt_status st, const char *words)
{
    struct vt_volume *v = NULL;
    struct vt_dicom_info info;
    struct vt_error err;
    vt_error_clear(&err);
    assert_int_equal(vt_dicom_read(&v, dir, o, &info, &err), st);
    assert_null(v);
    assert_int_equal(err.code, st);
    if (!strstr(err.msg, words))
        fail_msg("message '%s' lacks '%s'", err.msg, words);
    vt_dicom_info_cleanup(&info);
}

static void test_gap_and_duplicate(void **state)
{
    struct fix *f = *state;
    write_series(f->dir, "1.2.3.3", 5, AXIAL, ORIGIN, 1, 2, -1);
    expect_refusal(f->dir, NULL, VT_EFORMAT,
                   "uneven slice spacing: slices 1 (InstanceNumber 2) and 2 "
                   "(InstanceNumber 4) are 2.0000 mm apart where the median step is "
                   "1.0000 mm");
    struct vt_dicom_opts o = {.series_uid = "1.2.3.4"};
    write_series(f->dir, "1.2.3.4", 4, AXIAL, ORIGIN, 1, -1, 1);
    expect_refusal(f->dir, &o, VT_EFORMAT, "duplicate slices: ");
    expect_refusal(f->dir, &o, VT_EFORMAT, "InstanceNumber 100");
}

static void test_several_series(void **state)
{
    struct fix *f = *state;
    write_series(f->dir, "1.2.3.5", 4, AXIAL, ORIGIN, 1.25, -1, -1);
    write_series(f->dir, "1.2.3.6", 4, SAGITTAL, ORIGIN, 2, -1, -1);
    struct vt_volume *v = NULL;
    struct vt_dicom_info info;
    struct vt_error err;
    assert_int_equal(vt_dicom_read(&v, f->dir, NULL, &info, &err), VT_EAMBIGUOUS);
    assert_null(v);
    assert_non_null(strstr(err.msg, "2 series found"));
    assert_int_equal(info.nlist, 2);
    assert_string_equal(info.list[0].uid, "1.2.3.5");
    assert_string_equal(info.list[1].uid, "1.2.3.6");
    assert_int_equal(info.list[1].nslices, 4);
    assert_int_equal(info.list[1].dims[0], 3);
    assert_int_equal(info.list[1].dims[1], 2);
    vt_dicom_info_cleanup(&info);
    struct vt_dicom_opts o = {.series_uid = "1.2.3.6"};
    assert_int_equal(vt_dicom_read(&v, f->dir, &o, &info, &err), VT_OK);
    expect_grid(v, SAGITTAL, 2);
    vt_dicom_info_cleanup(&info);
    vt_volume_destroy(v);
    o.series_uid = "9.9";
    expect_refusal(f->dir, &o, VT_EPARAM, "no series with SeriesInstanceUID 9.9");
    o.series_uid = "1.2.3.5";
    o.max_voxels = 23;
    expect_refusal(f->dir, &o, VT_ETOOLARGE, "the series has 24 voxels; the limit is 23");
}

static void test_empty_and_missing(void **state)
{
    struct fix *f = *state;
    expect_refusal(f->dir, NULL, VT_EFORMAT, "no DICOM image among the 0 files");
    char p[128];
    snprintf(p, sizeof p, "%s/none", f->dir);
    expect_refusal(p, NULL, VT_EIO, "not a readable directory");
    write_series(f->dir, "1.2.3.7", 1, AXIAL, ORIGIN, 1, -1, -1);
    expect_refusal(f->dir, NULL, VT_EFORMAT, "the series has 1 slice");
}

static void test_attributes(void **state)
{
    (void)state;
    const char *const *a = vt_dicom_attributes();
    int n = 0, pixel = 0;
    for (; a[n]; n++) {
        assert_null(strstr(a[n], "PatientName"));
        assert_null(strstr(a[n], "PatientID"));
        assert_null(strstr(a[n], "BirthDate"));
        assert_null(strstr(a[n], "Date"));
        assert_null(strstr(a[n], "Institution"));
        assert_null(strstr(a[n], "Accession"));
        pixel += strstr(a[n], "(7FE0,0010) PixelData") != NULL;
    }
    assert_true(n >= 20);
    assert_int_equal(pixel, 1);
    vt_dicom_info_cleanup(NULL);
}

#define T(f) cmocka_unit_test_setup_teardown(f, setup, teardown)

int main(void)
{
    const struct CMUnitTest tests[] = {
        T(test_axial),
        T(test_sagittal_with_other_files),
        T(test_gap_and_duplicate),
        T(test_several_series),
        T(test_empty_and_missing),
        cmocka_unit_test(test_attributes),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
