#!/bin/sh
# Token lifecycle (issue 19, item 9), with the daemon running meanwhile:
# unique names, `token list` (never a secret; last use recorded),
# `token revoke ID|NAME` (401 from then on, the name free again),
# `token rotate NAME` (same tenant, old secret valid for the grace period
# only), and the 002 migration of a version-1 store with repeated names.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
TB=$(new_token bob)
start_daemon --workers 1 || exit 1
tok() { "$VD" token "$@" --data-dir "$TMP/var"; }
ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 200 "$TMP/body")"; fi
}

# ---- unique names ----
tok create --name alice >"$TMP/dup.out" 2>"$TMP/dup.err"
ok token_name_unique '[ $? -ne 0 ] && [ ! -s "$TMP/dup.out" ] && grep -q "exists" "$TMP/dup.err"'

# ---- list ----
tok list >"$TMP/list0"
FP_A=$(printf %s "$TA" | sha256sum | cut -c1-8)
ok token_list_rows '[ "$(grep -c " active" "$TMP/list0")" = 2 ] && grep -q "alice *$FP_A" "$TMP/list0"'
ok token_list_no_secret '! grep -q -e "$TA" -e "$TB" -e vtk_ "$TMP/list0"'
ok token_list_never_used 'grep "alice" "$TMP/list0" | grep -q never'
req GET /v1/volumes -H "Authorization: Bearer $TA"
tok list >"$TMP/list1"
ok token_list_last_used '[ "$CODE" = 200 ] && grep "alice" "$TMP/list1" | grep -q "Z  *20[0-9][0-9]-.*Z  *active"'

# ---- rotate: same tenant, old secret for the grace period ----
phantom "$TMP/s.nii.gz" 8
req POST /v1/volumes -H "Authorization: Bearer $TA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)

# ---- a status poll reads the token and the job in one statement: the
# same answers as the two reads (401, 404 across tenants, last use) ----
req POST /v1/jobs -H "Authorization: Bearer $TA" -H "Content-Type: application/json" \
    -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":4}}"
JOB=$(jget id)
req GET "/v1/jobs/$JOB" -H "Authorization: Bearer $TA"
ok poll_own_job '[ "$CODE" = 200 ] && [ "$(jget id)" = "$JOB" ] && [ "$(jget volume_id)" = "$VOL" ]'
req GET "/v1/jobs/$JOB" -H "Authorization: Bearer $TB"
ok poll_other_tenant_404 '[ "$CODE" = 404 ] && is_problem'
req GET "/v1/jobs/$JOB" -H "Authorization: Bearer vtk_not_a_token"
ok poll_unknown_token_401 '[ "$CODE" = 401 ] && is_problem && detail_has "not known"'
req GET "/v1/jobs/$JOB"
ok poll_no_token_401 '[ "$CODE" = 401 ] && is_problem && detail_has "Authorization: Bearer"'
req GET /v1/jobs/0b7e4c52-1111-4a2b-9c3d-5e6f7a8b9c0d -H "Authorization: Bearer $TA"
ok poll_missing_job_404 '[ "$CODE" = 404 ] && is_problem'
req GET /v1/jobs/not-a-uuid -H "Authorization: Bearer $TA"
ok poll_bad_id_404 '[ "$CODE" = 404 ] && is_problem'
tok list >"$TMP/listp"
ok poll_records_last_use 'grep "bob" "$TMP/listp" | grep -q "Z  *20[0-9][0-9]-.*Z  *active"'

TA2=$(tok rotate alice --grace-seconds 4 2>/dev/null)
ok token_rotate_prints_new '[ -n "$TA2" ] && [ "$TA2" != "$TA" ]'
req GET "/v1/volumes/$VOL" -H "Authorization: Bearer $TA2"
ok token_rotate_same_tenant '[ "$CODE" = 200 ]'
req GET "/v1/volumes/$VOL" -H "Authorization: Bearer $TA"
ok token_rotate_old_in_grace '[ "$CODE" = 200 ]'
tok list >"$TMP/list2"
ok token_list_shows_grace 'grep alice "$TMP/list2" | grep -q "1 rotated secret"'
sleep 5
req GET "/v1/volumes/$VOL" -H "Authorization: Bearer $TA"
ok token_rotate_old_after_grace '[ "$CODE" = 401 ] && is_problem'
req GET "/v1/volumes/$VOL" -H "Authorization: Bearer $TA2"
ok token_rotate_new_after_grace '[ "$CODE" = 200 ]'
TA3=$(tok rotate alice --grace-seconds 0 2>/dev/null)
req GET /v1/volumes -H "Authorization: Bearer $TA2"
ok token_rotate_no_grace '[ "$CODE" = 401 ]'
tok rotate nobody >/dev/null 2>&1
ok token_rotate_unknown '[ $? -ne 0 ]'

# ---- revoke by name and by id ----
tok revoke alice >/dev/null
req GET /v1/volumes -H "Authorization: Bearer $TA3"
ok token_revoke_by_name '[ "$CODE" = 401 ] && is_problem && detail_has "not known"'
req GET "/v1/jobs/$JOB" -H "Authorization: Bearer $TA3"
ok poll_revoked_401 '[ "$CODE" = 401 ] && is_problem && detail_has "not known"'
BID=$(sed -n 's/^\([0-9][0-9]*\) *bob .*/\1/p' "$TMP/list0")
tok revoke "$BID" >/dev/null
req GET /v1/volumes -H "Authorization: Bearer $TB"
ok token_revoke_by_id '[ -n "$BID" ] && [ "$CODE" = 401 ]'
tok revoke alice >/dev/null 2>&1
ok token_revoke_twice_refused '[ $? -ne 0 ]'
tok list >"$TMP/list3"
ok token_list_revoked '[ "$(grep -c " revoked" "$TMP/list3")" = 2 ]'
TA4=$(tok create --name alice)
req GET /v1/volumes -H "Authorization: Bearer $TA4"
ok token_name_free_after_revoke '[ -n "$TA4" ] && [ "$CODE" = 200 ] && [ "$(jget items.0)" = null ]'
req GET /healthz
check tokens_daemon_alive [ "$CODE" = 200 ]
stop_daemon
check tokens_clean_exit [ "$DRC" = 0 ]
check tokens_sanitizers_clean sanitizer_clean

# ---- 002 migration of a version-1 store with a repeated name ----
M1="$TMP/m1"
mkdir -p "$M1" "$TMP/old"
MIG=$(dirname "$0")/../../migrations
cp "$MIG/001_init.sql" "$M1/"
O1=$("$VD" token create --name dup --data-dir "$TMP/old" --migrations-dir "$M1")
O2=$("$VD" token create --name dup --data-dir "$TMP/old" --migrations-dir "$M1")
"$VD" token list --data-dir "$TMP/old" >"$TMP/mlist"
ok token_migration_renames_repeats 'grep -q " dup  " "$TMP/mlist" && grep -q " dup-2 " "$TMP/mlist"'
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
"$VD" --listen "127.0.0.1:$PORT" --data-dir "$TMP/old" --workers 1 >>"$TMP/daemon.log" 2>&1 &
DPID=$!
_i=0
while [ $_i -lt 100 ] && ! curl -s -o /dev/null "$URL/healthz"; do
    sleep 0.1
    _i=$((_i + 1))
done
req GET /v1/volumes -H "Authorization: Bearer $O1"
C1=$CODE
req GET /v1/volumes -H "Authorization: Bearer $O2"
ok token_migration_keeps_secrets '[ "$C1" = 200 ] && [ "$CODE" = 200 ]'
stop_daemon
check tokens_migrated_clean_exit [ "$DRC" = 0 ]
finish
