/* The caller's own metadata of volumes and jobs, and what retention leaves
 * of them (api/meta.c).  Internal to api/.
 *
 *  - external_id: the client's id of a volume or job (an accession
 *    number's pseudonym, say): 1 to SRV_EXTERNAL_ID_MAX characters of
 *    A-Z a-z 0-9 . _ - :, unique per token among its volumes and among its
 *    jobs (a second one is 409 external-id-taken naming the first);
 *  - labels: a JSON object of at most SRV_LABELS_MAX strings; a key is 1 to
 *    SRV_LABEL_KEY_MAX characters of A-Z a-z 0-9 . _ -, starting with a
 *    letter or digit; a value 0 to SRV_LABEL_VALUE_MAX bytes of UTF-8
 *    without control characters.  In a query (upload, list filter) a label
 *    is one `label=KEY:VALUE`, repeatable; a list keeps the rows that have
 *    every one (AND).
 *
 * Both are the client's data and may be patient-derived: they are never
 * written to a log line (the access log has the route template only, no
 * query) and the refusals name the rule broken, not the value.
 *
 * Retention (--retain-days, a job's retain_days): every document shows
 * `expires` (RFC 3339, null while kept); a volume or job deleted by the
 * sweeper (server/sweeper.h) answers 410 Gone, with the date, instead of
 * 404.
 */
#ifndef API_META_H
#define API_META_H

#include <jansson.h>
#include <microhttpd.h>
#include <stdbool.h>
#include <stddef.h>

#include "http.h"
#include "jobstore.h"

/* Validates an external_id given as `where` (a field or query name) into
 * out[SRV_EXTERNAL_ID_MAX + 1]; false after a 400 reply. */
bool api_meta_external_id(struct api_req *r, const char *where, const char *v, char *out,
                          enum MHD_Result *rc);

/* Validates the JSON object of a job's "labels" (NULL or null: none) into
 * out (SRV_LABELS_TEXT_MAX bytes): compact text with sorted keys, "" for
 * none; false after a 400. */
bool api_meta_labels_json(struct api_req *r, json_t *labels, char *out,
                          enum MHD_Result *rc);

/* The `label=KEY:VALUE` query arguments (every one given) as the same
 * text; a key given twice is refused (a row has one value per key). */
bool api_meta_labels_query(struct api_req *r, char *out, enum MHD_Result *rc);

/* The labels member of a document: the stored text as an object ({} for
 * none). */
json_t *api_meta_labels_doc(const char *text);

/* A retention period in days (a job's retain_days: a number > 0 and at
 * most 36500) as milliseconds; false after a 400. */
bool api_meta_retain_days(struct api_req *r, json_t *v, int64_t *ms, enum MHD_Result *rc);

/* When retention deleted the tenant's `id` (a volume, or a job): replies
 * 410 Gone with the date (member `deleted`) and returns true. */
bool api_meta_gone(struct api_req *r, bool volume, const char *id, const char *what,
                   enum MHD_Result *rc);

/* The reply for a store lookup of the tenant's `id` that failed with st:
 * 410 Gone with the deletion date when retention deleted it, otherwise
 * what api_problem_srv says (404 ...). */
enum MHD_Result api_meta_missing(struct api_req *r, bool volume, const char *id,
                                 enum srv_status st, const struct srv_error *err,
                                 const char *what);

/* 409 external-id-taken naming the tenant's volume (or job) that has
 * external_id. */
enum MHD_Result api_meta_taken(struct api_req *r, bool volume, const char *external_id);

#endif
