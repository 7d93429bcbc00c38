#!/bin/sh
# What the dashboard draws of a job, through the API: the slice preview
# (GET /v1/jobs/{id}/preview.png) and the boundary surface
# (GET /v1/jobs/{id}/surface.bin, layout in api/ui.h).  Token scope, the
# refusals (problem+json), the cache (same ETag, 304), and the surface
# checked against the job's own mesh.vtu read with meshio: a closed,
# outward surface whose enclosed volume is the volume of the kept tets, and
# whose values are the tets' quality.  Also read from a Medit-only job, and
# what is left after the volume or the job is deleted.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
TB=$(new_token bob)
# Outputs wait 1.5 s each: a job just created cannot have succeeded yet.
VOXTET_FAULT=slow-outputs=1500 start_daemon --workers 1 || exit 1
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
JS="Content-Type: application/json"

phantom "$TMP/s.nii.gz" 24
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
JOB=$(jget id)
req GET "/v1/jobs/$JOB/preview.png" -H "$AA"
if [ "$CODE" = 409 ] && is_problem && detail_has "once it has succeeded"; then pass preview_409_before_success; else fail preview_409_before_success "code $CODE"; fi
req GET "/v1/jobs/$JOB/surface.bin" -H "$AA"
if [ "$CODE" = 409 ] && is_problem; then pass surface_409_before_success; else fail surface_409_before_success "code $CODE"; fi
wait_status "$JOB" succeeded 120 "$TA" && pass job_succeeded || fail job_succeeded "$(jget status)"

bad=""
for p in preview.png surface.bin; do
    req GET "/v1/jobs/$JOB/$p"
    [ "$CODE" = 401 ] && is_problem || bad="$bad $p:no-token($CODE)"
    req GET "/v1/jobs/$JOB/$p" -H "$AB"
    [ "$CODE" = 404 ] && is_problem && detail_has "job: not found" || bad="$bad $p:other-token($CODE)"
    req GET "/v1/jobs/not-a-job/$p" -H "$AA"
    [ "$CODE" = 404 ] && is_problem || bad="$bad $p:bad-id($CODE)"
done
[ -z "$bad" ] && pass views_token_scoped || fail views_token_scoped "$bad"

bad=""
for q in "axis=w" "axis=none" "at=1.5" "at=-0.1" "at=abc" "at=" "colour=red"; do
    req GET "/v1/jobs/$JOB/preview.png?$q" -H "$AA"
    [ "$CODE" = 400 ] && is_problem || bad="$bad preview?$q($CODE)"
done
for q in "clip=w" "at=2" "at=nan"; do
    req GET "/v1/jobs/$JOB/surface.bin?$q" -H "$AA"
    [ "$CODE" = 400 ] && is_problem || bad="$bad surface?$q($CODE)"
done
[ -z "$bad" ] && pass views_bad_query_400 || fail views_bad_query_400 "$bad"
req GET "/v1/jobs/$JOB/preview.png?axis=q" -H "$AA"
detail_has "axis: must be x, y or z" && pass preview_bad_axis_detail || fail preview_bad_axis_detail "$(jget detail)"

# The preview: a PNG of the requested width, cached (same ETag, then 304).
req GET "/v1/jobs/$JOB/preview.png?axis=y&at=0.5&colour=quality" -H "$AA"
E1=$(header ETag)
if [ "$CODE" = 200 ] && [ "$(header Content-Type)" = image/png ] &&
    $PY -c 'import struct,sys; d=open(sys.argv[1],"rb").read(); sys.exit(not (d[:8]==b"\x89PNG\r\n\x1a\n" and struct.unpack(">II",d[16:24])[0]==768))' "$TMP/body"; then
    pass preview_png
else fail preview_png "code $CODE"; fi
req GET "/v1/jobs/$JOB/preview.png?axis=y&at=0.5004&colour=quality" -H "$AA"
[ "$CODE" = 200 ] && [ "$(header ETag)" = "$E1" ] && pass preview_cached_same_etag || fail preview_cached_same_etag "$E1 vs $(header ETag)"
req GET "/v1/jobs/$JOB/preview.png?axis=y&at=0.5&colour=quality" -H "$AA" -H "If-None-Match: $E1"
[ "$CODE" = 304 ] && pass preview_304 || fail preview_304 "code $CODE"
req GET "/v1/jobs/$JOB/preview.png?axis=x&at=0.2" -H "$AA"
[ "$CODE" = 200 ] && [ "$(header ETag)" != "$E1" ] && pass preview_other_slice || fail preview_other_slice "code $CODE"

req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA"
cp "$TMP/body" "$TMP/mesh.vtu"
req GET "/v1/jobs/$JOB/surface.bin?clip=none" -H "$AA"
cp "$TMP/body" "$TMP/all.bin"
req GET "/v1/jobs/$JOB/surface.bin?clip=z&at=0.5" -H "$AA"
cp "$TMP/body" "$TMP/half.bin"
[ "$(header Content-Type)" = application/octet-stream ] && pass surface_content_type || fail surface_content_type
# surface_check MESH BIN AXIS AT: layout, closed and outward, encloses the
# kept tets' volume, values are the tets' quality.
surface_check() {
    $PY - "$@" <<'PYEOF'
import struct, sys
import meshio, numpy as np
mesh, path, axis, at = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
b = open(path, 'rb').read()
assert b[:4] == b'VTS1', 'magic'
nv, ntri, nt, nkept = struct.unpack('<4I', b[4:20])
box = np.frombuffer(b, '<f4', 3, 20)
assert len(b) == 32 + 12 * nv + 20 * ntri, 'length %d for nv %d ntri %d' % (len(b), nv, ntri)
xyz = np.frombuffer(b, '<f4', 3 * nv, 32).reshape(-1, 3).astype(float)
tri = np.frombuffer(b, '<u4', 3 * ntri, 32 + 12 * nv).reshape(-1, 3)
q = np.frombuffer(b, '<f4', ntri, 32 + 12 * nv + 12 * ntri)
nc = np.frombuffer(b, '<f4', ntri, 32 + 12 * nv + 16 * ntri)
assert tri.max() < nv and len(np.unique(tri)) == nv, 'every vertex used, indices in range'
m = meshio.read(mesh)
P = m.points - m.points.min(axis=0)
T = m.cells_dict['tetra']
assert nt == len(T), 'nt %d vs %d' % (nt, len(T))
assert np.allclose(box, P.max(axis=0), rtol=1e-6), 'box'
# closed: every edge in exactly two triangles, once in each direction
edges = {}
for a, c, d in tri:
    for e in ((a, c), (c, d), (d, a)):
        edges[e] = edges.get(e, 0) + 1
assert all(v == 1 for v in edges.values()) and all((e[1], e[0]) in edges for e in edges), 'not closed'
a, c, d = xyz[tri[:, 0]], xyz[tri[:, 1]], xyz[tri[:, 2]]
enclosed = np.einsum('ij,ij->i', a, np.cross(c, d)).sum() / 6
V = np.abs(np.einsum('ij,ij->i', P[T[:, 1]] - P[T[:, 0]],
                     np.cross(P[T[:, 2]] - P[T[:, 0]], P[T[:, 3]] - P[T[:, 0]]))) / 6
if axis == 'none':
    keep = np.ones(len(T), bool)
else:
    k = 'xyz'.index(axis)
    keep = P[T][:, :, k].mean(axis=1) <= at * P[:, k].max()
assert nkept == keep.sum(), 'kept %d vs %d' % (nkept, keep.sum())
assert abs(enclosed - V[keep].sum()) < 1e-4 * V.sum(), 'enclosed %.6f vs %.6f' % (enclosed, V[keep].sum())
qual = np.sort(np.ravel(m.cell_data['quality'][0]).astype('<f4'))
i = np.clip(np.searchsorted(qual, q), 0, len(qual) - 1)
assert np.all(qual[i] == q), 'a face value that is no tet quality'
assert np.all((q > 0) & (q <= 1)) and np.all(nc[np.isfinite(nc)] >= 0), 'ranges'
print('# %s: %d vertices, %d triangles, %d of %d tets, enclosed %.4f mm^3' % (axis, nv, ntri, nkept, nt, enclosed))
PYEOF
}
surface_check "$TMP/mesh.vtu" "$TMP/all.bin" none 0 && pass surface_whole_box || fail surface_whole_box
surface_check "$TMP/mesh.vtu" "$TMP/half.bin" z 0.5 && pass surface_clipped || fail surface_clipped
req GET "/v1/jobs/$JOB/surface.bin?clip=x&at=0.3" -H "$AA"
cp "$TMP/body" "$TMP/x.bin"
surface_check "$TMP/mesh.vtu" "$TMP/x.bin" x 0.3 && pass surface_clipped_x || fail surface_clipped_x
E2=$(header ETag)
req GET "/v1/jobs/$JOB/surface.bin?clip=x&at=0.3" -H "$AA" -H "If-None-Match: $E2"
[ "$CODE" = 304 ] && pass surface_304 || fail surface_304 "code $CODE"

# The job list has an ETag too: 304 until a job changes.
req GET /v1/jobs -H "$AA"
EL=$(header ETag)
req GET /v1/jobs -H "$AA" -H "If-None-Match: $EL"
[ -n "$EL" ] && [ "$CODE" = 304 ] && pass list_304 || fail list_304 "etag '$EL' code $CODE"

# A job with only Medit output: the surface comes from mesh.mesh + .sol.
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"mesh\"]}"
JM=$(jget id)
req GET /v1/jobs -H "$AA" -H "If-None-Match: $EL"
[ "$CODE" = 200 ] && [ "$(header ETag)" != "$EL" ] && pass list_etag_changes || fail list_etag_changes "code $CODE"
wait_status "$JM" succeeded 120 "$TA"
req GET "/v1/jobs/$JM/surface.bin" -H "$AA"
cp "$TMP/body" "$TMP/m.bin"
req GET "/v1/jobs/$JOB/surface.bin" -H "$AA"
# Same volume and parameters: the same mesh, so the same surface.
[ "$CODE" = 200 ] && cmp -s "$TMP/m.bin" "$TMP/body" && pass surface_from_medit || fail surface_from_medit

# Without the volume, no preview; the surface needs only the mesh.
req DELETE "/v1/volumes/$VOL" -H "$AA"
req GET "/v1/jobs/$JOB/preview.png?axis=z&at=0.7" -H "$AA"
[ "$CODE" = 409 ] && is_problem && detail_has "volume has been deleted" && pass preview_409_volume_deleted || fail preview_409_volume_deleted "code $CODE"
req GET "/v1/jobs/$JOB/surface.bin?clip=y&at=0.5" -H "$AA"
[ "$CODE" = 200 ] && pass surface_without_volume || fail surface_without_volume "code $CODE"
req DELETE "/v1/jobs/$JOB" -H "$AA"
req GET "/v1/jobs/$JOB/surface.bin" -H "$AA"
[ "$CODE" = 404 ] && [ ! -e "$TMP/var/jobs/$JOB" ] && pass views_gone_with_job || fail views_gone_with_job "code $CODE"
check views_sanitizer_clean sanitizer_clean
finish
