/* Connection guard of the HTTP server: deadlines libmicrohttpd does not
 * enforce by itself, and a cap on log lines per client address.
 *
 * libmicrohttpd limits the number of connections (in total and per client
 * address, configured in api/router.c) and closes a connection idle for
 * its inactivity timeout, but a client that sends one header line every
 * few seconds is never idle.  The guard keeps a record per connection
 * (created and dropped by MHD's connection notifications) with its phase:
 *   HEAD  waiting for a complete request head, since the connection opened
 *         or the previous request finished: at most head_timeout_s;
 *   BODY  receiving a request body: at least min_body_rate bytes/s over
 *         every window of head_timeout_s;
 *   BUSY  the request is being handled or answered: no deadline here.
 * One thread scans the records a few times a second and shuts down (with
 * shutdown(2), which libmicrohttpd notices as a closed peer and cleans up
 * as usual) the sockets of connections past their deadline.  A record is
 * dropped under the guard's mutex before MHD closes the socket, so the
 * thread never touches a descriptor that was reused.
 *
 * The log cap counts the lines about refused, failed or dropped requests
 * per client address and minute; beyond the cap they are counted, not
 * written, and the next written line of that address says how many were
 * left out.  All functions are thread-safe.
 */
#ifndef API_GUARD_H
#define API_GUARD_H

#include <microhttpd.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#include "error.h"
#include "log.h"

struct api_guard_opts {
    int head_timeout_s;       /* > 0 */
    int64_t min_body_rate;    /* bytes per second; 0: no minimum */
    int log_lines_per_client; /* per minute; 0: no cap */
    struct srv_log *log;      /* borrowed */
};

struct api_guard;
struct api_guard_conn;

/* Starts the scanning thread. */
enum srv_status api_guard_create(struct api_guard **out, const struct api_guard_opts *o,
                                 struct srv_error *err);
/* Stops the thread and frees the guard (after MHD_stop_daemon); NULL accepted. */
void api_guard_destroy(struct api_guard *g);

/* MHD_OPTION_NOTIFY_CONNECTION callback (cls is the guard). */
void api_guard_notify(void *cls, struct MHD_Connection *c, void **socket_context,
                      enum MHD_ConnectionNotificationCode code);

/* The record of a connection, or NULL (no guard). */
struct api_guard_conn *api_guard_conn_of(struct MHD_Connection *c);

/* The request head is complete; has_body: a body follows. */
void api_guard_head_done(struct api_guard *g, struct api_guard_conn *gc, bool has_body);
/* n more body bytes arrived. */
void api_guard_body(struct api_guard *g, struct api_guard_conn *gc, size_t n);
/* The body is complete or will not be read: no deadline until the request ends. */
void api_guard_busy(struct api_guard *g, struct api_guard_conn *gc);
/* The request finished: the next head is due within head_timeout_s. */
void api_guard_request_done(struct api_guard *g, struct api_guard_conn *gc);

/* true when one more line about the client at addr may be written; then
 * *suppressed is the number of its lines left out since the last written
 * one (to be said in that line).  addr NULL: lines with no client (the
 * HTTP library's own messages), capped together. */
bool api_guard_log_ok(struct api_guard *g, const struct sockaddr *addr, int *suppressed);

/* Connections shut down so far by the head deadline and the body rate. */
void api_guard_counts(struct api_guard *g, int64_t *head_timeouts, int64_t *slow_bodies);

#endif
