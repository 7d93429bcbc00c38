#!/bin/sh
# Retention (issue 20, item 4), against the real daemon with curl, with a
# retention of about two seconds (--retain-days 0.0000231 = 1996 ms) and a
# sweeper that runs every second:
#   - every document has `expires`: a volume's is created + the retention,
#     a job's null until it finishes, then finished + its retention; a
#     job's own retain_days (here a century) overrides the server's;
#   - a volume no job uses is deleted after it (410 Gone with the deletion
#     date, its files gone from the data directory), while a volume that
#     queued or running jobs use is kept until they finish;
#   - a finished job and its outputs are deleted after it: the document,
#     every download, the progress, cancel and delete answer 410 with the
#     date, the job directory is gone, the lists leave it out; a job that
#     names a deleted volume gets 410 too;
#   - /metrics counts the deletions (voxtet_retention_deleted_total);
#   - the deletions survive a restart (the expired rows are in the store).
# VOXTET_FAULT=slow-outputs makes each job take a few seconds, so two of
# them are still queued when their volume's retention has passed.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"
ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 300 "$TMP/body")"; fi
}
RETAIN=0.0000231
FLAGS="--workers 1 --retain-days $RETAIN --sweep-seconds 1 --grace-seconds 0"
VOXTET_FAULT=slow-outputs=4000 start_daemon $FLAGS || exit 1
phantom "$TMP/s.nii.gz" 10
# ms A B: milliseconds from RFC 3339 time A to B.
ms() {
    $PY -c '
import sys, datetime as dt
f = lambda s: dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
print(round((f(sys.argv[2]) - f(sys.argv[1])).total_seconds() * 1000))' "$1" "$2"
}
up() { req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"; }
up
VU=$(jget id) # unused
ok volume_expires_created_plus_retention '[ "$CODE" = 201 ] && [ "$(ms "$(jget created)" "$(jget expires)")" = 1996 ]'
up
VK=$(jget id) # kept while its jobs wait
job() { req POST /v1/jobs -H "$AA" -H "$JS" -d "$1"; }
job "{\"volume_id\":\"$VK\",\"params\":{\"telm\":8},\"retain_days\":36500}"
JKEEP=$(jget id)
ok job_expires_null_until_finished '[ "$CODE" = 201 ] && [ "$(jget expires)" = null ] &&
    [ "$(jget retain_days)" = 36500.0 ]'
job "{\"volume_id\":\"$VK\",\"params\":{\"telm\":8}}"
JA=$(jget id)
job "{\"volume_id\":\"$VK\",\"params\":{\"telm\":8},\"outputs\":[\"vtu\",\"msh\"]}"
JB=$(jget id)
ok job_takes_server_retention '$PY -c "import sys; sys.exit(abs(float(sys.argv[1]) - $RETAIN) * 864e5 > 1)" "$(jget retain_days)"'
ls "$TMP/var/volumes/$VU".* >/dev/null 2>&1 && pass volume_file_there_before || fail volume_file_there_before

# ---- past the volumes' retention (2 s), JA and JB still wait ----
sleep 3.5
req GET "/v1/jobs/$JB" -H "$AA"
B1=$(jget status)
req GET "/v1/volumes/$VK" -H "$AA"
K=$CODE
req GET "/v1/jobs/$JB" -H "$AA"
B2=$(jget status)
case "$B1$B2" in
*succeeded* | *failed* | *cancelled*) fail volume_in_use_kept "JB finished too early ($B1 $B2): machine too fast for this check" ;;
*) check volume_in_use_kept [ "$K" = 200 ] ;;
esac
req GET "/v1/volumes/$VU" -H "$AA"
ok volume_unused_gone_410 '[ "$CODE" = 410 ] && is_problem && [ "$(jget type)" = urn:voxtet:problem:gone ] && detail_has "deleted on"'
DEL=$(jget deleted)
up_created=$(ls "$TMP/var/volumes/" | grep -c "^$VU" || true)
check volume_files_removed [ "$up_created" = 0 ]
ls "$TMP/var/volumes/$VK".* >/dev/null 2>&1 && pass volume_in_use_file_kept || fail volume_in_use_file_kept
req GET "/v1/volumes" -H "$AA"
ok volume_list_leaves_out_deleted '[ "$(jget items.0.id)" = "$VK" ] && [ "$(jget items.1.id)" = null ]'
req DELETE "/v1/volumes/$VU" -H "$AA"
check volume_delete_410 [ "$CODE" = 410 ]
job "{\"volume_id\":\"$VU\"}"
ok job_on_deleted_volume_410 '[ "$CODE" = 410 ] && detail_has "volume_id: deleted on"'

# ---- the jobs finish, then expire ----
wait_status "$JB" succeeded 120 "$TA" || fail jobs_succeeded "$(jget status) $(jget error)"
FIN=$(jget finished)
ok job_expires_finished_plus_retention '[ "$(ms "$FIN" "$(jget expires)")" = 1996 ]'
req GET "/v1/jobs/$JKEEP" -H "$AA"
ok job_own_retention '[ "$(ms "$(jget finished)" "$(jget expires)")" = 3153600000000 ]'
[ -d "$TMP/var/jobs/$JB" ] && pass job_dir_there_before || fail job_dir_there_before
req GET "/v1/jobs/$JB/outputs/mesh.msh" -H "$AA"
check job_output_before [ "$CODE" = 200 ]
# 2 s of retention, a sweep a second: generous margin on a loaded machine
_t=0
while [ $_t -lt 150 ]; do
    req GET "/v1/jobs/$JB" -H "$AA"
    [ "$CODE" = 410 ] && break
    sleep 0.1
    _t=$((_t + 1))
done
ok job_gone_410 '[ "$CODE" = 410 ] && is_problem && detail_has "with its outputs"'
JDEL=$(jget deleted)
ok job_deleted_after_expires '[ "$(ms "$FIN" "$JDEL")" -ge 1996 ]'
for p in outputs/mesh.vtu outputs/mesh.msh outputs/stats.json progress preview.png; do
    req GET "/v1/jobs/$JB/$p" -H "$AA"
    ok "job_${p##*/}_410" '[ "$CODE" = 410 ] && [ "$(jget deleted)" = "$JDEL" ]'
done
req POST "/v1/jobs/$JB/cancel" -H "$AA"
check job_cancel_410 [ "$CODE" = 410 ]
req GET "/v1/jobs/$JA" -H "$AA"
check job_earlier_gone_410 [ "$CODE" = 410 ]
_t=0
while [ $_t -lt 50 ] && { [ -d "$TMP/var/jobs/$JB" ] || [ -d "$TMP/var/jobs/$JA" ]; }; do
    sleep 0.1
    _t=$((_t + 1))
done
ok job_dirs_removed '[ ! -d "$TMP/var/jobs/$JB" ] && [ ! -d "$TMP/var/jobs/$JA" ]'
req GET "/v1/jobs/$JKEEP/outputs/mesh.vtu" -H "$AA"
ok job_kept_outputs_served '[ "$CODE" = 200 ] && [ -d "$TMP/var/jobs/$JKEEP" ]'
req GET /v1/jobs -H "$AA"
ok job_list_leaves_out_deleted '[ "$(jget items.0.id)" = "$JKEEP" ] && [ "$(jget items.1.id)" = null ]'
# VK: unused since JB finished, past its date: swept too
_t=0
while [ $_t -lt 50 ]; do
    req GET "/v1/volumes/$VK" -H "$AA"
    [ "$CODE" = 410 ] && break
    sleep 0.1
    _t=$((_t + 1))
done
ok volume_swept_once_unused '[ "$CODE" = 410 ] && ! ls "$TMP/var/volumes/$VK".* >/dev/null 2>&1'
req GET "/v1/jobs/00000000-0000-4000-8000-000000000000" -H "$AA"
check never_existed_still_404 [ "$CODE" = 404 ]
check sweeps_logged grep -q '"event":"retention_swept"' "$TMP/daemon.log"
req GET /metrics
ok metrics_count_deletions 'grep -q "^voxtet_retention_deleted_total{kind=\"job\"} 2$" "$TMP/body" &&
    grep -q "^voxtet_retention_deleted_total{kind=\"volume\"} 2$" "$TMP/body"'

# ---- a restart keeps the answers ----
stop_daemon
check retention_clean_exit [ "$DRC" = 0 ]
start_daemon $FLAGS || exit 1
req GET "/v1/jobs/$JB" -H "$AA"
ok gone_after_restart '[ "$CODE" = 410 ] && [ "$(jget deleted)" = "$JDEL" ]'
req GET "/v1/volumes/$VU" -H "$AA"
ok volume_gone_after_restart '[ "$CODE" = 410 ] && [ "$(jget deleted)" = "$DEL" ]'
stop_daemon
check retention_sanitizers_clean sanitizer_clean
finish
