/* libFuzzer target: raw request bytes through the real connection handling
 * of voxtetd: libmicrohttpd's parser, the connection guard, the router's
 * framing checks, authentication and every handler, on a live server
 * (api_server_start on 127.0.0.1, an ephemeral port, a SQLite store in a
 * temporary directory, no workers, a 1 MiB upload limit) started once per
 * process.
 *
 * Each input is sent on a new connection, then the writing side is shut
 * down (the server sees the end of the request stream) and the reply is
 * read to the close.  Input bytes "@TOKEN@" are replaced by the bearer
 * token of the store's one tenant, so the fuzzer reaches the
 * authenticated routes.  Properties checked:
 *  - the server answers or closes the connection within 5 s (no hang on
 *    any bytes; an unfinished head is cut at the 1 s head deadline);
 *  - whatever comes back starts with "HTTP/1.1 " and a 3-digit status;
 *  - an error answered by the daemon (it carries X-Request-Id) of status
 *    400 or more is application/problem+json;
 *  - afterwards /healthz still answers 200 on a fresh connection.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include "api.h"
#include "fuzz_util.h"
#include "token.h"

#define CONN_TOKEN "vtk_f00df00df00df00df00df00df00df00df00df00df00df00df00df00df00df00d"

static struct conn_fuzz_server {
    struct srv_config cfg;
    struct srv_log *log;
    FILE *log_sink;
    struct srv_files *files;
    struct srv_jobstore *store;
    struct srv_metrics *metrics;
    struct api_deps deps;
    struct api_server *http;
    unsigned int port;
    char dir[32];
} conn_srv;

static void conn_fuzz_setup(void)
{
    if (conn_srv.http)
        return;
    struct conn_fuzz_server *f = &conn_srv;
    struct srv_error err;
    srv_error_clear(&err);
    char *dir = f->dir;
    strcpy(dir, "/tmp/vt-connfuzz-XXXXXX");
    FUZZ_CHECK(mkdtemp(dir) != NULL);
    srv_config_default(&f->cfg);
    snprintf(f->cfg.data_dir, sizeof f->cfg.data_dir, "%s", dir);
    strcpy(f->cfg.listen, "127.0.0.1:0");
    strcpy(f->cfg.listen_host, "127.0.0.1");
    f->cfg.listen_port = 0;
    f->cfg.max_upload_mb = 1;
    f->cfg.http_threads = 2;
    f->cfg.head_timeout_s = 1;
    f->cfg.max_connections_per_client = 64;
    f->log_sink = fopen("/dev/null", "w");
    FUZZ_CHECK(f->log_sink != NULL);
    FUZZ_CHECK(srv_log_create(&f->log, f->log_sink, SRV_LOG_ERROR) == SRV_OK);
    FUZZ_CHECK(srv_files_open(&f->files, dir, true, &err) == SRV_OK);
    char db[1200];
    srv_files_db_path(f->files, db, sizeof db);
    FUZZ_CHECK(srv_config_find_migrations(&f->cfg, &err) == SRV_OK);
    FUZZ_CHECK(srv_jobstore_open(&f->store, db, f->cfg.migrations_dir, &err) == SRV_OK);
    FUZZ_CHECK(srv_metrics_create(&f->metrics) == SRV_OK);
    char hash[65];
    int64_t tenant = 0;
    srv_token_hash(CONN_TOKEN, hash);
    FUZZ_CHECK(srv_jobstore_token_add(f->store, "fuzz", hash, 1, &tenant, &err) ==
               SRV_OK);
    f->deps = (struct api_deps){.cfg = &f->cfg,
                                .store = f->store,
                                .files = f->files,
                                .workers = NULL,
                                .metrics = f->metrics,
                                .log = f->log};
    atomic_init(&f->deps.draining, 0);
    FUZZ_CHECK(api_server_start(&f->http, &f->deps, &err) == SRV_OK);
    f->port = api_server_port(f->http);
    FUZZ_CHECK(f->port != 0);
}

/* Stops the server and removes its files (the replay test calls it; a
 * fuzzing process just exits). */
__attribute__((unused)) static void conn_fuzz_teardown(void)
{
    struct conn_fuzz_server *f = &conn_srv;
    if (!f->http)
        return;
    api_server_stop(f->http);
    srv_metrics_destroy(f->metrics);
    srv_jobstore_close(f->store);
    srv_files_close(f->files);
    srv_log_destroy(f->log);
    fclose(f->log_sink);
    char cmd[64];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", f->dir);
    if (system(cmd) != 0)
        fprintf(stderr, "conn_fuzz: could not remove %s\n", f->dir);
    memset(f, 0, sizeof *f);
}

/* Sends data on a new connection, half-closes, reads to the close into
 * out (at most cap - 1 bytes kept, NUL-terminated).  Returns the number of
 * bytes kept, or -1 when the server did not close in time. */
static long conn_fuzz_exchange(const uint8_t *data, size_t n, char *out, size_t cap)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    FUZZ_CHECK(fd >= 0);
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)conn_srv.port);
    sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    FUZZ_CHECK(connect(fd, (struct sockaddr *)&sa, sizeof sa) == 0);
    struct timeval tv = {5, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    size_t off = 0;
    while (off < n) {
        ssize_t k = send(fd, data + off, n - off, MSG_NOSIGNAL);
        if (k <= 0)
            break; /* the server may answer and close before reading it all */
        off += (size_t)k;
    }
    shutdown(fd, SHUT_WR);
    size_t got = 0;
    long rc = 0;
    for (;;) {
        char buf[4096];
        ssize_t k = recv(fd, buf, sizeof buf, 0);
        if (k == 0)
            break;
        if (k < 0) {
            /* Silence after an answer ends the exchange: a keep-alive
             * connection stays open until the head deadline. */
            if ((errno == EAGAIN || errno == EWOULDBLOCK) && got == 0)
                rc = -1;
            break; /* a reset is a close too */
        }
        if (got == 0) {
            struct timeval quiet = {0, 200 * 1000};
            setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &quiet, sizeof quiet);
        }
        size_t keep = (size_t)k < cap - 1 - got ? (size_t)k : cap - 1 - got;
        memcpy(out + got, buf, keep);
        got += keep;
    }
    out[got] = '\0';
    close(fd);
    return rc < 0 ? -1 : (long)got;
}

/* The value of header name in the first response head, or NULL. */
static const char *conn_fuzz_header(const char *resp, const char *name, char *val,
                                    size_t cap)
{
    const char *end = strstr(resp, "\r\n\r\n");
    size_t nl = strlen(name);
    for (const char *p = strstr(resp, "\r\n"); p && (!end || p < end);
         p = strstr(p + 2, "\r\n")) {
        if (strncasecmp(p + 2, name, nl) == 0 && p[2 + nl] == ':') {
            const char *v = p + 3 + nl;
            while (*v == ' ')
                v++;
            size_t k = strcspn(v, "\r\n");
            if (k >= cap)
                k = cap - 1;
            memcpy(val, v, k);
            val[k] = '\0';
            return val;
        }
    }
    return NULL;
}

static int fuzz_conn(const uint8_t *data, size_t n)
{
    conn_fuzz_setup();
    /* Expand @TOKEN@. */
    static const char mark[] = "@TOKEN@";
    size_t tl = strlen(CONN_TOKEN), cap = n + 1;
    for (size_t i = 0; i + 7 <= n; i++)
        if (memcmp(data + i, mark, 7) == 0)
            cap += tl;
    uint8_t *req = malloc(cap);
    FUZZ_CHECK(req != NULL);
    size_t m = 0;
    for (size_t i = 0; i < n;) {
        if (i + 7 <= n && memcmp(data + i, mark, 7) == 0) {
            memcpy(req + m, CONN_TOKEN, tl);
            m += tl;
            i += 7;
        } else {
            req[m++] = data[i++];
        }
    }
    static char resp[1 << 16];
    long got = conn_fuzz_exchange(req, m, resp, sizeof resp);
    free(req);
    FUZZ_CHECK(got >= 0);
    int answered = 0;
    if (got > 0) {
        FUZZ_CHECK(got >= 12 && strncmp(resp, "HTTP/1.1 ", 9) == 0);
        FUZZ_CHECK(resp[9] >= '1' && resp[9] <= '5' && resp[10] >= '0' &&
                   resp[10] <= '9' && resp[11] >= '0' && resp[11] <= '9');
        int status = atoi(resp + 9);
        char v[128];
        if (status >= 400 && conn_fuzz_header(resp, "X-Request-Id", v, sizeof v)) {
            FUZZ_CHECK(conn_fuzz_header(resp, "Content-Type", v, sizeof v) != NULL);
            FUZZ_CHECK(strncmp(v, "application/problem+json", 24) == 0);
        }
        answered = 1;
    }
    static const char health[] = "GET /healthz HTTP/1.1\r\nHost: f\r\n\r\n";
    got =
        conn_fuzz_exchange((const uint8_t *)health, sizeof health - 1, resp, sizeof resp);
    FUZZ_CHECK(got > 12 && strncmp(resp, "HTTP/1.1 200 ", 13) == 0);
    return answered;
}

#ifndef FUZZ_NO_ENTRY
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n)
{
    fuzz_conn(data, n);
    return 0;
}
#endif
