/* Parameters and statistics as JSON; see paramjson.h. */
#include "paramjson.h"

#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <string.h>

static const char *type_name(const json_t *v)
{
    switch (json_typeof(v)) {
    case JSON_OBJECT:
        return "object";
    case JSON_ARRAY:
        return "array";
    case JSON_STRING:
        return "string";
    case JSON_INTEGER:
        return "integer";
    case JSON_REAL:
        return "number";
    case JSON_TRUE:
    case JSON_FALSE:
        return "boolean";
    default:
        return "null";
    }
}

static int set_one(const struct vt_param_desc *d, const json_t *v, struct vt_params *p,
                   char *msg, size_t cap)
{
    char *field = (char *)p + d->offset;
    switch (d->type) {
    case VT_PT_DOUBLE:
        if (!json_is_number(v))
            break;
        *(double *)(void *)field = json_number_value(v);
        return 0;
    case VT_PT_INT: {
        /* 1.0 is the integer 1 (JSON has one number type; many encoders
         * write whole floats with a fraction); 1.5 is not an integer. */
        json_int_t x;
        if (json_is_integer(v)) {
            x = json_integer_value(v);
        } else if (json_is_real(v)) {
            double dv = json_real_value(v);
            if (!(dv >= -1e9 && dv <= 1e9) || dv != floor(dv)) {
                snprintf(msg, cap, "params.%s: expected an integer, got %g", d->key, dv);
                return -1;
            }
            x = (json_int_t)dv;
        } else {
            break;
        }
        if (x < -1000000000 || x > 1000000000) {
            snprintf(msg, cap, "params.%s: integer out of range (got %lld)", d->key,
                     (long long)x);
            return -1;
        }
        *(int *)(void *)field = (int)x;
        return 0;
    }
    case VT_PT_BOOL:
        if (!json_is_boolean(v))
            break;
        *(bool *)(void *)field = json_is_true(v);
        return 0;
    case VT_PT_ENUM:
        if (!json_is_string(v))
            break;
        for (int i = 0; d->enum_names[i]; i++)
            if (strcmp(d->enum_names[i], json_string_value(v)) == 0) {
                *(int *)(void *)field = i;
                return 0;
            }
        snprintf(msg, cap, "params.%s: must be one of", d->key);
        for (int i = 0; d->enum_names[i]; i++) {
            size_t n = strlen(msg);
            snprintf(msg + n, cap - n, "%s '%s'", i ? "," : "", d->enum_names[i]);
        }
        return -1;
    case VT_PT_STAGES: {
        if (!json_is_array(v))
            break;
        size_t n = json_array_size(v);
        if (n > VT_MAX_STAGES) {
            snprintf(msg, cap, "params.%s: at most %d stages (got %zu)", d->key,
                     VT_MAX_STAGES, n);
            return -1;
        }
        for (size_t i = 0; i < n; i++) {
            const json_t *e = json_array_get(v, i);
            if (!json_is_number(e)) {
                snprintf(msg, cap, "params.%s[%zu]: expected a number, got %s", d->key, i,
                         type_name(e));
                return -1;
            }
            p->stages[i] = json_number_value(e);
        }
        p->nstages = (int)n;
        return 0;
    }
    }
    static const char *const want[] = {"a number", "an integer", "a boolean", "a string",
                                       "an array of numbers"};
    snprintf(msg, cap, "params.%s: expected %s, got %s", d->key, want[d->type],
             type_name(v));
    return -1;
}

int srv_params_from_json(const json_t *obj, struct vt_params *p, char *msg, size_t cap)
{
    if (!obj)
        return 0;
    if (!json_is_object(obj)) {
        snprintf(msg, cap, "params: expected an object, got %s", type_name(obj));
        return -1;
    }
    const char *key;
    const json_t *v;
    json_object_foreach((json_t *)obj, key, v)
    {
        const struct vt_param_desc *d = vt_params_find(key);
        if (!d) {
            snprintf(msg, cap, "params.%.100s: unknown parameter", key);
            return -1;
        }
        if (set_one(d, v, p, msg, cap) != 0)
            return -1;
    }
    return 0;
}

json_t *srv_params_to_json(const struct vt_params *p)
{
    json_t *o = json_object();
    if (!o)
        return NULL;
    for (size_t i = 0; i < VT_NPARAMS; i++) {
        const struct vt_param_desc *d = &VT_PARAMS[i];
        const char *field = (const char *)p + d->offset;
        json_t *v = NULL;
        switch (d->type) {
        case VT_PT_DOUBLE:
            v = json_real(*(const double *)(const void *)field);
            break;
        case VT_PT_INT:
            v = json_integer(*(const int *)(const void *)field);
            break;
        case VT_PT_BOOL:
            v = json_boolean(*(const bool *)(const void *)field);
            break;
        case VT_PT_ENUM: {
            int k = *(const int *)(const void *)field, n = 0;
            while (d->enum_names[n])
                n++;
            v = k >= 0 && k < n ? json_string(d->enum_names[k]) : json_integer(k);
            break;
        }
        case VT_PT_STAGES:
            v = json_array();
            for (int s = 0; v && s < p->nstages; s++)
                json_array_append_new(v, json_real(p->stages[s]));
            break;
        }
        if (!v || json_object_set_new(o, d->key, v) != 0) {
            json_decref(o);
            return NULL;
        }
    }
    return o;
}

/* JSON has no NaN or infinity: a statistic that is not finite (an empty
 * mesh's mean) is reported as null. */
static json_t *num(double x)
{
    return isfinite(x) ? json_real(x) : json_null();
}

static json_t *hist(const int64_t *h)
{
    json_t *a = json_array();
    for (int i = 0; a && i < VT_HIST_BINS; i++)
        json_array_append_new(a, json_integer(h[i]));
    return a;
}

json_t *srv_stats_to_json(const struct vt_stats *st)
{
    json_t *j = json_pack(
        "{sI sI sI s{so so so so so so so} s{so so so} s{so so so sI}"
        " s{sI sI sI sI} so si si si ss so}",
        "vertices", (json_int_t)st->nv, "tets", (json_int_t)st->nt, "edges",
        (json_int_t)st->n_edges, "edge_length", "mean", num(st->len_mean), "std",
        num(st->len_std), "min", num(st->len_min), "max", num(st->len_max), "in_band",
        num(st->len_in_band), "histogram_max", num(st->len_hist_max), "histogram",
        hist(st->len_hist), "quality", "min", num(st->q_min), "mean", num(st->q_mean),
        "histogram", hist(st->q_hist), "nonconformity", "mean", num(st->nc_mean),
        "median", num(st->nc_median), "max", num(st->nc_max), "infinite",
        (json_int_t)st->nc_infinite, "operations", "splits", (json_int_t)st->n_split,
        "collapses", (json_int_t)st->n_collapse, "swaps", (json_int_t)st->n_swap, "moves",
        (json_int_t)st->n_move, "elapsed_s", num(st->elapsed_s), "stage", st->stage,
        "nstages", st->nstages, "iteration", st->iteration, "phase",
        vt_phase_name(st->phase), "progress", num(st->progress));
    if (j && st->telm > 0)
        json_object_set_new(j, "telm", num(st->telm));
    if (j && st->n_stage_telms > 1) {
        json_t *a = json_array();
        for (int s = 0; a && s < st->n_stage_telms; s++)
            json_array_append_new(a, num(st->stage_telms[s]));
        json_object_set_new(j, "stage_telms", a);
    }
    if (j && st->predicted_tets > 0)
        json_object_set_new(j, "predicted_tets",
                            json_integer((json_int_t)llround(st->predicted_tets)));
    return j;
}
