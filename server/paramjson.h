/* Job parameters and statistics <-> JSON, driven by the core's descriptor
 * table VT_PARAMS (core/params.h), so a parameter added to the core is
 * accepted, stored and reported by the API with no change here.
 *
 * Parsing checks shape only (known key, JSON type); the rules themselves
 * live in vt_params_validate(), which callers run afterwards.
 */
#ifndef SRV_PARAMJSON_H
#define SRV_PARAMJSON_H

#include <jansson.h>
#include <stddef.h>

#include "adapt.h"
#include "params.h"

/* Overlays the keys of obj (a JSON object, or NULL for none) on *p, which
 * the caller has set to defaults.  On a problem returns -1 with a message
 * naming the field ("params.telm: expected a number, got string") in msg. */
int srv_params_from_json(const json_t *obj, struct vt_params *p, char *msg, size_t cap);

/* Every parameter of p as a new JSON object (enums by name, stages as an
 * array).  NULL when out of memory. */
json_t *srv_params_to_json(const struct vt_params *p);

/* The statistics of DESIGN.md section 6 as a new JSON object. */
json_t *srv_stats_to_json(const struct vt_stats *st);

#endif
