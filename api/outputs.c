/* GET /v1/jobs/{id}/outputs/{name}: the files of a succeeded job.
 *
 * Served straight from the file descriptor (no copy in memory), with
 * Content-Length, a strong ETag from size and modification time (outputs
 * are written once, under a temporary name, then renamed), 304 on
 * If-None-Match, and one byte range (206 with Content-Range; 416 when it
 * lies outside the file).  Several ranges are answered with the whole file,
 * which RFC 9110 allows.
 */
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "http.h"
#include "parse.h"

struct output_kind {
    const char *name;
    const char *format; /* the entry of "outputs" that produces it, NULL: always */
    const char *content_type;
};

static const struct output_kind kinds[] = {
    {"mesh.vtu", "vtu", "application/octet-stream"},
    {"mesh.msh", "msh", "text/plain; charset=us-ascii"},
    {"mesh.mesh", "mesh", "text/plain; charset=us-ascii"},
    {"mesh.sol", "mesh", "text/plain; charset=us-ascii"},
    {"stats.json", NULL, "application/json"},
};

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
        return api_problem_srv(r, st, &err, "job");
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
    char path[1200];
    srv_files_job_output(r->deps->files, r->arg[0], k->name, path, sizeof path);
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
    snprintf(etag, sizeof etag, "\"%llx-%llx\"", (unsigned long long)size,
             (unsigned long long)sb.st_mtim.tv_sec * 1000000000ull +
                 (unsigned long long)sb.st_mtim.tv_nsec);
    struct MHD_Response *resp;
    if (api_etag_match(api_header(r, "If-None-Match"), etag)) {
        close(fd);
        resp = MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
        if (!resp)
            return MHD_NO;
        MHD_add_response_header(resp, "ETag", etag);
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
