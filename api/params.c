/* GET /v1/params: the job parameters as the core's descriptor table
 * (core/params.h) states them, for forms that build themselves from it:
 * each parameter's key, JSON type, default, allowed names (enumerations)
 * and its documentation line, which states the range where there is one.
 * The rules themselves stay in vt_params_validate(): a form shows the
 * refusal of POST /v1/jobs next to the field it names.
 */
#include "paramjson.h"
#include "ui.h"

static const char *type_name(enum vt_param_type t)
{
    switch (t) {
    case VT_PT_DOUBLE:
        return "number";
    case VT_PT_INT:
        return "integer";
    case VT_PT_BOOL:
        return "boolean";
    case VT_PT_ENUM:
        return "enum";
    case VT_PT_STAGES:
        return "stages";
    }
    return "unknown";
}

enum MHD_Result api_params_list(struct api_req *r)
{
    struct vt_params p;
    vt_params_default(&p);
    json_t *defaults = srv_params_to_json(&p);
    json_t *items = json_array();
    if (!defaults || !items) {
        json_decref(defaults);
        json_decref(items);
        return api_problem(r, 500, NULL, "out of memory building the reply");
    }
    for (size_t i = 0; i < VT_NPARAMS; i++) {
        const struct vt_param_desc *d = &VT_PARAMS[i];
        json_t *def = json_object_get(defaults, d->key);
        json_t *it = json_pack("{ss ss sO* ss}", "key", d->key, "type",
                               type_name(d->type), "default", def, "doc", d->doc);
        if (it && d->type == VT_PT_ENUM) {
            json_t *names = json_array();
            for (int k = 0; d->enum_names[k]; k++)
                json_array_append_new(names, json_string(d->enum_names[k]));
            json_object_set_new(it, "enum", names);
        }
        json_array_append_new(items, it);
    }
    json_decref(defaults);
    return api_reply_json(r, 200, json_pack("{so}", "items", items), NULL, NULL);
}
