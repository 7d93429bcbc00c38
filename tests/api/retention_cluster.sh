#!/bin/sh
# Retention on a shared store: a real PostgreSQL 15 (tests/pg/pgtmp.sh) and
# two voxtetd nodes sharing it and one data directory, both sweeping every
# second with a retention of about two seconds.  Eight volumes (one with a
# job) uploaded through either node: afterwards every one, and the job,
# answers 410 on both nodes with the same date; the sweeps of both logs
# deleted nine rows in all (each exactly once), the store records nine
# deletions, every one with its files removed, and no file is left in the
# data directory.  Skipped (SKIP line) only when the PostgreSQL binaries are
# absent.
. "$(dirname "$0")/common.inc"
. "$(dirname "$0")/pgcluster.inc"
pg_cluster retention_cluster
NODE_FLAGS="--workers 1 --retain-days 0.0000231 --sweep-seconds 1"
TA=$("$VD" token create --name alice --store "$PG" --data-dir "$TMP/var")
AA="Authorization: Bearer $TA"
start_node na
start_node nb
wait_up "$na_URL" && wait_up "$nb_URL" || { fail nodes_up; exit 1; }
phantom "$TMP/s.nii.gz" 10
# The job goes in right after its volume: the volume's two seconds run
# from its upload, and seven more uploads can take longer on a busy machine.
VOLS=""
for i in 1 2 3 4 5 6 7 8; do
    URL=$na_URL
    [ $((i % 2)) = 0 ] && URL=$nb_URL
    req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
        --data-binary @"$TMP/s.nii.gz"
    VOLS="$VOLS $(jget id)"
    if [ $i = 1 ]; then
        V1=$(jget id)
        URL=$nb_URL
        req POST /v1/jobs -H "$AA" -H "Content-Type: application/json" \
            -d "{\"volume_id\":\"$V1\",\"params\":{\"telm\":8}}"
        JOB=$(jget id)
        check job_created [ "$CODE" = 201 ]
    fi
done

# every volume and the job gone, on both nodes (generous: a loaded machine)
gone_everywhere() {
    for u in "$na_URL" "$nb_URL"; do
        URL=$u
        for v in $VOLS; do
            req GET "/v1/volumes/$v" -H "$AA"
            [ "$CODE" = 410 ] || return 1
        done
        req GET "/v1/jobs/$JOB" -H "$AA"
        [ "$CODE" = 410 ] || return 1
    done
}
_t=0
until gone_everywhere || [ $_t -ge 120 ]; do
    sleep 0.5
    _t=$((_t + 1))
done
check all_gone_on_both_nodes gone_everywhere
URL=$na_URL
req GET "/v1/jobs/$JOB" -H "$AA"
DA=$(jget deleted)
URL=$nb_URL
req GET "/v1/jobs/$JOB" -H "$AA"
check same_date_on_both_nodes [ "$(jget deleted)" = "$DA" ]
# the files follow the rows within a sweep or two
_t=0
while [ $_t -lt 50 ] && [ "$(psql_q 'SELECT count(*) FROM expired WHERE files_removed_ms IS NULL')" != 0 ]; do
    sleep 0.1
    _t=$((_t + 1))
done
check store_records_each_once [ "$(psql_q "SELECT count(*), count(DISTINCT id) FROM expired")" = "9|9" ]
check store_files_all_removed [ "$(psql_q 'SELECT count(*) FROM expired WHERE files_removed_ms IS NULL')" = 0 ]
LEFT=$(find "$TMP/var/volumes" "$TMP/var/jobs" -mindepth 1)
check no_files_left [ -z "$LEFT" ] || echo "# left: $LEFT"
DELETED=$(cat "$TMP/na.log" "$TMP/nb.log" | $PY -c '
import json, sys
print(sum(json.loads(l).get("deleted", 0) for l in sys.stdin
          if l.startswith("{") and "retention_swept" in l))')
check sweeps_deleted_each_once [ "$DELETED" = 9 ]
echo "# deletions by node: na $(grep -c retention_swept "$TMP/na.log") sweeps, nb $(grep -c retention_swept "$TMP/nb.log") sweeps"
kill -TERM $na_PID $nb_PID
wait $na_PID
RA=$?
wait $nb_PID
RB=$?
NODE_PIDS=""
check nodes_clean_exit [ "$RA$RB" = 00 ]
logs_clean() { ! grep -q -E 'ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:' "$TMP/na.log" "$TMP/nb.log"; }
check nodes_sanitizers_clean logs_clean
finish
