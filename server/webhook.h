/* Webhook delivery: the senders that carry a job's events (the outbox of
 * server/jobstore.h) to the URL the job named, and the address policy that
 * keeps those URLs away from the server's own network.
 *
 * Senders: a few threads per process (SENDERS in webhook.c), each claiming
 * one due event at a time from the store, so several voxtetd nodes on one
 * PostgreSQL store share the work and never send the same attempt twice.
 * An event is POSTed as JSON (the body is built once, at the first
 * attempt, by the caller's body function, and kept for the retries) and
 * signed as Standard Webhooks has it (server/whsign.h) with the job's
 * token's secret, the timestamp being the attempt's.  The outgoing HTTP is
 * libcurl's: connect and total timeouts on every request
 * (--webhook-timeout-seconds), no redirects followed (a 3xx is a failed
 * attempt), no proxy, http and https only.
 *
 * Outcome of an attempt: 2xx delivered; 410 Gone final (the receiver asks
 * for no more); anything else (other statuses, no answer, a refused
 * address) is retried after base * 2^(attempt-1) ms (--webhook-backoff-ms,
 * at most an hour) scaled by a random factor in [0.75, 1) (the jitter),
 * at least the Retry-After a 429 or 503 asks for, until the next attempt
 * would fall later than --webhook-retry-seconds after the event: then the
 * event is given up (state "failed").  Every attempt is recorded.
 *
 * Address policy (request forgery): the host of a URL is resolved at job
 * creation (srv_webhooks_check_url) and again at every attempt, and the
 * attempt connects only to an address that passes the policy: the address
 * is pinned for libcurl (CURLOPT_RESOLVE) and checked once more in the
 * socket callback, so a name that resolves elsewhere the second time
 * (DNS rebinding) cannot reach a refused address.  Refused always:
 * unspecified (0.0.0.0/8, ::), link-local (169.254/16, fe80::/10),
 * multicast, broadcast and reserved (224/3, ff00::/8); loopback
 * (127/8, ::1) unless --webhook-allow-loopback; with --webhook-allow CIDR,...
 * only addresses inside those networks (loopback still needs its flag).
 * IPv4-mapped IPv6 addresses are judged as the IPv4 address.  https://
 * everywhere; http:// only to an allowed loopback address (tests, a
 * receiver on the same host).
 */
#ifndef SRV_WEBHOOK_H
#define SRV_WEBHOOK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#include "config.h"
#include "error.h"
#include "jobstore.h"
#include "log.h"

struct srv_webhooks;

/* Builds the JSON payload of event e about job j: a malloc'ed string (the
 * sender frees it), NULL when out of memory. */
typedef char *(*srv_webhook_body_fn)(const struct srv_job_rec *j,
                                     const struct srv_webhook_event *e, void *ctx);

/* Parses the policy and schedule of cfg (--webhook-*).  SRV_EUSAGE for a
 * malformed --webhook-allow (the message names the entry). */
enum srv_status srv_webhooks_create(struct srv_webhooks **out,
                                    const struct srv_config *cfg, struct srv_error *err);

/* Starts the sender threads on store (borrowed, as log; both outlive
 * srv_webhooks_destroy).  Calls curl_global_init: start before other
 * threads use libcurl. */
enum srv_status srv_webhooks_start(struct srv_webhooks *w, struct srv_jobstore *store,
                                   struct srv_log *log, srv_webhook_body_fn body,
                                   void *body_ctx, struct srv_error *err);

/* Wakes the idle senders (an event may have become due); NULL ok. */
void srv_webhooks_wake(struct srv_webhooks *w);

/* Stops the senders (an attempt in flight ends within its timeout and is
 * recorded) and frees everything; NULL ok. */
void srv_webhooks_destroy(struct srv_webhooks *w);

/* Whether url may be a job's webhook: an absolute http(s) URL of at most
 * 2000 characters without credentials (else SRV_WH_URL_MALFORMED), whose
 * host resolves to an address the policy allows, http:// only to loopback
 * (else SRV_WH_URL_REFUSED).  why receives a client-safe reason (it never
 * says what a name resolved to beyond which kind of address it is). */
enum srv_webhook_url { SRV_WH_URL_OK = 0, SRV_WH_URL_MALFORMED, SRV_WH_URL_REFUSED };
enum srv_webhook_url srv_webhooks_check_url(const struct srv_webhooks *w, const char *url,
                                            char *why, size_t cap);

/* The policy for one address; why (may be NULL) receives the reason of a
 * refusal. */
bool srv_webhooks_addr_allowed(const struct srv_webhooks *w, const struct sockaddr *sa,
                               char *why, size_t cap);

/* The delay before the attempt after attempt number `attempt` (1-based):
 * base_ms * 2^(attempt-1), at most an hour, times (0.75 + 0.25 u), u in
 * [0, 1). */
int64_t srv_webhook_backoff_ms(int64_t base_ms, int attempt, double u);

#endif
