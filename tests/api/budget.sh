#!/bin/sh
# Element budgets over HTTP: a job naming target_tets lands within 10% of
# its count and reports the TELM it chose and the count it predicted, and
# its mesh is the CLI's for the same parameters, bit for bit (a staged
# one's also that of the stage TELMs it reports, given back); the
# Hessian spectra an upload stores are what job creation reads (the voxels
# are not touched: a job is created even once the volume file is gone), and
# a volume whose spectra are missing gets them rebuilt once; a target the
# memory limit refuses is a 422 with the estimate.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
start_daemon --workers 1 --max-job-memory-mb 64 || exit 1
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"

phantom "$TMP/s.nii.gz" 40
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
check spectra_stored [ -s "$TMP/var/volumes/$VOL.spectrum1" ] && [ -s "$TMP/var/volumes/$VOL.spectrum2" ]

req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":6000}}"
check target_job_201 [ "$CODE" = 201 ]
JOB=$(jget id)
TELM=$(jget params.telm)
check target_telm_chosen $PY -c "t = float('$TELM'); assert 2 < t < 20, t"
wait_status "$JOB" succeeded 600 "$TA"
check target_job_succeeded [ "$(jget status)" = succeeded ]
cp "$TMP/body" "$TMP/job.json"
check target_count_within_10pct $PY - "$TMP/job.json" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1]))
s = d['stats']
print('# target 6000: %d tets, TELM %.4g, predicted %d' % (s['tets'], s['telm'], s['predicted_tets']))
assert abs(s['tets'] / 6000 - 1) <= 0.10, s['tets']
assert s['predicted_tets'] == 6000, s
assert s['telm'] > 0, s
PYEOF
req GET "/v1/jobs/$JOB/outputs/stats.json" -H "$AA"
check target_stats_json [ "$CODE" = 200 ] && [ "$(jget predicted_tets)" = 6000 ]
# the same parameters give the same mesh over HTTP as in the CLI, bit for
# bit: the worker solves the TELM again from the job as stored (its TELM
# and its automatic sizes resolved), and the CLI settles its parameters the
# same way first (vt_estimate_settle), since a solve from another start
# lands up to 1e-12 away (on the 352x352x70 trunk, isotropic at 30,000, a
# solve 1e-6 off gave 27,999 tets against 31,414; on this small trunk at
# 3,000 the CLI's TELM was 1.5e-12 off the job's before the CLI settled,
# and another mesh)
same_mesh() { # NAME VOLUME-ID VOLUME-FILE PARAMS CLI-FLAGS...
    _n=$1 _v=$2 _f=$3 _p=$4
    shift 4
    req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$_v\",\"params\":$_p}"
    _j=$(jget id)
    wait_status "$_j" succeeded 600 "$TA"
    req GET "/v1/jobs/$_j/outputs/mesh.vtu" -H "$AA"
    cp "$TMP/body" "$TMP/job.vtu"
    "$VT" mesh "$_f" -o "$TMP/cli.vtu" --quiet "$@"
    check "$_n" [ "$CODE" = 200 ] && cmp -s "$TMP/job.vtu" "$TMP/cli.vtu"
}
"$VT" phantom trunk -o "$TMP/t.nii.gz" --dims 88,88,18 --spacing 4,4,12 >/dev/null
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/t.nii.gz"
TVOL=$(jget id)
same_mesh target_job_is_cli_mesh "$VOL" "$TMP/s.nii.gz" '{"target_tets":6000}' --target-tets 6000
same_mesh iso_target_job_is_cli_mesh "$TVOL" "$TMP/t.nii.gz" '{"target_tets":4000,"iso":true}' \
    --target-tets 4000 --iso
same_mesh corrected_target_job_is_cli_mesh "$TVOL" "$TMP/t.nii.gz" '{"target_tets":3000}' \
    --target-tets 3000
# a staged target whose last stage a correction reran: the first stage ran
# at the first TELM solved, the last at the corrected one, so telm alone
# does not give the mesh back; the stage_telms reported, given back as
# stages, do
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":6000,\"first_stage\":0.6,\"metric_source\":\"mesh\"}}"
SJ=$(jget id)
wait_status "$SJ" succeeded 600 "$TA"
cp "$TMP/body" "$TMP/staged.json"
STAGES=$($PY - "$TMP/staged.json" <<'PYEOF'
import json, sys
s = json.load(open(sys.argv[1]))['stats']
t = s['stage_telms']
assert len(t) == 2 and t[1] == s['telm'], s
# corrected: the first stage is not at 0.6 of the final TELM
assert abs(t[0] / (0.6 * s['telm']) - 1) > 1e-3, s
print(','.join(repr(x) for x in t))
PYEOF
)
check staged_target_reports_stage_telms [ -n "$STAGES" ]
req GET "/v1/jobs/$SJ/outputs/mesh.vtu" -H "$AA"
cp "$TMP/body" "$TMP/staged.vtu"
"$VT" mesh "$TMP/s.nii.gz" -o "$TMP/stages.vtu" --quiet --stages "$STAGES" --metric-source mesh
check staged_target_stage_telms_give_its_mesh cmp -s "$TMP/staged.vtu" "$TMP/stages.vtu"

# creation reads the spectra, not the volume: with the voxels moved away a
# job is still created (and its worker then fails cleanly, saying so)
mv "$TMP/var/volumes/$VOL.nii.gz" "$TMP/away.nii.gz"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":6}}"
check create_without_voxels [ "$CODE" = 201 ]
J2=$(jget id)
wait_status "$J2" failed 120 "$TA"
check missing_voxels_fail_cleanly [ "$(jget status)" = failed ] && jget error | grep -q "reading the volume"
mv "$TMP/away.nii.gz" "$TMP/var/volumes/$VOL.nii.gz"
# missing spectra (a volume of an older version): rebuilt once, then read
rm -f "$TMP/var/volumes/$VOL.spectrum1"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":7}}"
check create_rebuilds_spectrum [ "$CODE" = 201 ] && [ -s "$TMP/var/volumes/$VOL.spectrum1" ]
# a corrupt one too
printf 'garbage' >"$TMP/var/volumes/$VOL.spectrum2"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":7,\"hessian_rings\":2}}"
check create_replaces_corrupt_spectrum [ "$CODE" = 201 ] && [ "$(wc -c <"$TMP/var/volumes/$VOL.spectrum2")" -gt 100 ]

# a budget the memory limit refuses: 422 with the estimate
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":400000}}"
check target_too_large_422 [ "$CODE" = 422 ] && is_problem && detail_has "lower target_tets" &&
    $PY -c "
import json; d = json.load(open('$TMP/body'))
assert abs(d['estimate']['expected_tets'] / 4e5 - 1) < 0.02, d"
# one no TELM reaches (hmin, one voxel, bounds the count): 422 naming the nearest
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":50000000}}"
check target_unreachable_422 [ "$CODE" = 422 ] && is_problem && detail_has "out of reach" &&
    $PY -c "
import json; d = json.load(open('$TMP/body'))
assert 1e4 < d['estimate']['expected_tets'] < 5e7, d"

# deleting the volume removes its spectra
for j in $(curl -s -H "$AA" "$URL/v1/jobs?limit=100" | $PY -c "import json,sys; print(' '.join(i['id'] for i in json.load(sys.stdin)['items']))"); do
    wait_status "$j" any 300 "$TA" >/dev/null
    curl -s -o /dev/null -X DELETE -H "$AA" "$URL/v1/jobs/$j"
done
req DELETE "/v1/volumes/$VOL" -H "$AA"
check volume_delete_removes_spectra [ "$CODE" = 204 ] && [ ! -e "$TMP/var/volumes/$VOL.spectrum1" ] && [ ! -e "$TMP/var/volumes/$VOL.spectrum2" ]

stop_daemon
check sigterm_exit_0 [ "$DRC" = 0 ]
check sanitizers_clean sanitizer_clean
finish
