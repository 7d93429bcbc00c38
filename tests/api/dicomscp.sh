#!/bin/sh
# The DICOM C-STORE receiver of the real daemon, driven by DCMTK's own
# tools: echoscu answers; an unknown calling AE title and a wrong called AE
# title are rejected; storescu sends a series from SCANNER1 (whose AE
# configuration names a parameter set): the volume appears for SCANNER1's
# token, equal to the reference NIfTI, and its job runs to success; a
# series from PACS (no parameter set) becomes a volume and no job.  More
# connections than --dicom-max-assoc are closed at once, and a connection
# that sends nothing is dropped after --dicom-assoc-seconds.  Nothing of
# the test patient is in the data directory or the log.
. "$(dirname "$0")/common.inc"
HERE=$(dirname "$0")/../cli

mkdir -p "$TMP/var"
TA=$(new_token alice)
TB=$(new_token bob)
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
cat >"$TMP/ae.json" <<EOF
{"param_sets": {"quick": {"params": {"telm": 4}, "outputs": ["vtu", "msh"]}},
 "calling_aes": {"SCANNER1": {"token": "$TA", "param_set": "quick"},
                 "PACS": {"token": "$TB"}}}
EOF
DPORT=$(free_port)
start_daemon --workers 2 --dicom-listen "127.0.0.1:$DPORT" --dicom-aet VOXTET \
    --dicom-ae-config "$TMP/ae.json" --dicom-idle-seconds 1 --dicom-max-assoc 2 \
    --dicom-assoc-seconds 4 || exit 1

"$VT" phantom sphere -o "$TMP/s.nii.gz" --n 12 >/dev/null 2>&1 || fail phantom
$PY "$HERE/dicom_make.py" "$TMP/s.nii.gz" "$TMP/obl" oblique || fail make_oblique
$PY "$HERE/dicom_make.py" "$TMP/s.nii.gz" "$TMP/ax" axial --bits 16u || fail make_axial

if echoscu -aet SCANNER1 -aec VOXTET 127.0.0.1 "$DPORT" >"$TMP/echo.out" 2>&1; then
    pass dicom_echo
else
    fail dicom_echo "$(cat "$TMP/echo.out")"
fi
if ! echoscu -aet NOBODY -aec VOXTET 127.0.0.1 "$DPORT" >"$TMP/echo.out" 2>&1 &&
    grep -q 'Calling AE Title Not Recognized' "$TMP/echo.out" &&
    grep -q 'calling AE title not allowed: NOBODY' "$TMP/daemon.log"; then
    pass dicom_unknown_calling_ae_rejected
else
    fail dicom_unknown_calling_ae_rejected "$(cat "$TMP/echo.out")"
fi
if ! echoscu -aet SCANNER1 -aec SOMEONE 127.0.0.1 "$DPORT" >"$TMP/echo.out" 2>&1 &&
    grep -q 'Called AE Title Not Recognized' "$TMP/echo.out"; then
    pass dicom_wrong_called_ae_rejected
else
    fail dicom_wrong_called_ae_rejected "$(cat "$TMP/echo.out")"
fi
if ! storescu -aet NOBODY -aec VOXTET 127.0.0.1 "$DPORT" "$TMP/ax/dcm/IM0000.dcm" \
    >"$TMP/store.out" 2>&1; then
    pass dicom_unknown_ae_cannot_store
else
    fail dicom_unknown_ae_cannot_store
fi

# wait_volumes AUTH N: until the token has N volumes (60 s)
wait_volumes() {
    _t=0
    while [ $_t -lt 600 ]; do
        req GET /v1/volumes -H "$1"
        [ "$(jget items.$(($2 - 1)).id)" != null ] && return 0
        sleep 0.1
        _t=$((_t + 1))
    done
    return 1
}

if storescu -aet SCANNER1 -aec VOXTET 127.0.0.1 "$DPORT" "$TMP/obl/dcm"/*.dcm \
    >"$TMP/store.out" 2>&1; then
    pass dicom_storescu_series
else
    fail dicom_storescu_series "$(cat "$TMP/store.out")"
fi
if wait_volumes "$AA" 1 && VA=$(jget items.0.id) &&
    $PY "$HERE/dicom_check.py" nifti "$TMP/obl/ref.nii" "$TMP/var/volumes/$VA.nii.gz" \
        >"$TMP/cmp" 2>&1; then
    pass "dicom_received_volume_equals_reference ($(cat "$TMP/cmp"))"
else
    fail dicom_received_volume_equals_reference "$(cat "$TMP/cmp" 2>/dev/null)"
fi
req GET /v1/jobs -H "$AA"
JA=$(jget items.0.id)
if [ "$(jget items.0.volume_id)" = "$VA" ] && wait_status "$JA" succeeded 300 "$TA"; then
    curl -s -H "$AA" -o "$TMP/a.vtu" "$URL/v1/jobs/$JA/outputs/mesh.vtu"
    curl -s -H "$AA" -o "$TMP/a.msh" "$URL/v1/jobs/$JA/outputs/mesh.msh"
    "$VT" mesh "$TMP/obl/ref.nii" -o "$TMP/ref.vtu" --telm 4 --quiet 2>/dev/null
    if [ -s "$TMP/a.msh" ] && $PY "$HERE/dicom_check.py" mesh "$TMP/ref.vtu" "$TMP/a.vtu" >"$TMP/cmp"; then
        pass "dicom_received_job_ran ($(cat "$TMP/cmp"))"
    else
        fail dicom_received_job_ran "$(cat "$TMP/cmp")"
    fi
else
    fail dicom_received_job_ran "job $JA: $(cat "$TMP/body")"
fi

storescu -aet PACS -aec VOXTET 127.0.0.1 "$DPORT" "$TMP/ax/dcm"/*.dcm >"$TMP/store.out" 2>&1 ||
    fail dicom_storescu_pacs "$(cat "$TMP/store.out")"
if wait_volumes "$AB" 1 && VB=$(jget items.0.id) &&
    $PY "$HERE/dicom_check.py" nifti "$TMP/ax/ref.nii" "$TMP/var/volumes/$VB.nii.gz" >/dev/null; then
    sleep 1
    req GET /v1/jobs -H "$AB"
    if [ "$(jget items.0)" = null ]; then pass dicom_pacs_volume_no_job; else fail dicom_pacs_volume_no_job "a job was queued"; fi
else
    fail dicom_pacs_volume_no_job "no volume for PACS"
fi
req GET /v1/volumes -H "$AA"
check dicom_volumes_by_token [ "$(jget items.1)" = null ]

# Limits: two silent connections take both association slots; a third is
# closed at once; the silent ones are dropped after the timeout (4 s).
if $PY - "$DPORT" <<'PYEOF'; then
import socket, sys, time
port = int(sys.argv[1])
a = [socket.create_connection(("127.0.0.1", port)) for _ in range(2)]
time.sleep(0.5)
c = socket.create_connection(("127.0.0.1", port))
c.settimeout(3)
t = time.time()
assert c.recv(1) == b"", "third connection not closed"
assert time.time() - t < 3
for s in a:
    s.settimeout(30)
    t = time.time()
    try:
        s.sendall(b"")
        data = s.recv(100)
    except ConnectionResetError:
        data = b""
    # DCMTK answers a silent peer with an abort (A-ABORT PDU, type 7) or
    # just closes; either way within the timeout plus a margin
    assert data == b"" or data[0] == 7, data[:8]
    assert time.time() - t < 25, time.time() - t
PYEOF
    pass dicom_association_limits
else
    fail dicom_association_limits
fi
grep -q 'too many associations at once (2)' "$TMP/daemon.log" || fail dicom_limit_logged
echoscu -aet SCANNER1 -aec VOXTET 127.0.0.1 "$DPORT" >/dev/null 2>&1 &&
    pass dicom_echo_after_limits || fail dicom_echo_after_limits

left=$(find "$TMP/var/tmp" -mindepth 1 | wc -l)
check dicom_spool_removed [ "$left" -eq 0 ]
stop_daemon
check dicom_receiver_clean_exit [ "$DRC" = 0 ]
check sanitizer_clean_receiver sanitizer_clean
hits=0
for s in Zyxwvut Quimbly PID-88412-QX 19610213 ACC7731; do
    grep -q -a -F "$s" "$TMP/obl/dcm/IM0000.dcm" || fail "dicom_test_series_has_$s"
    grep -r -a -q -F "$s" "$TMP/var" "$TMP/daemon.log" && hits=$((hits + 1))
    for f in "$TMP/var/volumes"/*.gz; do zcat "$f" | grep -a -q -F "$s" && hits=$((hits + 1)); done
done
if [ "$hits" -eq 0 ]; then pass dicom_receiver_keeps_no_patient_data; else fail dicom_receiver_keeps_no_patient_data "$hits hits"; fi
finish
