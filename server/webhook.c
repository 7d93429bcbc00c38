/* Webhook senders and the address policy; see webhook.h. */
#include "webhook.h"

#include <arpa/inet.h>
#include <curl/curl.h>
#include <errno.h>
#include <inttypes.h>
#include <netdb.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "version.h"
#include "whsign.h"

#define SENDERS 2    /* threads per process: one slow receiver blocks one */
#define POLL_MS 200  /* idle senders look for due events this often */
#define MAX_ALLOW 32 /* --webhook-allow entries */
#define MAX_URL 2000 /* longest webhook URL */
#define BACKOFF_CAP_MS (3600 * 1000)

struct cidr {
    int family; /* AF_INET or AF_INET6 */
    uint8_t addr[16];
    int bits;
};

struct srv_webhooks {
    bool loopback;
    int nallow;
    struct cidr allow[MAX_ALLOW];
    int64_t retry_ms, backoff_ms, timeout_ms;
    struct srv_jobstore *store;
    struct srv_log *log;
    srv_webhook_body_fn body;
    void *body_ctx;
    pthread_mutex_t mu;
    pthread_cond_t cv;
    bool stop, started, curl_ready;
    int nthreads;
    pthread_t threads[SENDERS];
};

/* ---- address policy ---- */

enum addr_kind {
    ADDR_PUBLIC,
    ADDR_LOOPBACK,
    ADDR_LINK_LOCAL,
    ADDR_UNSPECIFIED,
    ADDR_OTHER
};

static const char *const kind_names[] = {"", "a loopback address", "a link-local address",
                                         "an unspecified address",
                                         "a multicast, broadcast or reserved address"};

/* The address as family + bytes; a v4-mapped IPv6 address becomes IPv4. */
static int addr_bytes(const struct sockaddr *sa, uint8_t out[16])
{
    if (sa->sa_family == AF_INET) {
        memcpy(out, &((const struct sockaddr_in *)(const void *)sa)->sin_addr, 4);
        return AF_INET;
    }
    if (sa->sa_family != AF_INET6)
        return 0;
    const uint8_t *b = ((const struct sockaddr_in6 *)(const void *)sa)->sin6_addr.s6_addr;
    static const uint8_t mapped[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff};
    if (memcmp(b, mapped, 12) == 0) {
        memcpy(out, b + 12, 4);
        return AF_INET;
    }
    memcpy(out, b, 16);
    return AF_INET6;
}

static enum addr_kind classify(int family, const uint8_t *a)
{
    if (family == AF_INET) {
        if (a[0] == 127)
            return ADDR_LOOPBACK;
        if (a[0] == 0)
            return ADDR_UNSPECIFIED;
        if (a[0] == 169 && a[1] == 254)
            return ADDR_LINK_LOCAL;
        if (a[0] >= 224) /* multicast 224/4, reserved 240/4, broadcast */
            return ADDR_OTHER;
        return ADDR_PUBLIC;
    }
    static const uint8_t zero[16] = {0};
    if (memcmp(a, zero, 15) == 0 && a[15] <= 1)
        return a[15] ? ADDR_LOOPBACK : ADDR_UNSPECIFIED;
    if (a[0] == 0xfe && (a[1] & 0xc0) == 0x80)
        return ADDR_LINK_LOCAL;
    if (a[0] == 0xff)
        return ADDR_OTHER;
    return ADDR_PUBLIC;
}

static bool in_cidr(const struct cidr *c, int family, const uint8_t *a)
{
    if (c->family != family)
        return false;
    int full = c->bits / 8, rest = c->bits % 8;
    if (memcmp(c->addr, a, (size_t)full) != 0)
        return false;
    if (rest == 0)
        return true;
    uint8_t mask = (uint8_t)(0xff << (8 - rest));
    return (c->addr[full] & mask) == (a[full] & mask);
}

bool srv_webhooks_addr_allowed(const struct srv_webhooks *w, const struct sockaddr *sa,
                               char *why, size_t cap)
{
    uint8_t a[16];
    int family = addr_bytes(sa, a);
    if (!family) {
        if (why)
            snprintf(why, cap, "not an IP address");
        return false;
    }
    enum addr_kind k = classify(family, a);
    if (k == ADDR_LOOPBACK && w->loopback)
        return true;
    if (k != ADDR_PUBLIC) {
        if (why)
            snprintf(why, cap, "%s, which this server does not send webhooks to",
                     kind_names[k]);
        return false;
    }
    if (w->nallow == 0)
        return true;
    for (int i = 0; i < w->nallow; i++)
        if (in_cidr(&w->allow[i], family, a))
            return true;
    if (why)
        snprintf(why, cap,
                 "an address outside the networks this server sends webhooks "
                 "to (--webhook-allow)");
    return false;
}

static bool is_loopback(const struct sockaddr *sa)
{
    uint8_t a[16];
    int family = addr_bytes(sa, a);
    return family && classify(family, a) == ADDR_LOOPBACK;
}

static enum srv_status parse_cidr(const char *text, struct cidr *c, struct srv_error *err)
{
    char buf[80];
    snprintf(buf, sizeof buf, "%s", text);
    char *slash = strchr(buf, '/');
    if (slash)
        *slash = '\0';
    memset(c, 0, sizeof *c);
    if (inet_pton(AF_INET, buf, c->addr) == 1)
        c->family = AF_INET;
    else if (inet_pton(AF_INET6, buf, c->addr) == 1)
        c->family = AF_INET6;
    else
        return srv_error_set(err, SRV_EUSAGE, "--webhook-allow: '%s' is not an address",
                             text);
    int max = c->family == AF_INET ? 32 : 128;
    c->bits = max;
    if (slash) {
        char *end;
        long b = strtol(slash + 1, &end, 10);
        if (*end || end == slash + 1 || b < 0 || b > max)
            return srv_error_set(err, SRV_EUSAGE,
                                 "--webhook-allow: '%s': prefix length 0 to %d", text,
                                 max);
        c->bits = (int)b;
    }
    return SRV_OK;
}

enum srv_status srv_webhooks_create(struct srv_webhooks **out,
                                    const struct srv_config *cfg, struct srv_error *err)
{
    struct srv_webhooks *w = calloc(1, sizeof *w);
    if (!w)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    w->loopback = cfg->webhook_allow_loopback;
    w->retry_ms = (int64_t)cfg->webhook_retry_s * 1000;
    w->backoff_ms = cfg->webhook_backoff_ms;
    w->timeout_ms = (int64_t)cfg->webhook_timeout_s * 1000;
    pthread_mutex_init(&w->mu, NULL);
    pthread_cond_init(&w->cv, NULL);
    char list[sizeof cfg->webhook_allow];
    snprintf(list, sizeof list, "%s", cfg->webhook_allow);
    char *save = NULL;
    for (char *t = strtok_r(list, ", ", &save); t; t = strtok_r(NULL, ", ", &save)) {
        enum srv_status st = SRV_OK;
        if (w->nallow == MAX_ALLOW)
            st = srv_error_set(err, SRV_EUSAGE, "--webhook-allow: at most %d networks",
                               MAX_ALLOW);
        else
            st = parse_cidr(t, &w->allow[w->nallow++], err);
        if (st != SRV_OK) {
            srv_webhooks_destroy(w);
            return st;
        }
    }
    *out = w;
    return SRV_OK;
}

/* The parts of url a sender needs; false with a reason. */
struct url_parts {
    char scheme[8];
    char host[256]; /* as in the URL: an IPv6 literal keeps its brackets */
    char bare[256]; /* for the resolver: without brackets */
    char port[8];
};

static bool split_url(const char *url, struct url_parts *p, char *why, size_t cap)
{
    size_t n = strlen(url);
    if (n == 0 || n > MAX_URL) {
        snprintf(why, cap, "must be an absolute http(s) URL of at most %d characters",
                 MAX_URL);
        return false;
    }
    for (size_t i = 0; i < n; i++)
        if ((unsigned char)url[i] <= 0x20 || (unsigned char)url[i] >= 0x7f) {
            snprintf(why, cap,
                     "must not contain spaces, control or non-ASCII characters "
                     "(percent-encode them)");
            return false;
        }
    CURLU *u = curl_url();
    char *scheme = NULL, *host = NULL, *port = NULL, *user = NULL, *pass = NULL;
    bool ok = false;
    if (!u) {
        snprintf(why, cap, "could not be checked (out of memory)");
        return false;
    }
    if (curl_url_set(u, CURLUPART_URL, url, 0) != CURLUE_OK ||
        curl_url_get(u, CURLUPART_SCHEME, &scheme, 0) != CURLUE_OK ||
        curl_url_get(u, CURLUPART_HOST, &host, 0) != CURLUE_OK) {
        snprintf(why, cap, "is not an absolute URL (https://host/path)");
        goto done;
    }
    if (strcmp(scheme, "https") != 0 && strcmp(scheme, "http") != 0) {
        snprintf(why, cap, "the scheme must be https (or http to loopback), not '%.20s'",
                 scheme);
        goto done;
    }
    if (curl_url_get(u, CURLUPART_USER, &user, 0) == CURLUE_OK ||
        curl_url_get(u, CURLUPART_PASSWORD, &pass, 0) == CURLUE_OK) {
        snprintf(why, cap,
                 "must not carry credentials (user:password@): the signature "
                 "authenticates the sender");
        goto done;
    }
    if (curl_url_get(u, CURLUPART_PORT, &port, CURLU_DEFAULT_PORT) != CURLUE_OK ||
        strlen(host) >= sizeof p->host || strlen(port) >= sizeof p->port) {
        snprintf(why, cap, "has an unusable host or port");
        goto done;
    }
    snprintf(p->scheme, sizeof p->scheme, "%s", scheme);
    snprintf(p->host, sizeof p->host, "%s", host);
    snprintf(p->port, sizeof p->port, "%s", port);
    size_t hl = strlen(host);
    if (host[0] == '[' && hl > 2)
        snprintf(p->bare, sizeof p->bare, "%.*s", (int)(hl - 2), host + 1);
    else
        snprintf(p->bare, sizeof p->bare, "%s", host);
    ok = true;
done:
    curl_free(scheme);
    curl_free(host);
    curl_free(port);
    curl_free(user);
    curl_free(pass);
    curl_url_cleanup(u);
    return ok;
}

/* Resolves p and picks the first address the policy allows (and, for
 * http://, that is loopback) into *out; false with a reason. */
static bool pick_address(const struct srv_webhooks *w, const struct url_parts *p,
                         struct sockaddr_storage *out, char *why, size_t cap)
{
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    int rc = getaddrinfo(p->bare, p->port, &hints, &res);
    if (rc != 0) {
        snprintf(why, cap, "the host does not resolve (%s)", gai_strerror(rc));
        return false;
    }
    bool http = strcmp(p->scheme, "http") == 0, found = false;
    char first_why[200] = "";
    for (struct addrinfo *a = res; a && !found; a = a->ai_next) {
        char r[200];
        if (!srv_webhooks_addr_allowed(w, a->ai_addr, r, sizeof r)) {
            if (!first_why[0])
                snprintf(first_why, sizeof first_why, "the host is %.180s", r);
            continue;
        }
        if (http && !is_loopback(a->ai_addr)) {
            if (!first_why[0])
                snprintf(first_why, sizeof first_why,
                         "http:// is accepted only to a loopback address; use https://");
            continue;
        }
        memcpy(out, a->ai_addr, a->ai_addrlen);
        found = true;
    }
    freeaddrinfo(res);
    if (!found)
        snprintf(why, cap, "%.199s",
                 first_why[0] ? first_why : "the host has no address");
    return found;
}

enum srv_webhook_url srv_webhooks_check_url(const struct srv_webhooks *w, const char *url,
                                            char *why, size_t cap)
{
    struct url_parts p;
    struct sockaddr_storage ss;
    if (!split_url(url, &p, why, cap))
        return SRV_WH_URL_MALFORMED;
    return pick_address(w, &p, &ss, why, cap) ? SRV_WH_URL_OK : SRV_WH_URL_REFUSED;
}

int64_t srv_webhook_backoff_ms(int64_t base_ms, int attempt, double u)
{
    int64_t d = base_ms;
    for (int i = 1; i < attempt && d < BACKOFF_CAP_MS; i++)
        d *= 2;
    if (d > BACKOFF_CAP_MS)
        d = BACKOFF_CAP_MS;
    if (u < 0 || u >= 1)
        u = 0;
    return (int64_t)((double)d * (0.75 + 0.25 * u));
}

/* ---- one attempt ---- */

struct send_ctx {
    const struct srv_webhooks *w;
    char refused[200]; /* the socket callback's refusal, or "" */
};

/* Every connection libcurl opens passes the policy here, whatever name
 * resolution gave it. */
static curl_socket_t open_socket(void *clientp, curlsocktype purpose,
                                 struct curl_sockaddr *a)
{
    struct send_ctx *c = clientp;
    if (purpose != CURLSOCKTYPE_IPCXN ||
        !srv_webhooks_addr_allowed(c->w, &a->addr, c->refused, sizeof c->refused))
        return CURL_SOCKET_BAD;
    return socket(a->family, a->socktype, a->protocol);
}

static size_t discard(char *data, size_t size, size_t n, void *user)
{
    (void)data, (void)user;
    return size * n;
}

struct attempt {
    long status;        /* 0: no answer */
    long retry_after_s; /* Retry-After of the answer, 0: none */
    char error[256];
};

static void set_headers(struct curl_slist **h, const char *id, int64_t ts,
                        const char *sig)
{
    char line[160];
    *h = curl_slist_append(*h, "Content-Type: application/json");
    *h = curl_slist_append(*h, "Expect:"); /* no 100-continue round trip */
    snprintf(line, sizeof line, "webhook-id: %s", id);
    *h = curl_slist_append(*h, line);
    snprintf(line, sizeof line, "webhook-timestamp: %" PRId64, ts);
    *h = curl_slist_append(*h, line);
    snprintf(line, sizeof line, "webhook-signature: %s", sig);
    *h = curl_slist_append(*h, line);
}

static void post(const struct srv_webhooks *w, const char *url, const char *id,
                 int64_t ts, const char *sig, const char *body, struct attempt *o)
{
    struct url_parts p;
    struct sockaddr_storage ss;
    char why[256];
    memset(o, 0, sizeof *o);
    if (!split_url(url, &p, why, sizeof why) ||
        !pick_address(w, &p, &ss, why, sizeof why)) {
        snprintf(o->error, sizeof o->error, "not sent: %.230s", why);
        return;
    }
    char addr[INET6_ADDRSTRLEN + 2], num[INET6_ADDRSTRLEN], pin[600];
    if (getnameinfo((struct sockaddr *)&ss, sizeof ss, num, sizeof num, NULL, 0,
                    NI_NUMERICHOST) != 0) {
        snprintf(o->error, sizeof o->error, "not sent: unusable address");
        return;
    }
    snprintf(addr, sizeof addr, ss.ss_family == AF_INET6 ? "[%s]" : "%s", num);
    /* The name resolves to the address just checked and to nothing else. */
    snprintf(pin, sizeof pin, "%s:%s:%s", p.host, p.port, addr);
    struct curl_slist *resolve = curl_slist_append(NULL, pin), *hdr = NULL;
    set_headers(&hdr, id, ts, sig);
    char ua[64];
    snprintf(ua, sizeof ua, "voxtetd/%s", srv_version());
    struct send_ctx sc = {.w = w};
    CURL *h = curl_easy_init();
    if (!h || !resolve || !hdr) {
        snprintf(o->error, sizeof o->error, "not sent: out of memory");
        goto done;
    }
    curl_easy_setopt(h, CURLOPT_URL, url);
    curl_easy_setopt(h, CURLOPT_RESOLVE, resolve);
    curl_easy_setopt(h, CURLOPT_OPENSOCKETFUNCTION, open_socket);
    curl_easy_setopt(h, CURLOPT_OPENSOCKETDATA, &sc);
    curl_easy_setopt(h, CURLOPT_PROTOCOLS_STR, "http,https");
    curl_easy_setopt(h, CURLOPT_FOLLOWLOCATION, 0L);
    curl_easy_setopt(h, CURLOPT_PROXY, "");
    curl_easy_setopt(h, CURLOPT_NOPROXY, "*");
    curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);
    curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT_MS, (long)w->timeout_ms);
    curl_easy_setopt(h, CURLOPT_TIMEOUT_MS, (long)w->timeout_ms);
    curl_easy_setopt(h, CURLOPT_USERAGENT, ua);
    curl_easy_setopt(h, CURLOPT_HTTPHEADER, hdr);
    curl_easy_setopt(h, CURLOPT_POSTFIELDS, body);
    curl_easy_setopt(h, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)strlen(body));
    curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, discard);
    CURLcode rc = curl_easy_perform(h);
    if (rc == CURLE_OK) {
        curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &o->status);
        curl_off_t ra = 0;
        if (curl_easy_getinfo(h, CURLINFO_RETRY_AFTER, &ra) == CURLE_OK && ra > 0)
            o->retry_after_s = ra > 86400 ? 86400 : (long)ra;
    } else if (sc.refused[0]) {
        snprintf(o->error, sizeof o->error, "not sent: the host is %.200s", sc.refused);
    } else {
        snprintf(o->error, sizeof o->error, "%s", curl_easy_strerror(rc));
    }
done:
    curl_easy_cleanup(h);
    curl_slist_free_all(resolve);
    curl_slist_free_all(hdr);
}

/* ---- the senders ---- */

static double next_uniform(unsigned *seed)
{
    return (double)rand_r(seed) / ((double)RAND_MAX + 1.0);
}

/* The payload of e: kept from an earlier attempt, or built now from the
 * job (NULL when the job is gone: its events go with it). */
static char *event_body(struct srv_webhooks *w, const struct srv_webhook_event *e,
                        bool *fresh)
{
    *fresh = false;
    if (e->body)
        return e->body;
    struct srv_job_rec j;
    if (srv_jobstore_job_get(w->store, -1, e->job_id, &j, NULL) != SRV_OK)
        return NULL;
    char *b = w->body(&j, e, w->body_ctx);
    srv_job_rec_cleanup(&j);
    *fresh = b != NULL;
    return b;
}

/* Decides what follows attempt e->attempt, answered with o, at now. */
static void schedule(struct srv_webhooks *w, const struct srv_webhook_event *e,
                     const struct attempt *o, int64_t now, unsigned *seed,
                     struct srv_webhook_result *r)
{
    r->next_ms = 0;
    if (o->status >= 200 && o->status < 300) {
        r->state = SRV_WH_DELIVERED;
        return;
    }
    if (o->status == 410) {
        r->state = SRV_WH_GAVE_UP;
        return;
    }
    int64_t delay = srv_webhook_backoff_ms(w->backoff_ms, e->attempt, next_uniform(seed));
    if ((o->status == 429 || o->status == 503) && o->retry_after_s * 1000 > delay)
        delay = o->retry_after_s * 1000;
    if (now + delay > e->created_ms + w->retry_ms) {
        r->state = SRV_WH_GAVE_UP;
        return;
    }
    r->state = SRV_WH_PENDING;
    r->next_ms = now + delay;
}

static void deliver(struct srv_webhooks *w, const struct srv_webhook_event *e,
                    unsigned *seed)
{
    char url[MAX_URL + 1], secret[128];
    int events = 0;
    struct srv_error err;
    srv_error_clear(&err);
    enum srv_status st = srv_jobstore_webhook_target(
        w->store, e->job_id, url, sizeof url, &events, secret, sizeof secret, &err);
    if (st != SRV_OK) {
        /* Gone: the job was deleted, and its events with it.  Otherwise the
         * lease runs out and the event is claimed again. */
        if (st != SRV_ENOTFOUND)
            srv_logf(w->log, SRV_LOG_WARN, NULL, "webhook_target_failed", "%s", err.msg);
        return;
    }
    bool fresh = false;
    char *body = event_body(w, e, &fresh);
    if (!body)
        return;
    struct attempt o;
    memset(&o, 0, sizeof o);
    int64_t t0 = srv_now_ms();
    char sig[SRV_WHSIG_LEN + 1];
    if (!secret[0])
        snprintf(
            o.error, sizeof o.error,
            "not sent: the token has no webhook secret (voxtetd token webhook-secret "
            "NAME makes one)");
    else if (srv_whsign(secret, e->id, t0 / 1000, body, strlen(body), sig) != SRV_OK)
        snprintf(o.error, sizeof o.error,
                 "not sent: the token's webhook secret is "
                 "malformed");
    else
        post(w, url, e->id, t0 / 1000, sig, body, &o);
    int64_t t1 = srv_now_ms();
    struct srv_webhook_result r = {.at_ms = t0,
                                   .duration_ms = t1 - t0,
                                   .http_status = (int)o.status,
                                   .error = o.error[0] ? o.error : NULL,
                                   .body = fresh ? body : NULL};
    schedule(w, e, &o, t1, seed, &r);
    st = srv_jobstore_webhook_record(w->store, e, &r, &err);
    /* The URL may carry the receiver's own secrets in its query: never logged. */
    json_t *f = json_pack("{ss ss ss si si ss}", "webhook_id", e->id, "job", e->job_id,
                          "type", e->type, "attempt", e->attempt, "http_status",
                          (int)o.status, "outcome", r.state);
    if (f && r.error)
        json_object_set_new(f, "error", json_string(r.error));
    if (f && r.next_ms)
        json_object_set_new(f, "retry_in_ms", json_integer(r.next_ms - t1));
    if (st != SRV_OK && f)
        json_object_set_new(f, "record", json_string(err.msg));
    srv_log_event(w->log,
                  strcmp(r.state, SRV_WH_DELIVERED) == 0 ? SRV_LOG_INFO : SRV_LOG_WARN,
                  NULL, "webhook_attempt", f);
    if (fresh)
        free(body);
}

static bool stopping(struct srv_webhooks *w, int wait_ms)
{
    pthread_mutex_lock(&w->mu);
    if (!w->stop && wait_ms > 0) {
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        ts.tv_sec += wait_ms / 1000;
        ts.tv_nsec += (long)(wait_ms % 1000) * 1000000L;
        if (ts.tv_nsec >= 1000000000L) {
            ts.tv_sec++;
            ts.tv_nsec -= 1000000000L;
        }
        pthread_cond_timedwait(&w->cv, &w->mu, &ts);
    }
    bool s = w->stop;
    pthread_mutex_unlock(&w->mu);
    return s;
}

static void *sender_main(void *arg)
{
    struct srv_webhooks *w = arg;
    unsigned seed = (unsigned)srv_now_ms() ^ (unsigned)(uintptr_t)&seed;
    /* A lease outlasts any attempt: the request's timeout plus the store's
     * round trips. */
    int64_t lease_ms = 2 * w->timeout_ms + 30000;
    while (!stopping(w, 0)) {
        struct srv_webhook_event e;
        bool found = false;
        struct srv_error err;
        srv_error_clear(&err);
        int64_t now = srv_now_ms();
        if (srv_jobstore_webhook_claim(w->store, now, now + lease_ms, &e, &found, &err) !=
            SRV_OK) {
            srv_logf(w->log, SRV_LOG_WARN, NULL, "webhook_claim_failed", "%s", err.msg);
            stopping(w, 5 * POLL_MS);
            continue;
        }
        if (!found) {
            stopping(w, POLL_MS);
            continue;
        }
        deliver(w, &e, &seed);
        srv_webhook_event_cleanup(&e);
    }
    return NULL;
}

enum srv_status srv_webhooks_start(struct srv_webhooks *w, struct srv_jobstore *store,
                                   struct srv_log *log, srv_webhook_body_fn body,
                                   void *body_ctx, struct srv_error *err)
{
    if (curl_global_init(CURL_GLOBAL_DEFAULT) != CURLE_OK)
        return srv_error_set(err, SRV_EIO, "libcurl initialisation failed");
    w->curl_ready = true;
    w->store = store;
    w->log = log;
    w->body = body;
    w->body_ctx = body_ctx;
    for (int i = 0; i < SENDERS; i++) {
        if (pthread_create(&w->threads[i], NULL, sender_main, w) != 0)
            return srv_error_set(err, SRV_EIO, "cannot start a webhook sender: %s",
                                 strerror(errno));
        w->nthreads++;
    }
    w->started = true;
    return SRV_OK;
}

void srv_webhooks_wake(struct srv_webhooks *w)
{
    if (!w)
        return;
    pthread_mutex_lock(&w->mu);
    pthread_cond_broadcast(&w->cv);
    pthread_mutex_unlock(&w->mu);
}

void srv_webhooks_destroy(struct srv_webhooks *w)
{
    if (!w)
        return;
    pthread_mutex_lock(&w->mu);
    w->stop = true;
    pthread_cond_broadcast(&w->cv);
    pthread_mutex_unlock(&w->mu);
    for (int i = 0; i < w->nthreads; i++)
        pthread_join(w->threads[i], NULL);
    if (w->curl_ready)
        curl_global_cleanup();
    pthread_cond_destroy(&w->cv);
    pthread_mutex_destroy(&w->mu);
    free(w);
}
