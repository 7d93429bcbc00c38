#!/bin/sh
# Faults: a worker whose core call fails (VOXTET_FAULT=adapt) and one whose
# output writing fails (VOXTET_FAULT=outputs) fail their job with the reason
# and leave the daemon serving; a full data disk (a small tmpfs mounted as
# the data directory when running as root, else RLIMIT_FSIZE on the daemon)
# fails the job with "no space left", answers an upload with 507, leaves no
# temporary behind and damages nothing: once space is back the next job
# succeeds and the database passes PRAGMA integrity_check; a read-only data
# directory is refused at start with the reason.
. "$(dirname "$0")/common.inc"

MOUNTS=""
faults_cleanup() {
    [ -n "$DPID" ] && kill -9 "$DPID" 2>/dev/null && wait "$DPID" 2>/dev/null
    DPID=""
    for m in $MOUNTS; do umount "$m" 2>/dev/null; done
    cleanup
}
trap faults_cleanup EXIT
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
phantom "$TMP/s.nii.gz" 16

# ---- a failing core call ----
VOXTET_FAULT=adapt start_daemon --workers 1 || exit 1
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
J1=$(jget id)
wait_status "$J1" failed 30 "$TA"
if [ "$(jget status)" = failed ] && jget error | grep -q "internal error: injected fault"; then
    pass fault_adapt_job_failed_with_reason
else
    fail fault_adapt_job_failed_with_reason "$(jget status): $(jget error)"
fi
req GET "/v1/jobs/$J1/outputs/mesh.vtu" -H "$AA"
check fault_adapt_no_outputs [ "$CODE" = 409 ]
# The daemon is still up and the next job is taken (and fails the same way).
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
J2=$(jget id)
wait_status "$J2" failed 30 "$TA"
st2=$(jget status)
req GET /healthz
h=$CODE
req GET /v1/jobs -H "$AA"
if [ "$st2" = failed ] && [ "$h" = 200 ] && [ "$CODE" = 200 ] && kill -0 "$DPID"; then
    pass fault_adapt_daemon_keeps_serving
else
    fail fault_adapt_daemon_keeps_serving "$st2 $h $CODE"
fi
stop_daemon
check fault_adapt_clean_exit [ "$DRC" = 0 ]

# ---- failing output writing (after the first file) ----
VOXTET_FAULT=outputs start_daemon --workers 1 || exit 1
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\",\"msh\"]}"
J3=$(jget id)
wait_status "$J3" failed 60 "$TA"
if [ "$(jget status)" = failed ] && [ "$(jget error)" = "the outputs could not be written" ] &&
    [ ! -e "$TMP/var/jobs/$J3" ]; then
    pass fault_outputs_job_failed_nothing_left
else
    fail fault_outputs_job_failed_nothing_left "$(jget status): $(jget error)"
fi
req GET "/v1/jobs/$J3/outputs/mesh.vtu" -H "$AA"
check fault_outputs_not_served [ "$CODE" = 409 ]
req GET /readyz
check fault_outputs_ready [ "$CODE" = 200 ]
stop_daemon
check fault_outputs_clean_exit [ "$DRC" = 0 ]
check fault_sanitizers_clean sanitizer_clean

# ---- full disk ----
FULL="$TMP/full"
mkdir -p "$FULL"
if [ -z "$VOXTET_TEST_NO_MOUNT" ] && [ "$(id -u)" = 0 ] && mount -t tmpfs -o size=4m,mode=0700 tmpfs "$FULL" 2>/dev/null; then
    MOUNTS="$FULL"
    HOW=tmpfs
    echo "# disk full: 4 MiB tmpfs as the data directory"
else
    HOW=rlimit
    echo "# disk full: mounting not permitted here; RLIMIT_FSIZE (ulimit -f) on the daemon"
fi
TF=$("$VD" token create --name full --data-dir "$FULL")
AF="Authorization: Bearer $TF"
if [ "$HOW" = tmpfs ]; then
    start_daemon --workers 1 --data-dir "$FULL" || exit 1
else
    # 200 KiB per file (dash counts 512-byte blocks): outputs and big uploads
    # fail with EFBIG; SIGXFSZ is ignored so that write() reports it.
    PORT=$(free_port)
    URL="http://127.0.0.1:$PORT"
    (trap '' XFSZ; ulimit -f 400; exec "$VD" --listen "127.0.0.1:$PORT" --data-dir "$FULL" \
        --workers 1) >>"$TMP/daemon.log" 2>&1 &
    DPID=$!
    i=0
    until curl -s -o /dev/null "$URL/healthz" || [ $i -ge 100 ]; do sleep 0.1; i=$((i + 1)); done
fi
req POST /v1/volumes -H "$AF" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
FVOL=$(jget id)
check disk_volume_before_full [ "$CODE" = 201 ]
if [ "$HOW" = tmpfs ]; then
    # Leave about 400 KiB: room for the database, not for the outputs.
    avail=$(df -k --output=avail "$FULL" | tail -n 1 | tr -d ' ')
    dd if=/dev/zero of="$FULL/filler" bs=1k count=$((avail - 400)) 2>/dev/null
    echo "# free after the filler: $(df -k --output=avail "$FULL" | tail -n 1 | tr -d ' ') KiB"
fi
# TELM 2: outputs of a few MiB, well over what is left (the default mesh of
# this small sphere fits in 400 KiB with the current defaults).
req POST /v1/jobs -H "$AF" -H "$JS" \
    -d "{\"volume_id\":\"$FVOL\",\"params\":{\"telm\":2},\"outputs\":[\"vtu\",\"msh\",\"mesh\"]}"
JF=$(jget id)
wait_status "$JF" failed 60 "$TF"
if [ "$(jget status)" = failed ] && jget error | grep -q "no space left on the server's data disk"; then
    pass disk_full_job_failed_clearly
else
    fail disk_full_job_failed_clearly "$(jget status): $(jget error)"
fi
check disk_full_no_partial_outputs [ ! -e "$FULL/jobs/$JF" ]
# An upload that does not fit: 507 and nothing left in tmp/.
{ printf '\037\213'; head -c 900000 /dev/urandom; } >"$TMP/big.gz"
req POST /v1/volumes -H "$AF" -H "$OCT" --data-binary @"$TMP/big.gz"
if [ "$CODE" = 507 ] && is_problem && detail_has "disk is full"; then
    pass disk_full_upload_507
else
    fail disk_full_upload_507 "$CODE $(cat "$TMP/body")"
fi
ls "$FULL/tmp" | grep -q . && fail disk_full_tmp_cleaned || pass disk_full_tmp_cleaned
req GET /healthz
h=$CODE
req GET "/v1/jobs/$JF" -H "$AF"
if [ "$h" = 200 ] && [ "$CODE" = 200 ] && kill -0 "$DPID"; then pass disk_full_daemon_serving; else fail disk_full_daemon_serving; fi
# Space back: the same daemon finishes the next job, the store is intact.
rm -f "$FULL/filler"
if [ "$HOW" = rlimit ]; then
    stop_daemon
    start_daemon --workers 1 --data-dir "$FULL" || exit 1
fi
req POST /v1/jobs -H "$AF" -H "$JS" -d "{\"volume_id\":\"$FVOL\",\"outputs\":[\"vtu\"]}"
JG=$(jget id)
wait_status "$JG" succeeded 60 "$TF"
st=$(jget status)
req GET "/v1/jobs/$JG/outputs/mesh.vtu" -H "$AF"
cp "$TMP/body" "$TMP/after.vtu"
if [ "$st" = succeeded ] && [ "$CODE" = 200 ] && $PY -c "
import meshio, warnings
warnings.simplefilter('ignore')
assert len(meshio.read('$TMP/after.vtu', file_format='vtu').cells_dict['tetra']) > 0"; then
    pass disk_full_recovered_next_job_succeeds
else
    fail disk_full_recovered_next_job_succeeds "$st $CODE"
fi
stop_daemon
check disk_full_clean_exit [ "$DRC" = 0 ]
check disk_full_db_integrity [ "$(sqlite3 "$FULL/voxtetd.db" 'PRAGMA integrity_check')" = ok ]
check disk_full_sanitizers_clean sanitizer_clean

# ---- unwritable data directory ----
RO="$TMP/ro"
mkdir -p "$RO/var"
if [ "$(id -u)" = 0 ] && mount -t tmpfs -o size=1m tmpfs "$RO" 2>/dev/null; then
    MOUNTS="$MOUNTS $RO"
    mkdir "$RO/var"
    mount -o remount,ro "$RO"
    want="Read-only file system"
else
    chmod 500 "$RO/var"
    want="Permission denied"
fi
"$VD" --listen "127.0.0.1:$(free_port)" --data-dir "$RO/var" >"$TMP/ro.log" 2>&1
rc=$?
if [ $rc -ne 0 ] && grep -q "^voxtetd: data directory: .*$want" "$TMP/ro.log"; then
    pass unwritable_data_dir_refused
else
    fail unwritable_data_dir_refused "rc=$rc $(cat "$TMP/ro.log")"
fi
finish
