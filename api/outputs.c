/* GET /v1/jobs/{id}/outputs/{name}: the files of a succeeded job.
 *
 * Served straight from the file descriptor (no copy in memory), with
 * Content-Length, a strong ETag from size and modification time (outputs
 * are written once, under a temporary name, then renamed), 304 on
 * If-None-Match, and one byte range (206 with Content-Range; 416 when it
 * lies outside the file).  Several ranges are answered with the whole file,
 * which RFC 9110 allows.
 *
 * Digests (RFC 9530): Repr-Digest is the SHA-256 of the whole
 * representation sent (the file, or its gzip form), Content-Digest that of
 * the bytes of this message, so it is sent with 200 only (a 206 carries a
 * part).  The file's digest comes from the job's manifest
 * (server/manifest.h), written when the job finished; a job finished by a
 * build without manifests gets no digest.
 *
 * Compression: the ASCII formats (.msh, .mesh, .sol, stats.json) are sent
 * gzip-compressed (Content-Encoding: gzip) to a client whose
 * Accept-Encoding takes gzip, with Vary: Accept-Encoding on both forms.
 * The compressed file is made once, on the first such request, and kept
 * in the job's directory (NAME.gz, with its digest in NAME.gz.sha256,
 * written first), so later requests are served from its descriptor like
 * the file itself, with ranges and an ETag of their own.  The VTU file is
 * binary and sent as it is.
 */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include "http.h"
#include "manifest.h"
#include "meta.h"
#include "parse.h"

struct output_kind {
    const char *name;
    const char *format; /* the entry of "outputs" that produces it, NULL: always */
    const char *content_type;
    bool ascii; /* text: worth compressing */
};

static const struct output_kind kinds[] = {
    {"mesh.vtu", "vtu", "application/octet-stream", false},
    {"mesh.msh", "msh", "text/plain; charset=us-ascii", true},
    {"mesh.mesh", "mesh", "text/plain; charset=us-ascii", true},
    {"mesh.sol", "mesh", "text/plain; charset=us-ascii", true},
    {"stats.json", NULL, "application/json", true},
};

const char *api_output_name(size_t i)
{
    return i < sizeof kinds / sizeof kinds[0] ? kinds[i].name : NULL;
}

/* Whether an Accept-Encoding value (RFC 9110, 12.5.3) takes gzip: listed as
 * gzip or x-gzip, or covered by "*", with a q-value above 0. */
static bool accepts_gzip(const char *h)
{
    int star = -1, gz = -1; /* -1: not listed, 0: refused, 1: accepted */
    for (const char *p = h; p && *p;) {
        while (*p == ' ' || *p == '\t' || *p == ',')
            p++;
        size_t n = strcspn(p, ",; \t");
        const char *e = p + strcspn(p, ",");
        bool ok = true;
        const char *q = memchr(p, ';', (size_t)(e - p));
        if (q) {
            q++;
            while (*q == ' ' || *q == '\t')
                q++;
            if ((q[0] == 'q' || q[0] == 'Q') && q[1] == '=')
                ok = strtod(q + 2, NULL) > 0;
        }
        if ((n == 4 && strncasecmp(p, "gzip", 4) == 0) ||
            (n == 6 && strncasecmp(p, "x-gzip", 6) == 0))
            gz = ok;
        else if (n == 1 && *p == '*')
            star = ok;
        p = e;
    }
    return gz == 1 || (gz < 0 && star == 1);
}

/* "sha-256=:BASE64:" of a 64-digit hex digest into out[64]; false if hex
 * is not one. */
static bool digest_field(const char *hex, char out[64])
{
    static const char b64[] =
        "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    unsigned char d[33];
    if (!hex || strlen(hex) != 64)
        return false;
    for (int i = 0; i < 32; i++) {
        unsigned v;
        if (sscanf(hex + 2 * i, "%2x", &v) != 1)
            return false;
        d[i] = (unsigned char)v;
    }
    d[32] = 0;
    char *o = out + sprintf(out, "sha-256=:");
    for (int i = 0; i < 33; i += 3) { /* 32 bytes: 10 groups of 3, then 2 */
        uint32_t v =
            (uint32_t)d[i] << 16 | (uint32_t)d[i + 1] << 8 | (i + 2 < 32 ? d[i + 2] : 0);
        *o++ = b64[v >> 18 & 63];
        *o++ = b64[v >> 12 & 63];
        *o++ = i + 1 < 32 ? b64[v >> 6 & 63] : '=';
        *o++ = i + 2 < 32 ? b64[v & 63] : '=';
    }
    sprintf(o, ":");
    return true;
}

#define ZCHUNK (1 << 16)

/* Deflates all of in into out as one gzip stream (zlib level 6, no name
 * and no time in the header), hashing the bytes written into sha. */
static enum srv_status deflate_fd(int in, int out, struct srv_sha256 *sha,
                                  struct srv_error *err)
{
    unsigned char *ib = malloc(ZCHUNK), *ob = malloc(ZCHUNK);
    z_stream z;
    memset(&z, 0, sizeof z);
    if (!ib || !ob ||
        deflateInit2(&z, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) != Z_OK) {
        free(ib);
        free(ob);
        return srv_error_set(err, SRV_ENOMEM, "out of memory for zlib");
    }
    enum srv_status st = SRV_OK;
    int flush = Z_NO_FLUSH;
    while (st == SRV_OK && flush != Z_FINISH) {
        ssize_t k = read(in, ib, ZCHUNK);
        if (k < 0 && errno == EINTR)
            continue;
        if (k < 0) {
            st = srv_error_set(err, SRV_EIO, "read: %s", strerror(errno));
            break;
        }
        flush = k == 0 ? Z_FINISH : Z_NO_FLUSH;
        z.next_in = ib;
        z.avail_in = (uInt)k;
        do {
            z.next_out = ob;
            z.avail_out = ZCHUNK;
            deflate(&z, flush);
            size_t have = ZCHUNK - z.avail_out;
            srv_sha256_update(sha, ob, have);
            st = srv_files_write_all(out, ob, have, err);
        } while (st == SRV_OK && z.avail_out == 0);
    }
    deflateEnd(&z);
    free(ib);
    free(ob);
    return st;
}

/* Compresses src into gz, and its digest into gz.sha256 first (so a gz
 * file always has its digest beside it); two requests racing make the
 * same bytes. */
static enum srv_status make_gzip(const struct srv_files *f, const char *src,
                                 const char *gz, struct srv_error *err)
{
    char tmp[1200], side[1300], hex[66];
    int out = -1, in = open(src, O_RDONLY | O_CLOEXEC);
    if (in < 0)
        return srv_error_set(err, SRV_EIO, "open %s: %s", src, strerror(errno));
    struct srv_sha256 sha;
    srv_sha256_init(&sha);
    enum srv_status st = srv_files_temp(f, ".gz", tmp, sizeof tmp, &out, err);
    if (st == SRV_OK) {
        st = deflate_fd(in, out, &sha, err);
        close(out);
    }
    close(in);
    if (st == SRV_OK) {
        uint8_t d[32];
        srv_sha256_final(&sha, d);
        srv_hex(d, sizeof d, hex);
        strcat(hex, "\n");
        snprintf(side, sizeof side, "%s.sha256", gz);
        st = srv_files_write(f, side, hex, 65, err);
    }
    if (st == SRV_OK)
        st = srv_files_commit(tmp, gz, err);
    if (st != SRV_OK && out >= 0)
        unlink(tmp);
    return st;
}

/* The digest of the gzip form, from its side file; false when unreadable. */
static bool gzip_digest(const char *gz, char hex[65])
{
    char side[1300];
    snprintf(side, sizeof side, "%s.sha256", gz);
    FILE *fp = fopen(side, "r");
    bool ok = fp && fscanf(fp, "%64s", hex) == 1 && strlen(hex) == 64;
    if (fp)
        fclose(fp);
    return ok;
}

/* Parses a single "bytes=a-b" / "bytes=a-" / "bytes=-n" range against size.
 * Returns 1 with [*lo, *hi] for a satisfiable range, 0 to serve the whole
 * file (absent, malformed or several ranges), -1 when unsatisfiable. */
static int parse_range(const char *h, int64_t size, int64_t *lo, int64_t *hi)
{
    if (!h || strncmp(h, "bytes=", 6) != 0 || strchr(h, ','))
        return 0;
    const char *p = h + 6;
    char *end;
    if (*p == '-') {
        long long n = strtoll(p + 1, &end, 10);
        if (end == p + 1 || *end)
            return 0;
        if (n <= 0 || size == 0)
            return -1;
        *lo = n >= size ? 0 : size - n;
        *hi = size - 1;
        return 1;
    }
    long long a = strtoll(p, &end, 10);
    if (end == p || *end != '-' || a < 0)
        return 0;
    const char *q = end + 1;
    long long b = size - 1;
    if (*q) {
        b = strtoll(q, &end, 10);
        if (*end || b < a)
            return 0;
    }
    if (a >= size)
        return -1;
    *lo = a;
    *hi = b >= size ? size - 1 : b;
    return 1;
}

/* The file that represents output k of the job: the output itself, or its
 * gzip form (made on the first request for it), and that file's SHA-256
 * in hex ("" when unknown).  false after a reply. */
static bool representation(struct api_req *r, const struct output_kind *k, bool gzip,
                           char *path, size_t cap, char hex[65], enum MHD_Result *rc)
{
    srv_files_job_output(r->deps->files, r->arg[0], k->name, path, cap);
    json_t *manifest = srv_manifest_read(r->deps->files, r->arg[0]);
    const char *mhex = json_string_value(
        json_object_get(srv_manifest_file(manifest, k->name), "sha256"));
    snprintf(hex, 65, "%s", mhex ? mhex : "");
    json_decref(manifest);
    if (!gzip)
        return true;
    char gz[1200];
    struct stat gs;
    struct srv_error err;
    if (snprintf(gz, sizeof gz, "%.1190s.gz", path) >= (int)sizeof gz)
        gz[0] = '\0';
    if (stat(gz, &gs) != 0) {
        enum srv_status st = make_gzip(r->deps->files, path, gz, &err);
        if (st != SRV_OK) {
            *rc = api_problem_srv(r, st, &err, "compressing the output");
            return false;
        }
    }
    if (!gzip_digest(gz, hex))
        hex[0] = '\0';
    snprintf(path, cap, "%s", gz);
    return true;
}

enum MHD_Result api_outputs_get(struct api_req *r)
{
    const struct output_kind *k = NULL;
    for (size_t i = 0; i < sizeof kinds / sizeof kinds[0]; i++)
        if (strcmp(kinds[i].name, r->arg[1]) == 0)
            k = &kinds[i];
    if (!k)
        return api_problem(
            r, 404, NULL,
            "no output of that name (mesh.vtu, mesh.msh, mesh.mesh, mesh.sol, "
            "stats.json)");
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "job: not found");
    struct srv_job_rec j;
    struct srv_error err;
    enum srv_status st =
        srv_jobstore_job_get(r->deps->store, r->tenant, r->arg[0], &j, &err);
    if (st != SRV_OK)
        return api_meta_missing(r, false, r->arg[0], st, &err, "job");
    enum srv_job_state state = j.state;
    bool requested = !k->format || (j.outputs && strstr(j.outputs, k->format));
    srv_job_rec_cleanup(&j);
    if (state != SRV_JOB_SUCCEEDED)
        return api_problem(r, 409, NULL,
                           "the job is %s; outputs exist once it has succeeded",
                           srv_job_state_name(state));
    if (!requested)
        return api_problem(
            r, 404, NULL, "%s was not among the outputs requested for this job", k->name);
    char path[1200], hex[65] = "";
    bool gzip = k->ascii && accepts_gzip(api_header(r, "Accept-Encoding"));
    enum MHD_Result rc;
    if (!representation(r, k, gzip, path, sizeof path, hex, &rc))
        return rc;
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    struct stat sb;
    if (fd < 0 || fstat(fd, &sb) != 0) {
        if (fd >= 0)
            close(fd);
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "output_missing", "%s", path);
        return api_problem(r, 500, NULL, "the output file is missing; request id %s",
                           r->id);
    }
    int64_t size = (int64_t)sb.st_size;
    char etag[64];
    snprintf(etag, sizeof etag, "\"%llx-%llx%s\"", (unsigned long long)size,
             (unsigned long long)sb.st_mtim.tv_sec * 1000000000ull +
                 (unsigned long long)sb.st_mtim.tv_nsec,
             gzip ? "-gz" : "");
    struct MHD_Response *resp;
    if (api_etag_match(api_header(r, "If-None-Match"), etag)) {
        close(fd);
        resp = MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
        if (!resp)
            return MHD_NO;
        MHD_add_response_header(resp, "ETag", etag);
        if (k->ascii)
            MHD_add_response_header(resp, "Vary", "Accept-Encoding");
        return api_reply(r, 304, resp);
    }
    int64_t lo = 0, hi = size - 1;
    const char *range = api_header(r, "Range");
    const char *if_range = api_header(r, "If-Range");
    int pr = (if_range && strcmp(if_range, etag) != 0)
                 ? 0
                 : parse_range(range, size, &lo, &hi);
    if (pr < 0) {
        close(fd);
        char cr[64], detail[96];
        snprintf(cr, sizeof cr, "bytes */%lld", (long long)size);
        snprintf(detail, sizeof detail, "the range lies outside the file (%lld bytes)",
                 (long long)size);
        resp = api_problem_build(r, 416, NULL,
                                 json_pack("{sI}", "size", (json_int_t)size), detail);
        if (!resp)
            return MHD_NO;
        MHD_add_response_header(resp, "Content-Range", cr);
        return api_reply(r, 416, resp);
    }
    resp = MHD_create_response_from_fd_at_offset64((uint64_t)(hi - lo + 1), fd,
                                                   (uint64_t)lo);
    if (!resp) {
        close(fd);
        return MHD_NO;
    }
    MHD_add_response_header(resp, "Content-Type", k->content_type);
    MHD_add_response_header(resp, "ETag", etag);
    MHD_add_response_header(resp, "Accept-Ranges", "bytes");
    if (k->ascii)
        MHD_add_response_header(resp, "Vary", "Accept-Encoding");
    if (gzip)
        MHD_add_response_header(resp, "Content-Encoding", "gzip");
    char digest[64];
    if (digest_field(hex, digest)) {
        MHD_add_response_header(resp, "Repr-Digest", digest);
        if (pr != 1)
            MHD_add_response_header(resp, "Content-Digest", digest);
    }
    char disp[64];
    snprintf(disp, sizeof disp, "attachment; filename=\"%s\"", k->name);
    MHD_add_response_header(resp, "Content-Disposition", disp);
    if (pr == 1) {
        char cr[96];
        snprintf(cr, sizeof cr, "bytes %lld-%lld/%lld", (long long)lo, (long long)hi,
                 (long long)size);
        MHD_add_response_header(resp, "Content-Range", cr);
        return api_reply(r, 206, resp);
    }
    return api_reply(r, 200, resp);
}

int api_parse_range(const char *h, int64_t size, int64_t *lo, int64_t *hi)
{
    return parse_range(h, size, lo, hi);
}
