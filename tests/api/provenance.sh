#!/bin/sh
# What a job service owes an integrator beyond the mesh: a dry run
# (POST /v1/jobs?dry_run=true: the parameters as applied and the estimate,
# nothing queued; the real job then compared with it, and the predicted
# time from the job's own history), provenance (GET /v1/version against
# git describe, the job document and stats.json with the build, the
# parameters and the volume's sha256), /metrics read with
# prometheus_client's parser (build info, latency and queue-wait
# histograms, data disk, resident memory, start time), and the outputs:
# each with its size and sha256, Content-Digest (RFC 9530) against the
# bytes, gzip for the ASCII formats (Python and curl --compressed) decoding
# to the identity bytes.  The checks: tests/api/provenance_check.py.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
T0=$($PY -c 'import time; print(time.time())')
start_daemon --workers 1 || exit 1
T1=$($PY -c 'import time; print(time.time())')
# The README's phantom (40^3): its job's count is held to the error the
# estimate states.
phantom "$TMP/s.nii.gz" 40
$PY "$(dirname "$0")/provenance_check.py" "$URL" "$TA" "$TMP/s.nii.gz" "$TMP/var" "$DPID" "$T0" "$T1" ||
    NFAIL=$((NFAIL + 1))
stop_daemon
[ "$DRC" = 0 ] && pass daemon_clean_exit || fail daemon_clean_exit "exit $DRC"
sanitizer_clean && pass provenance_sanitizer_clean || fail provenance_sanitizer_clean "$(grep -m3 -E 'ERROR|runtime error' "$TMP/daemon.log")"
finish
