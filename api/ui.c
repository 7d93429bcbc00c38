/* GET / and GET /ui/{name}: the dashboard's static files (api/ui/).
 *
 * The files are embedded in the binary at build time (the assembler's
 * .incbin, from the repository root where make runs; the Makefile makes
 * this object depend on them), so the daemon serves them wherever it is
 * installed, with no path to configure and no network: the front-end
 * libraries are the vendored copies in api/ui/vendor/ (see
 * api/ui/vendor.sh).  The names are a fixed table; anything else is 404.
 *
 * Every file goes out with the strict Content-Security-Policy of ui.h (no
 * inline script or style, nothing from another origin), nosniff, no
 * referrer, and a strong ETag computed once from the bytes, so a browser
 * revalidates with If-None-Match and gets 304.  The files hold no data and
 * need no token; the application sends the token on its /v1 requests.
 */
#include <pthread.h>
#include <string.h>

#include "ui.h"

#define UI_EMBED(sym, file)                                                              \
    __asm__(".section .rodata\n"                                                         \
            ".balign 16\n"                                                               \
            ".global api_ui_" #sym "_start\n"                                            \
            "api_ui_" #sym "_start:\n"                                                   \
            ".incbin \"" file "\"\n"                                                     \
            ".global api_ui_" #sym "_end\n"                                              \
            "api_ui_" #sym "_end:\n"                                                     \
            ".byte 0\n"                                                                  \
            ".previous\n");                                                              \
    extern const unsigned char api_ui_##sym##_start[], api_ui_##sym##_end[]

UI_EMBED(index, "api/ui/index.html");
UI_EMBED(app_js, "api/ui/app.js");
UI_EMBED(plots_js, "api/ui/plots.js");
UI_EMBED(view3d_js, "api/ui/view3d.js");
UI_EMBED(app_css, "api/ui/app.css");
UI_EMBED(icon, "api/ui/icon.svg");
UI_EMBED(uplot_js, "api/ui/vendor/uPlot.iife.min.js");
UI_EMBED(uplot_css, "api/ui/vendor/uPlot.min.css");
UI_EMBED(three_js, "api/ui/vendor/three.min.js");

struct ui_file {
    const char *name; /* under /ui/; "" is the page itself, served at / */
    const char *content_type;
    const unsigned char *start, *end;
};

#define JS "text/javascript; charset=utf-8"
#define CSS "text/css; charset=utf-8"
static const struct ui_file files[] = {
    {"", "text/html; charset=utf-8", api_ui_index_start, api_ui_index_end},
    {"app.js", JS, api_ui_app_js_start, api_ui_app_js_end},
    {"plots.js", JS, api_ui_plots_js_start, api_ui_plots_js_end},
    {"view3d.js", JS, api_ui_view3d_js_start, api_ui_view3d_js_end},
    {"app.css", CSS, api_ui_app_css_start, api_ui_app_css_end},
    {"icon.svg", "image/svg+xml", api_ui_icon_start, api_ui_icon_end},
    {"uPlot.iife.min.js", JS, api_ui_uplot_js_start, api_ui_uplot_js_end},
    {"uPlot.min.css", CSS, api_ui_uplot_css_start, api_ui_uplot_css_end},
    {"three.min.js", JS, api_ui_three_js_start, api_ui_three_js_end},
};
#define NFILES (sizeof files / sizeof files[0])

/* Written once under pthread_once, read-only afterwards. */
static char etags[NFILES][40];
static pthread_once_t etags_once = PTHREAD_ONCE_INIT;

static void compute_etags(void)
{
    for (size_t i = 0; i < NFILES; i++)
        api_etag((const char *)files[i].start, (size_t)(files[i].end - files[i].start),
                 etags[i]);
}

static enum MHD_Result serve(struct api_req *r, size_t i)
{
    pthread_once(&etags_once, compute_etags);
    const struct ui_file *f = &files[i];
    bool fresh = api_etag_match(api_header(r, "If-None-Match"), etags[i]);
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(fresh ? 0 : (size_t)(f->end - f->start),
                                        (void *)f->start, MHD_RESPMEM_PERSISTENT);
    if (!resp)
        return MHD_NO;
    if (!fresh)
        MHD_add_response_header(resp, "Content-Type", f->content_type);
    MHD_add_response_header(resp, "ETag", etags[i]);
    MHD_add_response_header(resp, "Cache-Control", "no-cache");
    MHD_add_response_header(resp, "Content-Security-Policy", API_UI_CSP);
    MHD_add_response_header(resp, "X-Content-Type-Options", "nosniff");
    MHD_add_response_header(resp, "Referrer-Policy", "no-referrer");
    MHD_add_response_header(resp, "X-Frame-Options", "DENY");
    return api_reply(r, fresh ? 304 : 200, resp);
}

enum MHD_Result api_ui_index(struct api_req *r)
{
    return serve(r, 0);
}

enum MHD_Result api_ui_asset(struct api_req *r)
{
    for (size_t i = 1; i < NFILES; i++)
        if (strcmp(files[i].name, r->arg[0]) == 0)
            return serve(r, i);
    return api_problem(r, 404, NULL, "no dashboard file of that name");
}
