/* The routes the web dashboard needs beyond the job API (api/http.h):
 *
 *   GET /, GET /ui/{name}          the single-page application (api/ui.c),
 *                                  embedded in the binary at build time
 *   GET /v1/params                 the parameter table (api/params.c)
 *   GET /v1/jobs/{id}/preview.png  a slice of a succeeded job's mesh over
 *                                  its volume (api/preview.c)
 *   GET /v1/jobs/{id}/surface.bin  the boundary triangles of the mesh, or of
 *                                  the part on one side of a plane, with the
 *                                  quality and non-conformity of each
 *                                  (api/preview.c; layout below)
 *
 * The static files need no token (they hold no data); everything under /v1
 * is token-scoped like the other job routes: another token's job is 404.
 *
 * surface.bin, little endian, every section 4-byte aligned:
 *
 *   offset  size       field
 *   0       4          magic "VTS1"
 *   4       4          u32 nv     vertices of the triangles
 *   8       4          u32 ntri   triangles
 *   12      4          u32 nt     tets in the mesh
 *   16      4          u32 nkept  tets on the kept side of the clip plane
 *   20      12         f32 box[3] extent of the mesh's box, mm (box from 0)
 *   32      12 nv      f32 xyz[3 nv], mm, the box's frame
 *   ...     12 ntri    u32 tri[3 ntri], counter-clockwise seen from outside
 *   ...     4 ntri     f32 quality of the tet behind each triangle
 *   ...     4 ntri     f32 non-conformity of the tet behind each triangle
 */
#ifndef API_UI_H
#define API_UI_H

#include "http.h"

enum MHD_Result api_ui_index(struct api_req *r);
enum MHD_Result api_ui_asset(struct api_req *r);
enum MHD_Result api_params_list(struct api_req *r);
enum MHD_Result api_preview_png(struct api_req *r);
enum MHD_Result api_surface_bin(struct api_req *r);

/* The Content-Security-Policy of every dashboard file. */
#define API_UI_CSP                                                                       \
    "default-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"

#endif
