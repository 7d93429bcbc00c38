#!/bin/sh
# API correctness of lists, query parameters and idempotency (issue 19,
# items 10, 12, 13), against the real daemon with curl:
#   12  the list cursor is opaque (an item id, not a server-wide row number),
#       scoped to the token: another token's cursor, 0 and 999999 get 400;
#       following it visits each of the token's items once, newest first
#   13  an unknown or repeated query parameter gets 400 naming it
#   10  idempotency compares the parsed request: 5.0 and 5, key order,
#       spacing and a default written out are the same request; an integer
#       parameter takes 1.0 and refuses 1.5
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
TB=$(new_token bob)
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"
# ok NAME 'CONDITION': PASS when the shell condition holds.
ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 200 "$TMP/body")"; fi
}
start_daemon --workers 1 --grace-seconds 0 || exit 1
phantom "$TMP/s.nii.gz" 10
upload() { req POST /v1/volumes -H "$1" -H "$OCT" --data-binary @"$TMP/s.nii.gz"; jget id; }
VA=$(upload "$AA")
VB=$(upload "$AB")
# Bob's jobs first, so that Alice's rows come after his in the store.
for i in 1 2; do req POST /v1/jobs -H "$AB" -H "$JS" -d "{\"volume_id\":\"$VB\"}"; done
AJ=""
for i in 1 2 3; do
    req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VA\",\"params\":{\"telm\":$((4 + i))}}"
    AJ="$(jget id) $AJ"
done

# ---- 12: cursors ----
req GET "/v1/jobs?limit=1" -H "$AB"
CB=$(jget next_cursor)
FIRST_B=$(jget items.0.id)
check list_cursor_is_opaque_id [ "$CB" = "$FIRST_B" ]
case "$CB" in *[!0-9]*) pass list_cursor_not_a_row_number ;; *) fail list_cursor_not_a_row_number "$CB" ;; esac
req GET "/v1/jobs?limit=1&cursor=$CB" -H "$AA"
ok list_cursor_other_token_refused '[ "$CODE" = 400 ] && is_problem && detail_has cursor' 
for c in 0 999999 -1; do
    req GET "/v1/jobs?cursor=$c" -H "$AA"
    if [ "$CODE" = 400 ] && is_problem && detail_has "cursor"; then pass "list_cursor_refused_$c"; else fail "list_cursor_refused_$c" "$CODE"; fi
done
SEEN=""
CUR=""
for page in 1 2 3 4; do
    req GET "/v1/jobs?limit=1${CUR:+&cursor=$CUR}" -H "$AA"
    [ "$CODE" = 200 ] || break
    ID=$(jget items.0.id)
    [ "$ID" = null ] || SEEN="$SEEN $ID"
    CUR=$(jget next_cursor)
    [ "$CUR" = null ] && break
done
# Three full pages of one, then an empty last page or a null cursor.
check list_cursor_walks_own_items [ "$(echo $SEEN)" = "$(echo $AJ)" ] || echo "# seen:$SEEN want: $AJ"
req GET "/v1/volumes?limit=1" -H "$AA"
check list_volume_cursor_is_id [ "$(jget next_cursor)" = "$VA" ]
req GET "/v1/volumes?limit=1&cursor=$VA" -H "$AA"
ok list_volume_cursor_follows '[ "$CODE" = 200 ] && [ "$(jget next_cursor)" = null ]' 
req GET "/v1/volumes?cursor=$VA" -H "$AB"
check list_volume_cursor_other_token_refused [ "$CODE" = 400 ]

# ---- 13: unknown and repeated query parameters ----
req GET "/v1/jobs?owner=$VA" -H "$AA"
ok query_unknown_named '[ "$CODE" = 400 ] && is_problem && detail_has "owner: unknown query parameter"' 
req GET "/v1/volumes?status=queued" -H "$AA"
ok query_unknown_on_volumes '[ "$CODE" = 400 ] && detail_has "status: unknown query parameter"' 
req GET "/v1/jobs/$(echo $AJ | cut -d' ' -f1)?fields=id" -H "$AA"
ok query_on_route_without_any '[ "$CODE" = 400 ] && detail_has "takes none"' 
req GET "/v1/jobs?limit=1&limit=100" -H "$AA"
ok query_repeated '[ "$CODE" = 400 ] && detail_has "limit: given more than once"' 
req GET "/v1/jobs?status=succeeded&limit=100" -H "$AA"
only_succeeded() {
    $PY -c 'import json,sys; d=json.load(open(sys.argv[1])); sys.exit(0 if all(i["status"] == "succeeded" for i in d["items"]) else 1)' "$TMP/body"
}
ok query_known_still_work '[ "$CODE" = 200 ] && only_succeeded' 

# ---- 10: idempotency on the parsed request ----
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k1" \
    -d "{\"volume_id\":\"$VA\",\"params\":{\"telm\":5.0,\"stretch\":4}}"
C1=$CODE
J1=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k1" \
    -d "{ \"params\": {\"stretch\": 4.0, \"telm\": 5}, \"volume_id\": \"$VA\", \"outputs\": [\"vtu\"] }"
ok idem_same_parsed_request '[ "$C1" = 201 ] && [ "$CODE" = 200 ] && [ "$(jget id)" = "$J1" ]' 
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k1" \
    -d "{\"volume_id\":\"$VA\",\"params\":{\"telm\":5.5}}"
check idem_other_value_refused [ "$CODE" = 422 ]
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VA\",\"params\":{\"global_max\":3.0}}"
ok int_param_takes_whole_float '[ "$CODE" = 201 ] && [ "$(jget params.global_max)" = 3 ]' 
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VA\",\"params\":{\"global_max\":3.5}}"
ok int_param_refuses_fraction '[ "$CODE" = 400 ] && detail_has "params.global_max: expected an integer"' 

req GET /healthz
check listing_daemon_alive [ "$CODE" = 200 ]
stop_daemon
check listing_clean_exit [ "$DRC" = 0 ]
check listing_sanitizers_clean sanitizer_clean
finish
