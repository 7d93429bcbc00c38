#!/bin/sh
# Daemon lifecycle and files (issue 19, items 14, 16, 17):
#   17  a busy port is refused before the data directory is created;
#       uppercase UUIDs are the same ids (path and volume_id)
#   16  every file the daemon writes is 0600, every directory 0700
#   14  SIGTERM with a job running: during the grace period /readyz is
#       503, a new job 503 with Retry-After, status and downloads as
#       usual, /metrics says voxtet_draining 1; then a clean exit
. "$(dirname "$0")/common.inc"

ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 200 "$TMP/body")"; fi
}

# ---- 17: busy port ----
BUSY=$(free_port)
$PY -c 'import socket,sys,time; s=socket.socket(); s.bind(("127.0.0.1", int(sys.argv[1]))); s.listen(); time.sleep(30)' "$BUSY" &
EXTRA_PIDS=$!
sleep 0.5
"$VD" --listen "127.0.0.1:$BUSY" --data-dir "$TMP/never" >"$TMP/busy.log" 2>&1
ok busy_port_refused '[ $? -ne 0 ] && grep -q "address in use" "$TMP/busy.log"'
ok busy_port_no_data_dir '[ ! -e "$TMP/never" ]'
kill "$EXTRA_PIDS" 2>/dev/null
EXTRA_PIDS=""

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"
# Each output waits 3 s: the job is still running when SIGTERM comes.
VOXTET_FAULT=slow-outputs=3000 start_daemon --workers 1 --grace-seconds 60 || exit 1
phantom "$TMP/s.nii.gz" 10
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
UVOL=$(echo "$VOL" | tr a-f A-F)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$UVOL\",\"outputs\":[\"vtu\"]}"
ok uuid_upper_volume_id '[ "$CODE" = 201 ] && [ "$(jget volume_id)" = "$VOL" ]'
J1=$(jget id)
req GET "/v1/jobs/$(echo "$J1" | tr a-f A-F)" -H "$AA"
ok uuid_upper_path '[ "$CODE" = 200 ] && [ "$(jget id)" = "$J1" ]'
req GET "/v1/volumes/$UVOL" -H "$AA"
ok uuid_upper_volume_path '[ "$CODE" = 200 ]'
wait_status "$J1" succeeded 120 "$TA" || fail lifecycle_first_job "did not succeed"

# ---- 16: file modes ----
BAD=$(find "$TMP/var" -mindepth 1 \( -type f ! -perm 0600 \) -o \( -type d ! -perm 0700 \) | head -n 5)
ok file_modes_one_rule '[ -z "$BAD" ] && [ -n "$(find "$TMP/var" -name "mesh.vtu")" ]'
[ -n "$BAD" ] && echo "# wrong modes: $BAD"

# ---- 14: drain ----
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\",\"msh\"]}"
J2=$(jget id)
wait_status "$J2" running 60 "$TA" || fail lifecycle_second_job "did not start"
kill -TERM "$DPID"
sleep 0.5
req GET /readyz
ok drain_readyz_503 '[ "$CODE" = 503 ] && is_problem'
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\"}"
ok drain_new_job_503 '[ "$CODE" = 503 ] && is_problem && [ -n "$(header Retry-After)" ]'
req GET "/v1/jobs/$J2" -H "$AA"
ok drain_status_served '[ "$CODE" = 200 ]'
req GET "/v1/jobs/$J1/outputs/mesh.vtu" -H "$AA"
ok drain_download_served '[ "$CODE" = 200 ] && [ -s "$TMP/body" ]'
req GET /metrics
ok drain_metric '[ "$CODE" = 200 ] && grep -q "^voxtet_draining 1" "$TMP/body"'
wait "$DPID"
DRC=$?
DPID=""
check drain_clean_exit [ "$DRC" = 0 ]
check lifecycle_sanitizers_clean sanitizer_clean
finish
