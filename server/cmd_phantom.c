/* `voxtet phantom`: writes the test volumes of core/phantom.h as NIfTI.
 *
 *   voxtet phantom sphere -o OUT [--n N] [--edge MM] [--radius MM]
 *   voxtet phantom trunk  -o OUT [--dims NX,NY,NZ] [--spacing DX,DY,DZ]
 *                         [--noise SIGMA] [--seed S] [--supersample K]
 *                         [--labels LABELS]
 *
 * Every number goes through strtol/strtod with the whole string consumed,
 * range and finiteness checked, so "--n 1e2", "--edge 3mm" or "--seed -1"
 * are usage errors (exit 2) naming the option, not silently truncated
 * values.  Parameter rules themselves (n >= 2, positive spacing ...) are the
 * core's validators, whose messages are passed through, also with exit 2.
 * Failures to allocate or write give exit 1.  Options take their value as
 * the next argument or after '='.
 */
#include <errno.h>
#include <inttypes.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "phantom.h"
#include "volume.h"

#define PROG "voxtet phantom"

static void usage(FILE *f)
{
    fprintf(
        f, "usage: voxtet phantom sphere -o OUT.nii[.gz] [--n N] [--edge MM] "
           "[--radius MM]\n"
           "       voxtet phantom trunk -o OUT.nii[.gz] [--dims NX,NY,NZ] "
           "[--spacing DX,DY,DZ]\n"
           "                     [--noise SIGMA] [--seed S] [--supersample K] "
           "[--labels LABELS.nii[.gz]]\n"
           "\n"
           "sphere: n^3 voxels, spacing edge/(n-1), intensity 1 within radius of the\n"
           "        cube centre (defaults: --n 100 --edge 3 --radius 1).\n"
           "trunk:  MR-like trunk section (skin, fat, muscle, organ, two breasts) with\n"
           "        partial volume at the boundaries (defaults: --dims 352,352,70\n"
           "        --spacing 1,1,3 --noise 0 --seed 1 --supersample 4).  --labels also\n"
           "        writes the ground-truth labels: 0 background, 1 skin, 2 fat,\n"
           "        3 muscle, 4 organ, 5 left breast, 6 right breast.\n"
           "Output is NIfTI-1 float32, gzipped when the name ends in .gz.\n");
}

static int usage_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

static int usage_error(const char *fmt, ...)
{
    va_list ap;
    fprintf(stderr, PROG ": ");
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fprintf(stderr, "\n(voxtet phantom --help for usage)\n");
    return 2;
}

static bool parse_long(const char *s, long lo, long hi, long *out)
{
    char *end;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (end == s || *end != '\0' || errno == ERANGE || v < lo || v > hi)
        return false;
    *out = v;
    return true;
}

static bool parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end != '\0' || errno == ERANGE || !isfinite(v))
        return false;
    *out = v;
    return true;
}

static bool parse_u64(const char *s, uint64_t *out)
{
    if (*s < '0' || *s > '9') /* strtoull would accept "-1" and wrap */
        return false;
    char *end;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (*end != '\0' || errno == ERANGE)
        return false;
    *out = (uint64_t)v;
    return true;
}

/* Splits "a,b,c" into three numbers, integers when ints is set. */
static bool parse_triple(const char *s, bool ints, double out[3])
{
    char buf[256];
    if (strlen(s) >= sizeof buf)
        return false;
    strcpy(buf, s);
    char *p = buf;
    for (int d = 0; d < 3; d++) {
        char *comma = strchr(p, ',');
        if ((d < 2) != (comma != NULL))
            return false;
        if (comma)
            *comma = '\0';
        long l;
        if (ints ? !parse_long(p, 1, INT_MAX, &l) : !parse_double(p, &out[d]))
            return false;
        if (ints)
            out[d] = (double)l;
        p = comma ? comma + 1 : p;
    }
    return true;
}

static bool nifti_name(const char *s)
{
    size_t n = strlen(s);
    return (n > 4 && strcmp(s + n - 4, ".nii") == 0) ||
           (n > 7 && strcmp(s + n - 7, ".nii.gz") == 0);
}

/* The options of both kinds; each kind refuses the other's. */
struct opts {
    const char *out, *labels;
    const char *n, *edge, *radius;                  /* sphere */
    const char *dims, *spacing, *noise, *seed, *ss; /* trunk */
};

struct optdef {
    const char *name;
    size_t off;
    bool trunk; /* belongs to the trunk kind (else sphere, or both if out) */
    bool both;
};

static const struct optdef optdefs[] = {
    {"-o", offsetof(struct opts, out), false, true},
    {"--out", offsetof(struct opts, out), false, true},
    {"--n", offsetof(struct opts, n), false, false},
    {"--edge", offsetof(struct opts, edge), false, false},
    {"--radius", offsetof(struct opts, radius), false, false},
    {"--dims", offsetof(struct opts, dims), true, false},
    {"--spacing", offsetof(struct opts, spacing), true, false},
    {"--noise", offsetof(struct opts, noise), true, false},
    {"--seed", offsetof(struct opts, seed), true, false},
    {"--supersample", offsetof(struct opts, ss), true, false},
    {"--labels", offsetof(struct opts, labels), true, false},
};

/* Returns 0, or the exit code of a usage error; -1 for --help. */
static int parse_opts(int argc, char **argv, bool trunk, struct opts *o)
{
    memset(o, 0, sizeof *o);
    for (int a = 2; a < argc; a++) {
        const char *arg = argv[a];
        if (strcmp(arg, "--help") == 0 || strcmp(arg, "-h") == 0)
            return -1;
        const char *eq = strchr(arg, '=');
        size_t len = eq ? (size_t)(eq - arg) : strlen(arg);
        const struct optdef *def = NULL;
        for (size_t i = 0; i < sizeof optdefs / sizeof optdefs[0]; i++)
            if (strlen(optdefs[i].name) == len && strncmp(arg, optdefs[i].name, len) == 0)
                def = &optdefs[i];
        if (!def || (!def->both && def->trunk != trunk))
            return usage_error("unknown option '%s' for %s", arg, argv[1]);
        const char *val = eq ? eq + 1 : NULL;
        if (!val) {
            if (a + 1 >= argc)
                return usage_error("option %s needs a value", def->name);
            val = argv[++a];
        }
        *(const char **)((char *)o + def->off) = val;
    }
    if (!o->out)
        return usage_error("missing -o OUT.nii[.gz]");
    if (!nifti_name(o->out))
        return usage_error("-o %s: the name must end in .nii or .nii.gz", o->out);
    if (o->labels && !nifti_name(o->labels))
        return usage_error("--labels %s: the name must end in .nii or .nii.gz",
                           o->labels);
    return 0;
}

static int write_volume(const struct vt_volume *v, const char *path)
{
    struct vt_error err = {0};
    if (vt_volume_write(v, path, &err) != VT_OK) {
        fprintf(stderr, PROG ": cannot write %s: %s\n", path, err.msg);
        return 1;
    }
    return 0;
}

static int run_sphere(const struct opts *o)
{
    struct vt_phantom_sphere_params p;
    vt_phantom_sphere_defaults(&p);
    long n;
    if (o->n && !parse_long(o->n, 2, 4096, &n))
        return usage_error("--n %s: expected an integer in 2..4096", o->n);
    if (o->n)
        p.n = (int)n;
    if (o->edge && !parse_double(o->edge, &p.edge_mm))
        return usage_error("--edge %s: expected a finite number (mm)", o->edge);
    if (o->radius && !parse_double(o->radius, &p.radius_mm))
        return usage_error("--radius %s: expected a finite number (mm)", o->radius);
    struct vt_volume *v = NULL;
    struct vt_error err = {0};
    enum vt_status st = vt_phantom_sphere(&v, &p, &err);
    if (st == VT_EPARAM)
        return usage_error("%s", err.msg);
    if (st != VT_OK) {
        fprintf(stderr, PROG ": %s\n", err.msg);
        return 1;
    }
    size_t total = (size_t)p.n * p.n * p.n, inside = 0;
    for (size_t i = 0; i < total; i++)
        inside += v->data[i] == 1.0f;
    int rc = write_volume(v, o->out);
    if (rc == 0)
        printf("wrote %s: sphere %d^3 voxels, spacing %.9g mm, radius %g mm, %zu voxels "
               "inside\n",
               o->out, p.n, v->spacing_mm[0], p.radius_mm, inside);
    vt_volume_destroy(v);
    return rc;
}

static int trunk_params(const struct opts *o, struct vt_phantom_trunk_params *p)
{
    double dims[3] = {352, 352, 70}, sp[3] = {1, 1, 3};
    if (o->dims && !parse_triple(o->dims, true, dims))
        return usage_error("--dims %s: expected three positive integers NX,NY,NZ",
                           o->dims);
    if (o->spacing && !parse_triple(o->spacing, false, sp))
        return usage_error("--spacing %s: expected three numbers DX,DY,DZ (mm)",
                           o->spacing);
    if (dims[0] < 2 || dims[1] < 2)
        return usage_error("--dims %s: NX and NY must be >= 2 (NZ may be 1)", o->dims);
    vt_phantom_trunk_defaults(p, (int)dims[0], (int)dims[1], (int)dims[2], sp);
    if (o->noise && !parse_double(o->noise, &p->noise_sigma))
        return usage_error("--noise %s: expected a finite number", o->noise);
    if (o->seed && !parse_u64(o->seed, &p->seed))
        return usage_error("--seed %s: expected an integer in 0..2^64-1", o->seed);
    long ss;
    if (o->ss && !parse_long(o->ss, 1, 8, &ss))
        return usage_error("--supersample %s: expected an integer in 1..8", o->ss);
    if (o->ss)
        p->supersample = (int)ss;
    struct vt_error err = {0};
    if (vt_phantom_trunk_validate(p, &err) != VT_OK)
        return usage_error("%s", err.msg);
    return 0;
}

static int run_trunk(const struct opts *o)
{
    struct vt_phantom_trunk_params p;
    int rc = trunk_params(o, &p);
    if (rc != 0)
        return rc;
    struct vt_volume *img = NULL, *lab = NULL;
    struct vt_error err = {0};
    if (vt_phantom_trunk(&img, o->labels ? &lab : NULL, &p, &err) != VT_OK) {
        fprintf(stderr, PROG ": %s\n", err.msg);
        return 1;
    }
    rc = write_volume(img, o->out);
    if (rc == 0 && lab)
        rc = write_volume(lab, o->labels);
    if (rc == 0) {
        printf("wrote %s: trunk %d x %d x %d voxels, spacing %g x %g x %g mm, noise %g, "
               "seed %" PRIu64 "\n",
               o->out, p.nx, p.ny, p.nz, p.spacing_mm[0], p.spacing_mm[1],
               p.spacing_mm[2], p.noise_sigma, p.seed);
        if (lab)
            printf("wrote %s: labels 0 background, 1 skin, 2 fat, 3 muscle, 4 organ, "
                   "5 left breast, 6 right breast\n",
                   o->labels);
    }
    vt_volume_destroy(img);
    vt_volume_destroy(lab);
    return rc;
}

int srv_cmd_phantom(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return 2;
    }
    if (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0) {
        usage(stdout);
        return 0;
    }
    bool trunk = strcmp(argv[1], "trunk") == 0;
    if (!trunk && strcmp(argv[1], "sphere") != 0)
        return usage_error("unknown phantom '%s': expected sphere or trunk", argv[1]);
    struct opts o;
    int rc = parse_opts(argc, argv, trunk, &o);
    if (rc == -1) {
        usage(stdout);
        return 0;
    }
    if (rc != 0)
        return rc;
    return trunk ? run_trunk(&o) : run_sphere(&o);
}
