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
# Each output file waits 2 s (VOXTET_FAULT=slow-outputs): the job of the
# 409 check below is still running when its volume is deleted, however
# fast the phantom meshes.
VOXTET_FAULT=slow-outputs=2000 start_daemon --workers 1 --max-upload-mb 1 --max-job-memory-mb 2 --max-voxels 100000 || exit 1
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
if [ $rc -ne 0 ] && grep -q "in use by another voxtetd" "$TMP/second.log"; then pass second_daemon_refused; else fail second_daemon_refused; fi

# 401
req GET /v1/volumes
if [ "$CODE" = 401 ] && is_problem && [ -n "$(header WWW-Authenticate)" ]; then pass e401_no_token; else fail e401_no_token; fi
req GET /v1/volumes -H "Authorization: Bearer vtk_wrong"
if [ "$CODE" = 401 ] && is_problem; then pass e401_bad_token; else fail e401_bad_token; fi

# 404 / 405
req GET /v1/nothing -H "$AA"
if [ "$CODE" = 404 ] && is_problem; then pass e404_route; else fail e404_route; fi
req GET /v1/jobs/00000000-0000-4000-8000-000000000000 -H "$AA"
if [ "$CODE" = 404 ] && is_problem; then pass e404_job; else fail e404_job; fi
req GET /v1/jobs/not-a-uuid -H "$AA"
if [ "$CODE" = 404 ] && is_problem; then pass e404_malformed_id; else fail e404_malformed_id; fi
req PUT /v1/jobs -H "$AA"
if [ "$CODE" = 405 ] && is_problem && header Allow | grep -q POST; then pass e405; else fail e405; fi

# 415, 413, 422 on uploads
phantom "$TMP/s.nii.gz" 16
req POST /v1/volumes -H "$AA" -H "Content-Type: text/plain" --data-binary @"$TMP/s.nii.gz"
if [ "$CODE" = 415 ] && is_problem && detail_has application/octet-stream; then pass e415_upload; else fail e415_upload; fi
# A gzip magic first, so the size limit (not the header check) decides.
{ printf '\037\213'; head -c 1100000 /dev/zero; } >"$TMP/big"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/big"
if [ "$CODE" = 413 ] && is_problem && detail_has "1 MiB"; then pass e413_upload_length; else fail e413_upload_length; fi
# Without Content-Length (chunked) the limit is enforced while streaming.
req POST /v1/volumes -H "$AA" -H "$OCT" -H "Transfer-Encoding: chunked" --data-binary @"$TMP/big"
if [ "$CODE" = 413 ] && is_problem; then pass e413_upload_chunked; else fail e413_upload_chunked; fi
ls "$TMP/var/tmp" | grep -q . && fail upload_tmp_cleaned || pass upload_tmp_cleaned
printf 'GARBAGE GARBAGE GARBAGE' >"$TMP/junk"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/junk"
if [ "$CODE" = 422 ] && is_problem && detail_has sizeof_hdr; then pass e422_not_nifti; else fail e422_not_nifti; fi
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
if [ "$CODE" = 422 ] && is_problem && detail_has "dim" &&
    ! detail_has "$TMP"; then pass e422_bad_header_reason; else fail e422_bad_header_reason; fi
cp "$TMP/body" "$TMP/bad_reason.json"

# A plain header announcing 100^3 voxels (> --max-voxels 100000) is refused
# as soon as the header has arrived.
$PY - "$TMP/huge.nii" <<'PYEOF'
import struct, sys
h = bytearray(352)
struct.pack_into('<i', h, 0, 348)
struct.pack_into('<8h', h, 40, 3, 100, 100, 100, 1, 1, 1, 1)
struct.pack_into('<hh', h, 70, 16, 32)
struct.pack_into('<8f', h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
struct.pack_into('<f', h, 108, 352.0)
h[344:348] = b'n+1\0'
open(sys.argv[1], 'wb').write(bytes(h) + b'\0' * 200000)
PYEOF
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/huge.nii"
if [ "$CODE" = 422 ] && is_problem && detail_has "1000000 voxels" && detail_has 100000; then
    pass e422_too_many_voxels_early
else
    fail e422_too_many_voxels_early "$CODE"
fi

# A valid volume for the job errors.
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
if [ "$CODE" = 201 ] && [ "$(jget dims.0)" = 16 ] &&
    [ "$(jget sha256)" = "$(sha256sum "$TMP/s.nii.gz" | cut -d' ' -f1)" ]; then pass volume_created; else fail volume_created; fi
VOL=$(jget id)

# 400s on job creation, each naming the field.
req POST /v1/jobs -H "$AA" -H "$JS" -d '{"volume_id": '
if [ "$CODE" = 400 ] && is_problem && detail_has "malformed JSON"; then pass e400_malformed_json; else fail e400_malformed_json; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telmm\":5}}"
if [ "$CODE" = 400 ] && is_problem && detail_has "params.telmm"; then pass e400_unknown_param; else fail e400_unknown_param; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":\"5\"}}"
if [ "$CODE" = 400 ] && is_problem && detail_has "params.telm" &&
    detail_has "number"; then pass e400_wrong_type; else fail e400_wrong_type; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":-1}}"
if [ "$CODE" = 400 ] && is_problem && detail_has "params.telm: must be > 0"; then pass e400_rule; else fail e400_rule; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"coarsen_len\":1.5}}"
if [ "$CODE" = 400 ] && detail_has "coarsen_len"; then pass e400_rule_coarsen; else fail e400_rule_coarsen; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"initial\":\"fine\"}}"
if [ "$CODE" = 400 ] && detail_has "params.initial" && detail_has "coarse"; then pass e400_enum; else fail e400_enum; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"colour\":1}"
if [ "$CODE" = 400 ] && detail_has "colour: unknown field"; then pass e400_unknown_field; else fail e400_unknown_field; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"stl\"]}"
if [ "$CODE" = 400 ] && detail_has "outputs[0]"; then pass e400_outputs; else fail e400_outputs; fi
req POST /v1/jobs -H "$AA" -H "Content-Type: text/plain" -d "{\"volume_id\":\"$VOL\"}"
if [ "$CODE" = 415 ] && is_problem; then pass e415_job; else fail e415_job; fi

# 422: too large for --max-job-memory-mb 2, with the estimate and limit.
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"hmax\":0.004,\"hmin\":0.001}}"
if [ "$CODE" = 422 ] && is_problem &&
    [ "$(jget limit.max_job_memory_mb)" = 2 ] && [ "$(jget estimate.peak_mb)" != null ]; then pass e422_job_too_large; else fail e422_job_too_large; fi

# Tenants: bob sees nothing of alice's.
req GET "/v1/volumes/$VOL" -H "$AB"
if [ "$CODE" = 404 ] && is_problem; then pass tenant_volume_404; else fail tenant_volume_404; fi
req POST /v1/jobs -H "$AB" -H "$JS" -d "{\"volume_id\":\"$VOL\"}"
if [ "$CODE" = 404 ] && detail_has volume_id; then pass tenant_job_on_foreign_volume_404; else fail tenant_job_on_foreign_volume_404; fi
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5}}"
if [ "$CODE" = 201 ] && [ -n "$(header Location)" ]; then pass job_created; else fail job_created; fi
JOB=$(jget id)
req GET "/v1/jobs/$JOB" -H "$AB"
check tenant_job_404 [ "$CODE" = 404 ]
req POST "/v1/jobs/$JOB/cancel" -H "$AB"
check tenant_cancel_404 [ "$CODE" = 404 ]
req DELETE "/v1/jobs/$JOB" -H "$AB"
check tenant_delete_404 [ "$CODE" = 404 ]
req GET /v1/jobs -H "$AB"
if [ "$CODE" = 200 ] && [ "$(jget items)" = "[]" ]; then pass tenant_list_empty; else fail tenant_list_empty; fi
req GET /v1/volumes -H "$AB"
check tenant_volume_list_empty [ "$(jget items)" = "[]" ]

# 409: the volume is used by a queued or running job.
req DELETE "/v1/volumes/$VOL" -H "$AA"
if [ "$CODE" = 409 ] && is_problem; then pass e409_volume_in_use; else fail e409_volume_in_use; fi
# Outputs before success: 409; unknown output: 404.
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA"
if [ "$CODE" = 409 ] || [ "$CODE" = 200 ]; then pass outputs_before_done; else fail outputs_before_done "$CODE"; fi
req GET "/v1/jobs/$JOB/outputs/passwd" -H "$AA"
check e404_output_name [ "$CODE" = 404 ]
# Bad list arguments.
req GET "/v1/jobs?status=done" -H "$AA"
if [ "$CODE" = 400 ] && detail_has status; then pass e400_list_status; else fail e400_list_status; fi
req GET "/v1/jobs?limit=0" -H "$AA"
if [ "$CODE" = 400 ] && detail_has limit; then pass e400_list_limit; else fail e400_list_limit; fi

req DELETE "/v1/jobs/$JOB" -H "$AA"
check job_deleted [ "$CODE" = 204 ]
req GET "/v1/jobs/$JOB" -H "$AA"
check job_gone [ "$CODE" = 404 ]
req DELETE "/v1/volumes/$VOL" -H "$AA"
if [ "$CODE" = 204 ] && [ ! -e "$TMP/var/volumes/$VOL.nii.gz" ]; then pass volume_deleted; else fail volume_deleted; fi

req GET /metrics
if [ "$CODE" = 200 ] && grep -q 'voxtet_jobs{status="queued"}' "$TMP/body" &&
    grep -q 'voxtet_queue_depth' "$TMP/body" &&
    grep -q 'voxtet_http_requests_total{method="POST",route="/v1/volumes",code="413"} 2' "$TMP/body" &&
    grep -q 'voxtet_job_duration_seconds_bucket' "$TMP/body" &&
    grep -q 'voxtet_lease_reclaims_total' "$TMP/body"; then pass metrics; else fail metrics; fi

# Patient data: the NIfTI text fields of an upload appear nowhere.
$PY - "$TMP/named.nii" <<'PYEOF'
import struct, sys
n = 8
h = bytearray(348)
struct.pack_into('<i', h, 0, 348)
struct.pack_into('<8h', h, 40, 3, n, n, n, 1, 1, 1, 1)
struct.pack_into('<hh', h, 70, 16, 32)
struct.pack_into('<8f', h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
struct.pack_into('<ff', h, 108, 352.0, 1.0)
h[148:148 + 20] = b'DOE^JANE 1970-01-01'
h[228:228 + 16] = b'JANE_DOE_AUX.nii'
h[328:328 + 12] = b'JANE_INTENT'
h[344:348] = b'n+1\0'
vox = b''.join(struct.pack('<f', float((i * 7) % 5)) for i in range(n ** 3))
open(sys.argv[1], 'wb').write(bytes(h) + b'\0' * 4 + vox)
PYEOF
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/named.nii"
NVOL=$(jget id)
req GET "/v1/volumes/$NVOL" -H "$AA"
if [ "$CODE" = 200 ] && ! grep -q -i -E 'jane|doe' "$TMP/body" "$TMP/daemon.log"; then
    pass no_patient_text_in_logs_or_replies
else
    fail no_patient_text_in_logs_or_replies "$CODE"
fi
req DELETE "/v1/volumes/$NVOL" -H "$AA"

# Logs: JSON lines with request ids.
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

# HTTPS with --tls-cert / --tls-key (self-signed, made here).
if command -v openssl >/dev/null &&
    openssl req -x509 -newkey rsa:2048 -nodes -keyout "$TMP/key.pem" -out "$TMP/cert.pem" \
        -days 1 -subj /CN=127.0.0.1 >/dev/null 2>&1; then
    PORT=$(free_port)
    "$VD" --listen "127.0.0.1:$PORT" --data-dir "$TMP/var" --workers 1 \
        --tls-cert "$TMP/cert.pem" --tls-key "$TMP/key.pem" >>"$TMP/daemon.log" 2>&1 &
    DPID=$!
    i=0
    until curl -sk -o /dev/null "https://127.0.0.1:$PORT/healthz" || [ $i -ge 50 ]; do
        sleep 0.1
        i=$((i + 1))
    done
    code=$(curl -sk -o /dev/null -w '%{http_code}' -H "$AA" "https://127.0.0.1:$PORT/v1/volumes")
    plain=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$PORT/healthz")
    if [ "$code" = 200 ] && [ "$plain" != 200 ]; then pass tls; else fail tls "$code $plain"; fi
    stop_daemon
    check tls_sigterm_clean sanitizer_clean
fi
finish
