#!/bin/sh
# The caller's own ids and labels (issue 20, item 2), against the real
# daemon with curl:
#   - an upload's ?external_id= and ?label=KEY:VALUE (repeatable; a NIfTI
#     file or a zipped DICOM series), a job's external_id and labels, shown
#     in their documents;
#   - external_id unique per token (409 external-id-taken naming the first,
#     with existing_id and existing), free for another token and between a
#     volume and a job; an Idempotency-Key replay is not a conflict;
#   - the filters ?external_id=, ?volume_id=, ?label= (repeated: AND) on
#     GET /v1/jobs and GET /v1/volumes, with status, paging and the ETag,
#     scoped to the token;
#   - none of the values reaches the log (the daemon runs at debug level,
#     and some requests are refused on purpose);
#   - the OpenAPI document describes the fields and parameters.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
TB=$(new_token bob)
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"
ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 300 "$TMP/body")"; fi
}
# Distinctive values, to look for in the log afterwards.
EXT_V="PSEUDO-ACC-7731x"
EXT_J="PSEUDO-JOB-4410q"
SITE="north-wing-zeta"
STUDY="trial%20kappa%3A9" # "trial kappa:9" (a value may hold ':' and spaces)
start_daemon --workers 1 --log-level debug || exit 1
phantom "$TMP/s.nii.gz" 10
up() { req POST "/v1/volumes$1" -H "$2" -H "$OCT" --data-binary @"$TMP/s.nii.gz"; }

# ---- volumes ----
up "?external_id=$EXT_V&label=site:$SITE&label=study:$STUDY" "$AA"
V1=$(jget id)
ok volume_meta_in_document '[ "$CODE" = 201 ] && [ "$(jget external_id)" = "$EXT_V" ] &&
    [ "$(jget labels.site)" = "$SITE" ] && [ "$(jget labels.study)" = "trial kappa:9" ] &&
    [ "$(jget expires)" = null ]'
req GET "/v1/volumes/$V1" -H "$AA"
ok volume_meta_stored '[ "$(jget external_id)" = "$EXT_V" ] && [ "$(jget labels.site)" = "$SITE" ]'
up "?external_id=$EXT_V" "$AA"
ok volume_external_id_taken '[ "$CODE" = 409 ] && is_problem &&
    [ "$(jget type)" = urn:voxtet:problem:external-id-taken ] &&
    [ "$(jget existing_id)" = "$V1" ] && [ "$(jget existing)" = "/v1/volumes/$V1" ] &&
    detail_has "$V1"'
up "?external_id=$EXT_V&label=site:$SITE" "$AB"
VB=$(jget id)
check volume_external_id_per_token [ "$CODE" = 201 ]
up "?label=site:south" "$AA"
V2=$(jget id)
up "" "$AA"
V3=$(jget id)
ok volume_without_meta '[ "$CODE" = 201 ] && [ "$(jget external_id)" = null ] && [ "$(jget labels)" = "{}" ]'
up "?external_id=has%20space" "$AA"
ok volume_bad_external_id_refused '[ "$CODE" = 400 ] && is_problem && detail_has "external_id: 1 to 128"'

ids() { $PY -c 'import json,sys; print(" ".join(i["id"] for i in json.load(open(sys.argv[1]))["items"]))' "$TMP/body"; }
req GET "/v1/volumes?external_id=$EXT_V" -H "$AA"
ok volume_filter_external_id '[ "$CODE" = 200 ] && [ "$(ids)" = "$V1" ]'
req GET "/v1/volumes?label=site:$SITE" -H "$AA"
ok volume_filter_label '[ "$(ids)" = "$V1" ]'
req GET "/v1/volumes?label=site:$SITE&label=study:$STUDY" -H "$AA"
ok volume_filter_labels_and '[ "$(ids)" = "$V1" ]'
req GET "/v1/volumes?label=site:$SITE&label=study:other" -H "$AA"
ok volume_filter_labels_and_none '[ "$CODE" = 200 ] && [ "$(ids)" = "" ]'
req GET "/v1/volumes?label=site:$SITE" -H "$AB"
ok volume_filter_token_scoped '[ "$(ids)" = "$VB" ]'
req GET "/v1/volumes?limit=2" -H "$AA"
ok volume_list_all '[ "$(ids)" = "$V3 $V2" ] && [ "$(jget next_cursor)" = "$V2" ]'

# a DICOM series takes them the same way (tests/cli/dicom_make.py)
"$VT" phantom sphere -o "$TMP/d.nii.gz" --n 12 >/dev/null 2>&1 &&
    $PY "$(dirname "$0")/../cli/dicom_make.py" "$TMP/d.nii.gz" "$TMP/dcm" axial &&
    (cd "$TMP/dcm/dcm" && $PY -c 'import os, sys, zipfile
with zipfile.ZipFile(sys.argv[1], "w") as z:
    for f in sorted(os.listdir(".")):
        z.write(f)' "$TMP/series.zip") || fail dicom_series_made
dcm() { req POST "/v1/volumes$1" -H "$AA" -H "Content-Type: application/zip" --data-binary @"$TMP/series.zip"; }
dcm "?external_id=DCM-$EXT_V&label=site:$SITE"
VD1=$(jget id)
ok dicom_volume_meta '[ "$CODE" = 201 ] && [ "$(jget source)" = dicom ] &&
    [ "$(jget external_id)" = "DCM-$EXT_V" ] && [ "$(jget labels.site)" = "$SITE" ]'
dcm "?external_id=DCM-$EXT_V"
ok dicom_external_id_taken '[ "$CODE" = 409 ] && [ "$(jget existing_id)" = "$VD1" ]'
req DELETE "/v1/volumes/$VD1" -H "$AA"
check dicom_volume_deleted [ "$CODE" = 204 ]

# ---- jobs ----
job() { req POST /v1/jobs -H "$1" -H "$JS" -d "$2"; }
LBL="\"labels\":{\"site\":\"$SITE\",\"arm\":\"b\"}"
job "$AA" "{\"volume_id\":\"$V1\",\"external_id\":\"$EXT_J\",$LBL,\"params\":{\"telm\":8}}"
J1=$(jget id)
ok job_meta_in_document '[ "$CODE" = 201 ] && [ "$(jget external_id)" = "$EXT_J" ] &&
    [ "$(jget labels.site)" = "$SITE" ] && [ "$(jget labels.arm)" = b ] &&
    [ "$(jget expires)" = null ] && [ "$(jget retain_days)" = null ]'
job "$AA" "{\"volume_id\":\"$V2\",\"external_id\":\"$EXT_J\"}"
ok job_external_id_taken '[ "$CODE" = 409 ] && is_problem && [ "$(jget existing_id)" = "$J1" ] &&
    [ "$(jget existing)" = "/v1/jobs/$J1" ]'
job "$AB" "{\"volume_id\":\"$VB\",\"external_id\":\"$EXT_J\",$LBL}"
JB=$(jget id)
check job_external_id_per_token [ "$CODE" = 201 ]
job "$AA" "{\"volume_id\":\"$V1\",\"external_id\":\"$EXT_V\"}"
J2=$(jget id)
check job_external_id_apart_from_volumes [ "$CODE" = 201 ]
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: t-1" \
    -d "{\"volume_id\":\"$V2\",\"external_id\":\"idem-1\",\"labels\":{\"arm\":\"b\"}}"
J3=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: t-1" \
    -d "{\"labels\":{\"arm\":\"b\"},\"external_id\":\"idem-1\",\"volume_id\":\"$V2\"}"
ok job_replay_not_a_conflict '[ "$CODE" = 200 ] && [ "$(jget id)" = "$J3" ]'
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: t-1" \
    -d "{\"volume_id\":\"$V2\",\"external_id\":\"idem-1\",\"labels\":{\"arm\":\"c\"}}"
ok job_replay_other_labels_refused '[ "$CODE" = 422 ] && is_problem'
job "$AA" "{\"volume_id\":\"$V3\",\"labels\":{\"site\":\"$SITE\"}}"
J4=$(jget id)
job "$AA" "{\"volume_id\":\"$V3\",\"external_id\":null,\"labels\":null,\"retain_days\":null}"
ok job_nulls_mean_none '[ "$CODE" = 201 ] && [ "$(jget external_id)" = null ] && [ "$(jget labels)" = "{}" ] &&
    [ "$(jget retain_days)" = null ]'
job "$AA" "{\"volume_id\":\"$V1\",\"external_id\":\"bad value $EXT_J\"}"
ok job_bad_external_id_refused '[ "$CODE" = 400 ] && is_problem && ! grep -q "$EXT_J" "$TMP/body"'

req GET "/v1/jobs?external_id=$EXT_J" -H "$AA"
ok job_filter_external_id '[ "$CODE" = 200 ] && [ "$(ids)" = "$J1" ]'
req GET "/v1/jobs?volume_id=$V1" -H "$AA"
ok job_filter_volume_id '[ "$(ids)" = "$J2 $J1" ]'
req GET "/v1/jobs?volume_id=$(echo "$V1" | tr a-f A-F)" -H "$AA"
ok job_filter_volume_id_any_case '[ "$(ids)" = "$J2 $J1" ]'
req GET "/v1/jobs?label=site:$SITE" -H "$AA"
ok job_filter_label '[ "$(ids)" = "$J4 $J1" ]'
req GET "/v1/jobs?label=site:$SITE&label=arm:b" -H "$AA"
ok job_filter_labels_and '[ "$(ids)" = "$J1" ]'
req GET "/v1/jobs?label=arm:b&volume_id=$V2" -H "$AA"
ok job_filter_label_and_volume '[ "$(ids)" = "$J3" ]'
req GET "/v1/jobs?label=site:$SITE" -H "$AB"
ok job_filter_token_scoped '[ "$(ids)" = "$JB" ]'
req GET "/v1/jobs?volume_id=$VB" -H "$AA"
ok job_filter_other_tokens_volume '[ "$CODE" = 200 ] && [ "$(ids)" = "" ]'
# paging under a filter: one item a page, the cursor keeps the filter's rows
req GET "/v1/jobs?label=site:$SITE&limit=1" -H "$AA"
P1=$(ids)
C=$(jget next_cursor)
req GET "/v1/jobs?label=site:$SITE&limit=1&cursor=$C" -H "$AA"
P2=$(ids)
C2=$(jget next_cursor)
req GET "/v1/jobs?label=site:$SITE&limit=1&cursor=$C2" -H "$AA"
ok job_filter_paging '[ "$P1 $P2" = "$J4 $J1" ] && [ "$(ids)" = "" ] && [ "$(jget next_cursor)" = null ]'
# one worker, first in first out: once J4 has succeeded, every job before it has
wait_status "$J4" succeeded 120 "$TA"
req GET "/v1/jobs?label=site:$SITE&status=succeeded" -H "$AA"
ok job_filter_with_status '[ "$(ids)" = "$J4 $J1" ]'
req GET "/v1/jobs?label=site:$SITE&status=queued" -H "$AA"
ok job_filter_with_status_none '[ "$CODE" = 200 ] && [ "$(ids)" = "" ]'
req GET "/v1/jobs?external_id=$EXT_J" -H "$AA"
ET=$(header ETag)
req GET "/v1/jobs?external_id=$EXT_J" -H "$AA" -H "If-None-Match: $ET"
check job_filter_etag_304 [ "$CODE" = 304 ]
req GET "/v1/jobs?external_id=$EXT_J&external_id=x" -H "$AA"
ok job_filter_external_id_once '[ "$CODE" = 400 ] && detail_has "external_id: given more than once"'
req GET "/v1/jobs?label=site:a&label=site:b" -H "$AA"
ok job_filter_label_key_once '[ "$CODE" = 400 ] && detail_has "given twice"'
req GET "/v1/jobs?label=nocolon" -H "$AA"
ok job_filter_label_syntax '[ "$CODE" = 400 ] && detail_has "KEY:VALUE"'

# ---- the document ----
req GET /v1/openapi.json
$PY - "$TMP/body" <<'PYEOF' && pass openapi_describes_ids_and_labels || fail openapi_describes_ids_and_labels
import json, sys
d = json.load(open(sys.argv[1]))
def params(path, m):
    return {p["name"]: p for p in d["paths"][path][m]["parameters"]}
lj, cv, lv = params("/v1/jobs", "get"), params("/v1/volumes", "post"), params("/v1/volumes", "get")
ok = {"external_id", "volume_id", "label"} <= set(lj) and {"external_id", "label"} <= set(cv)
ok = ok and {"external_id", "label"} <= set(lv)
ok = ok and lj["label"].get("explode") is True and lj["label"]["schema"]["type"] == "array"
ok = ok and "409" in d["paths"]["/v1/jobs"]["post"]["responses"]
ok = ok and "409" in d["paths"]["/v1/volumes"]["post"]["responses"]
s = d["components"]["schemas"]
ok = ok and {"external_id", "labels", "retain_days"} <= set(s["JobRequest"]["properties"])
ok = ok and {"external_id", "labels", "expires"} <= set(s["Job"]["required"])
ok = ok and {"external_id", "labels", "expires"} <= set(s["Volume"]["required"])
ok = ok and "urn:voxtet:problem:external-id-taken" in s["Problem"]["properties"]["type"]["enum"]
sys.exit(0 if ok else 1)
PYEOF

# ---- never logged ----
req GET /healthz
stop_daemon
check tenants_clean_exit [ "$DRC" = 0 ]
check tenants_sanitizers_clean sanitizer_clean
check tenants_log_has_requests grep -q '"route":"/v1/jobs"' "$TMP/daemon.log"
for v in "$EXT_V" "$EXT_J" "$SITE" "trial kappa" "trial%20kappa" "idem-1"; do
    if grep -q -F -- "$v" "$TMP/daemon.log"; then
        fail "value_not_logged_$v" "$(grep -F -- "$v" "$TMP/daemon.log" | head -n 2)"
    else
        pass "value_not_logged_$v"
    fi
done
finish
