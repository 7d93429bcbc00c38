#!/bin/sh
# Every error status of the API, with problem+json bodies that name the
# field and never leak paths or SQL; tenant isolation; health and metrics;
# exclusive data-directory lock; clean SIGTERM exit under the sanitizers.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice) || fail token_create
TB=$(new_token bob)
case "$TA" in vtk_*) pass token_create_prints_token ;; *) fail token_create_prints_token ;; esac
# Only the hash is stored.
if sqlite3 "$TMP/var/voxtetd.db" "SELECT hash FROM tokens" | grep -q "$TA"; then
    fail token_stored_hashed
else
    n=$(sqlite3 "$TMP/var/voxtetd.db" "SELECT count(*) FROM tokens WHERE length(hash) = 64")
    check token_stored_hashed [ "$n" = 2 ]
fi
start_daemon --workers 1 --max-upload-mb 1 --max-job-memory-mb 2 || exit 1
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
OCT="Content-Type: application/octet-stream"
JS="Content-Type: application/json"

req GET /healthz
check healthz [ "$CODE" = 200 ]
req GET /readyz
check readyz [ "$CODE" = 200 ]

# A second daemon on the same data directory is refused.
P2=$(free_port)
"$VD" --listen "127.0.0.1:$P2" --data-dir "$TMP/var" >"$TMP/second.log" 2>&1
rc=$?
check second_daemon_refused [ $rc -ne 0 ] && grep -q "in use by another voxtetd" "$TMP/second.log"

# 401
req GET /v1/volumes
check e401_no_token [ "$CODE" = 401 ] && is_problem && [ -n "$(header WWW-Authenticate)" ]
req GET /v1/volumes -H "Authorization: Bearer vtk_wrong"
check e401_bad_token [ "$CODE" = 401 ] && is_problem

# 404 / 405
req GET /v1/nothing -H "$AA"
check e404_route [ "$CODE" = 404 ] && is_problem
req GET /v1/jobs/00000000-0000-4000-8000-000000000000 -H "$AA"
check e404_job [ "$CODE" = 404 ] && is_problem
req GET /v1/jobs/not-a-uuid -H "$AA"
check e404_malformed_id [ "$CODE" = 404 ] && is_problem
req PUT /v1/jobs -H "$AA"
check e405 [ "$CODE" = 405 ] && is_problem && header Allow | grep -q POST

# 415, 413, 422 on uploads
phantom "$TMP/s.nii.gz" 16
req POST /v1/volumes -H "$AA" -H "Content-Type: text/plain" --data-binary @"$TMP/s.nii.gz"
check e415_upload [ "$CODE" = 415 ] && is_problem && detail_has application/octet-stream
# A gzip magic first, so the size limit (not the header check) decides.
{ printf '\037\213'; head -c 1100000 /dev/zero; } >"$TMP/big"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/big"
check e413_upload_length [ "$CODE" = 413 ] && is_problem && detail_has "1 MiB"
# Without Content-Length (chunked) the limit is enforced while streaming.
req POST /v1/volumes -H "$AA" -H "$OCT" -H "Transfer-Encoding: chunked" --data-binary @"$TMP/big"
check e413_upload_chunked [ "$CODE" = 413 ] && is_problem
ls "$TMP/var/tmp" | grep -q . && fail upload_tmp_cleaned || pass upload_tmp_cleaned
printf 'GARBAGE GARBAGE GARBAGE' >"$TMP/junk"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/junk"
check e422_not_nifti [ "$CODE" = 422 ] && is_problem && detail_has sizeof_hdr
# A NIfTI-1 header with dim[2] = 0: the reader's reason comes through.
$PY - "$TMP/bad.nii" <<'PYEOF'
import struct, sys
h = bytearray(352)
struct.pack_into('<i', h, 0, 348)
struct.pack_into('<8h', h, 40, 3, 4, 0, 4, 1, 1, 1, 1)
struct.pack_into('<hh', h, 70, 16, 32)
struct.pack_into('<8f', h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
struct.pack_into('<f', h, 108, 352.0)
h[344:348] = b'n+1\0'
open(sys.argv[1], 'wb').write(bytes(h) + b'\0' * 64)
PYEOF
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/bad.nii"
check e422_bad_header_reason [ "$CODE" = 422 ] && is_problem && detail_has "dim" &&
    ! detail_has "$TMP"
cp "$TMP/body" "$TMP/bad_reason.json"

# A valid volume for the job errors.
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
check volume_created [ "$CODE" = 201 ] && [ "$(jget dims.0)" = 16 ] &&
    [ "$(jget sha256)" = "$(sha256sum "$TMP/s.nii.gz" | cut -d' ' -f1)" ]
VOL=$(jget id)

# 400s on job creation, each naming the field.
req POST /v1/jobs -H "$AA" -H "$JS" -d '{"volume_id": '
check e400_malformed_json [ "$CODE" = 400 ] && is_problem && detail_has "malformed JSON"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telmm\":5}}"
check e400_unknown_param [ "$CODE" = 400 ] && is_problem && detail_has "params.telmm"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":\"5\"}}"
check e400_wrong_type [ "$CODE" = 400 ] && is_problem && detail_has "params.telm" &&
    detail_has "number"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":-1}}"
check e400_rule [ "$CODE" = 400 ] && is_problem && detail_has "params.telm: must be > 0"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"coarsen_len\":1.5}}"
check e400_rule_coarsen [ "$CODE" = 400 ] && detail_has "coarsen_len"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"initial\":\"fine\"}}"
check e400_enum [ "$CODE" = 400 ] && detail_has "params.initial" && detail_has "coarse"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"priority\":1}"
check e400_unknown_field [ "$CODE" = 400 ] && detail_has "priority"
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"stl\"]}"
check e400_outputs [ "$CODE" = 400 ] && detail_has "outputs[0]"
req POST /v1/jobs -H "$AA" -H "Content-Type: text/plain" -d "{\"volume_id\":\"$VOL\"}"
check e415_job [ "$CODE" = 415 ] && is_problem

# 422: too large for --max-job-memory-mb 2, with the estimate and limit.
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"hmax\":0.004,\"hmin\":0.001}}"
check e422_job_too_large [ "$CODE" = 422 ] && is_problem &&
    [ "$(jget limit.max_job_memory_mb)" = 2 ] && [ "$(jget estimate.peak_mb)" != null ]

# Tenants: bob sees nothing of alice's.
req GET "/v1/volumes/$VOL" -H "$AB"
check tenant_volume_404 [ "$CODE" = 404 ] && is_problem
req POST /v1/jobs -H "$AB" -H "$JS" -d "{\"volume_id\":\"$VOL\"}"
check tenant_job_on_foreign_volume_404 [ "$CODE" = 404 ] && detail_has volume_id
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5}}"
check job_created [ "$CODE" = 201 ] && [ -n "$(header Location)" ]
JOB=$(jget id)
req GET "/v1/jobs/$JOB" -H "$AB"
check tenant_job_404 [ "$CODE" = 404 ]
req POST "/v1/jobs/$JOB/cancel" -H "$AB"
check tenant_cancel_404 [ "$CODE" = 404 ]
req DELETE "/v1/jobs/$JOB" -H "$AB"
check tenant_delete_404 [ "$CODE" = 404 ]
req GET /v1/jobs -H "$AB"
check tenant_list_empty [ "$CODE" = 200 ] && [ "$(jget items)" = "[]" ]
req GET /v1/volumes -H "$AB"
check tenant_volume_list_empty [ "$(jget items)" = "[]" ]

# 409: the volume is used by a queued or running job.
req DELETE "/v1/volumes/$VOL" -H "$AA"
check e409_volume_in_use [ "$CODE" = 409 ] && is_problem
# Outputs before success: 409; unknown output: 404.
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA"
if [ "$CODE" = 409 ] || [ "$CODE" = 200 ]; then pass outputs_before_done; else fail outputs_before_done "$CODE"; fi
req GET "/v1/jobs/$JOB/outputs/passwd" -H "$AA"
check e404_output_name [ "$CODE" = 404 ]
# Bad list arguments.
req GET "/v1/jobs?status=done" -H "$AA"
check e400_list_status [ "$CODE" = 400 ] && detail_has status
req GET "/v1/jobs?limit=0" -H "$AA"
check e400_list_limit [ "$CODE" = 400 ] && detail_has limit

req DELETE "/v1/jobs/$JOB" -H "$AA"
check job_deleted [ "$CODE" = 204 ]
req GET "/v1/jobs/$JOB" -H "$AA"
check job_gone [ "$CODE" = 404 ]
req DELETE "/v1/volumes/$VOL" -H "$AA"
check volume_deleted [ "$CODE" = 204 ] && [ ! -e "$TMP/var/volumes/$VOL.nii.gz" ]

req GET /metrics
check metrics [ "$CODE" = 200 ] && grep -q 'voxtet_jobs{status="queued"}' "$TMP/body" &&
    grep -q 'voxtet_queue_depth' "$TMP/body" &&
    grep -q 'voxtet_http_requests_total{method="POST",route="/v1/volumes",code="413"} 2' "$TMP/body" &&
    grep -q 'voxtet_job_duration_seconds_bucket' "$TMP/body" &&
    grep -q 'voxtet_lease_reclaims_total' "$TMP/body"

# Logs: JSON lines with request ids, nothing from the NIfTI text fields.
check log_json_lines $PY -c "
import json, sys
n = 0
for line in open('$TMP/daemon.log'):
    if line.startswith('{'):
        d = json.loads(line); n += 1
        assert 'ts' in d and 'event' in d
        if d['event'] == 'http': assert len(d['req']) == 16
sys.exit(0 if n > 20 else 1)"

stop_daemon
check sigterm_exit_0 [ "$DRC" = 0 ]
check sanitizers_clean sanitizer_clean
finish
