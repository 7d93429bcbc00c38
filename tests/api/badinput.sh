#!/bin/sh
# Every kind of bad input in the README table "Bad input and what it gets",
# sent to the real daemon: each row checks the status code, that the body
# is application/problem+json (type, title, status, a detail with no path
# or SQL) and the words of the detail the table quotes.  With
# BADINPUT_TABLE=1 it also prints the rows as Markdown (status and the
# actual detail), which is how the README table was made.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
OCT="Content-Type: application/octet-stream"
JS="Content-Type: application/json"
# Each output file waits 2 s (VOXTET_FAULT=slow-outputs): the job of
# "states and outputs" below is still running when its volume is deleted,
# however fast the 10^3 phantom meshes.
VOXTET_FAULT=slow-outputs=2000 start_daemon --workers 1 --max-upload-mb 1 --max-job-memory-mb 2 --max-voxels 100000 || exit 1

# expect NAME CODE TEXT WHAT: after a req, the code, a problem body and TEXT in its detail.
expect() {
    if [ "$CODE" = "$2" ] && is_problem && detail_has "$3"; then
        pass "bad_$1"
    else
        fail "bad_$1" "got $CODE: $(head -c 300 "$TMP/body")"
    fi
    if [ -n "$BADINPUT_TABLE" ]; then
        printf '| %s | %s | %s |\n' "$4" "$CODE" "$(jget detail | sed 's/request id [0-9a-f]*/request id .../; s/|/\\|/g')" >>"$TMP/table"
    fi
}

# NIfTI files, each wrong in one way (nii.py FILE KIND).
$PY - "$TMP" <<'PYEOF'
import gzip, struct, sys
d = sys.argv[1]
def hdr(dims=(4, 4, 4), nt=1, datatype=16, bitpix=32, pix=(1, 1, 1), vox=352.0, magic=b'n+1\0'):
    h = bytearray(348)
    struct.pack_into('<i', h, 0, 348)
    struct.pack_into('<8h', h, 40, 4 if nt > 1 else 3, dims[0], dims[1], dims[2], nt, 1, 1, 1)
    struct.pack_into('<hh', h, 70, datatype, bitpix)
    struct.pack_into('<8f', h, 76, 1, pix[0], pix[1], pix[2], 1, 1, 1, 1)
    struct.pack_into('<ff', h, 108, vox, 1.0)
    h[344:348] = magic
    return bytes(h) + b'\0' * 4
one = struct.pack('<f', 1.0)
def w(name, data):
    open(d + '/' + name, 'wb').write(data)
w('dim0.nii', hdr(dims=(4, 0, 4)) + one * 16)
w('huge.nii', hdr(dims=(100, 100, 100)) + b'\0' * 4000)
w('short.nii', hdr() + one * 10)
w('nan.nii', hdr() + one * 5 + struct.pack('<f', float('nan')) + one * 58)
w('dtype.nii', hdr(datatype=1234, bitpix=8) + b'\0' * 64)
w('pixdim.nii', hdr(pix=(1, -2, 1)) + one * 64)
w('voxoff.nii', hdr(vox=100000.0) + one * 64)
w('magic.nii', hdr(magic=b'abc\0') + one * 64)
w('4d.nii', hdr(nt=2) + one * 128)
w('thin.nii', hdr(dims=(4, 4, 1)) + one * 16)
w('hugepix.nii', hdr(pix=(3e7, 3e7, 3e7)) + one * 64)
sf = bytearray(hdr())
struct.pack_into('<h', sf, 254, 1)  # sform_code 1, srow_x/y/z left all zero
w('sform.nii', bytes(sf) + one * 64)
w('badgz.nii.gz', b'\x1f\x8b\x08\x00' + b'\xff' * 200)
z = gzip.compress(hdr() + struct.pack('<64f', *range(64)))
w('truncgz.nii.gz', z[:len(z) // 2])
PYEOF

# ---- authentication and routing ----
req GET /v1/volumes
expect no_token 401 "Authorization: Bearer TOKEN" "no \`Authorization\` header"
req GET /v1/volumes -H "Authorization: Bearer vtk_not_a_token"
expect unknown_token 401 "not known to this server" "an unknown or revoked token"
req GET /v1/nothing -H "$AA"
expect unknown_route 404 "no route" "an unknown path"
req PATCH /v1/jobs -H "$AA"
expect wrong_method 405 "allowed:" "a method the path does not take (\`Allow\` lists the others)"
req GET /v1/jobs/not-a-uuid -H "$AA"
expect malformed_id 404 "not found" "a malformed job or volume id"
req GET /v1/jobs/00000000-0000-4000-8000-000000000000 -H "$AA"
expect unknown_id 404 "not found" "an id that does not exist or belongs to another token"
req GET "/v1/jobs/$(printf 'a%.0s' $(seq 1 70))" -H "$AA"
expect long_segment 404 "no route" "a path segment of 64 bytes or more"
req GET /v1/jobs/00000000-0000-4000-8000-000000000000/outputs/passwd -H "$AA"
expect output_name 404 "no output of that name" "an output name other than mesh.vtu, mesh.msh, mesh.mesh, mesh.sol, stats.json"
req GET /v1/jobs/00000000-0000-4000-8000-000000000000/outputs/..%2f..%2fvoxtetd.db -H "$AA" --path-as-is
expect traversal 404 "no route" "\`../\` or \`..%2f\` in a path (decoded, they are extra segments)"

# ---- request framing (raw bytes; curl would not send these) ----
# rawreq BYTES: sends the printf-style BYTES on one connection; sets CODE,
# $TMP/body and $TMP/hdr from the first answer, as req does.
rawreq() {
    CODE=$(printf "$1" | PYTHONPATH="$(dirname "$0")" $PY -c '
import sys
from rawhttp import exchange, responses
raw, _ = exchange(int(sys.argv[1]), sys.stdin.buffer.read())
rs = responses(raw)
st, hdr, body = rs[0] if rs else (0, {}, b"")
open(sys.argv[2], "wb").write(body)
open(sys.argv[3], "w").write("".join("%s: %s\r\n" % kv for kv in hdr.items()))
print(st)' "$PORT" "$TMP/body" "$TMP/hdr")
}
RA="Authorization: Bearer $TA\r\n"
rawreq "POST /v1/jobs HTTP/1.1\r\nHost: t\r\n$RA$JS\r\nContent-Length: 2\r\nContent-Length: 40\r\n\r\n{}"
expect two_content_lengths 400 "Content-Length once" "two \`Content-Length\` headers (the connection is closed)"
rawreq "POST /v1/jobs HTTP/1.1\r\nHost: t\r\n$RA$JS\r\nContent-Length: 0\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n"
expect length_and_chunked 400 "not both" "\`Content-Length\` together with \`Transfer-Encoding\` (closed)"
rawreq "POST /v1/jobs HTTP/1.1\r\nHost: t\r\n$RA$JS\r\nTransfer-Encoding: gzip, chunked\r\n\r\n"
expect transfer_coding 501 "only 'chunked'" "a transfer coding other than \`chunked\` (closed)"
rawreq "GET /healthz HTTP/1.1\r\n\r\n"
expect no_host 400 "needs a Host header" "an HTTP/1.1 request without \`Host\`"
rawreq "GET /healthz HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n"
expect two_hosts 400 "Host header once" "two \`Host\` headers"
rawreq "GET /v1/jobs HTTP/1.1\r\nHost: t\r\n$RA$RA\r\n"
expect two_authorizations 400 "Authorization header once" "two \`Authorization\` headers"
rawreq "GET /healthz HTTP/1.1\r\nHost: t\r\nExpect: foo\r\n\r\n"
expect expect_unknown 417 "100-continue" "an \`Expect\` other than \`100-continue\`"
rawreq "GET /metrics%%00.html HTTP/1.1\r\nHost: t\r\n\r\n"
expect target_nul 400 "encoded NUL (%00)" "\`%00\` (or another encoded control byte) in the path or query"
req GET "/v1/jobs?owner=x" -H "$AA"
expect query_unknown 400 "owner: unknown query parameter" "a query parameter the route does not take"
req GET "/v1/jobs?limit=1&limit=2" -H "$AA"
expect query_repeated 400 "given more than once" "a query parameter given twice"

# ---- uploads ----
phantom "$TMP/s.nii.gz" 10
req POST /v1/volumes -H "$AA" -H "Content-Type: text/plain" --data-binary @"$TMP/s.nii.gz"
expect upload_content_type 415 "application/octet-stream" "an upload that is not \`application/octet-stream\`"
{ printf '\037\213'; head -c 1100000 /dev/zero; } >"$TMP/big"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/big"
expect upload_too_large 413 "1 MiB" "an upload over \`--max-upload-mb\` (by \`Content-Length\`, or while streaming a chunked body)"
req POST /v1/volumes -H "$AA" -H "$OCT" -H "Transfer-Encoding: chunked" --data-binary @"$TMP/big"
expect upload_too_large_chunked 413 "1 MiB" "the same, chunked"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary ''
expect upload_empty 422 "empty or too short" "an empty body"
printf 'GARBAGE GARBAGE GARBAGE' >"$TMP/junk"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/junk"
expect upload_not_nifti 422 "sizeof_hdr" "a body that is neither NIfTI nor gzip"
for row in "dim0:dim[2] = 0:a dimension of 0" \
    "huge:voxels; this server takes at most 100000:a header announcing more than \`--max-voxels\` (refused before the data is read)" \
    "short:truncat:fewer data bytes than the header announces" \
    "nan:NaN:a NaN or infinite voxel" \
    "dtype:datatype:an unknown datatype" \
    "pixdim:pixdim:a non-positive or non-finite voxel size" \
    "voxoff:vox_offset:\`vox_offset\` beyond the end of the file" \
    "magic:magic:a wrong magic string" \
    "4d:upload one 3D volume:a 4D (time series) volume" \
    "thin:at least 2 voxels:a volume one voxel thick (it could not be meshed)" \
    "sform:is singular:a singular voxel-to-scanner transform (meshes are written in scanner coordinates)"; do
    name=${row%%:*}
    rest=${row#*:}
    text=${rest%%:*}
    what=${rest#*:}
    req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/$name.nii"
    expect "upload_$name" 422 "$text" "$what"
done
req POST "/v1/volumes?external_id=a%20b" -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
expect upload_external_id 400 "external_id: 1 to 128 characters of A-Z a-z 0-9 . _ - :" "an upload's \`?external_id=\` with a character outside A-Z a-z 0-9 . _ - : or over 128 (refused before the body is read)"
req POST "/v1/volumes?label=site" -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
expect upload_label 400 "label: expected KEY:VALUE" "an upload's \`?label=\` without \`KEY:VALUE\`"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/badgz.nii.gz"
expect upload_bad_gzip 422 "gzip" "a gzip stream that does not inflate"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/truncgz.nii.gz"
expect upload_truncated_gzip 422 "not a valid NIfTI volume" "a truncated gzip file"

# ---- jobs ----
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
job() { req POST /v1/jobs -H "$AA" -H "$JS" "$@"; }
req POST /v1/jobs -H "$AA" -H "Content-Type: text/plain" -d "{\"volume_id\":\"$VOL\"}"
expect job_content_type 415 "application/json" "a job body that is not \`application/json\`"
head -c 1100000 /dev/zero | tr '\0' ' ' >"$TMP/bigjson"
job --data-binary @"$TMP/bigjson"
expect job_body_too_large 413 "at most 1048576 bytes" "a JSON body over 1 MiB"
job -d '{"volume_id": '
expect job_malformed_json 400 "malformed JSON at line 1" "malformed JSON (line and column given)"
job -d '["not", "an", "object"]'
expect job_not_object 400 "must be a JSON object" "JSON that is not an object"
job -d "{\"volume_id\":\"$VOL\",\"colour\":1}"
expect job_unknown_field 400 "colour: unknown field" "an unknown top-level field"
job -d "{\"volume_id\":\"$VOL\",\"priority\":\"urgent\"}"
expect job_bad_priority 400 "priority: must be" "a \`priority\` other than low, normal, high"
job -d '{"params":{}}'
expect job_no_volume 400 "volume_id: required" "no \`volume_id\`"
job -d '{"volume_id":"00000000-0000-4000-8000-000000000000"}'
expect job_unknown_volume 404 "volume_id: no volume" "a volume that does not exist or belongs to another token"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"telmm\":5}}"
expect job_unknown_param 400 "params.telmm" "an unknown parameter"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":\"5\"}}"
expect job_param_type 400 "params.telm: expected a number" "a parameter of the wrong JSON type"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":-1}}"
expect job_param_range 400 "params.telm: must be > 0" "a parameter out of its range"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"initial\":\"fine\"}}"
expect job_param_enum 400 "params.initial" "an enumerated parameter with an unknown name"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"global_max\":2.5}}"
expect job_param_fraction 400 "expected an integer" "an integer parameter with a fraction (\`2.0\` is taken as 2)"
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/hugepix.nii"
HUGE=$(jget id)
job -d "{\"volume_id\":\"$HUGE\"}"
expect job_auto_size 400 "the automatic hmin (one voxel) derived from this volume" "a volume whose spacing puts an automatic size out of range (the detail says it was derived, not set)"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"hmin\":3,\"hmax\":1}}"
expect job_param_rule 400 "hmin: must be <= hmax" "parameters that contradict each other"
job -d "{\"volume_id\":\"$VOL\",\"params\":[1]}"
expect job_params_not_object 400 "params" "\`params\` that is not an object"
job -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"stl\"]}"
expect job_output_unknown 400 "outputs[0]" "an unknown output format"
job -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\",\"vtu\"]}"
expect job_output_twice 400 "listed twice" "an output format listed twice"
job -d "{\"volume_id\":\"$VOL\",\"outputs\":[]}"
expect job_outputs_empty 400 "non-empty array" "an empty \`outputs\`"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"hmax\":0.004,\"hmin\":0.001}}"
expect job_too_large 422 "the adapted mesh drives it: raise telm" "a job whose memory estimate exceeds \`--max-job-memory-mb\` (\`estimate\` and \`limit\` members)"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"coarse_spacing\":1e-6}}"
expect job_too_large_initial 422 "raise coarse_spacing" "the same, when the initial grid is the largest mesh (the advice names what drives the estimate)"
# 48x48x6 voxels of 1x1x10 mm: the metric fitted on the first stage's mesh
# is resampled on 45x45x48 points, 2.8 MB, where one stage needs 0.65 MiB
"$VT" phantom trunk -o "$TMP/thick.nii.gz" --dims 48,48,6 --spacing 1,1,10 >/dev/null 2>&1
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/thick.nii.gz"
THICK=$(jget id)
job -d "{\"volume_id\":\"$THICK\"}"
expect job_too_large_fit 422 "\"first_stage\": 0 (one stage) runs in about 1 MiB" "the same, when the default first stage and the grid of its fitted metric drive it (the advice gives the one-stage estimate)"
job -d "{\"volume_id\":\"$THICK\",\"params\":{\"first_stage\":0}}"
if [ "$CODE" = 201 ]; then pass bad_job_too_large_fit_one_stage_taken; else fail bad_job_too_large_fit_one_stage_taken "got $CODE: $(head -c 300 "$TMP/body")"; fi
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5,\"target_tets\":8000}}"
expect job_telm_and_target 400 "name one of them" "\`telm\` and \`target_tets\` both named"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":-3}}"
expect job_target_range 400 "params.target_tets: must be an integer from 0" "a \`target_tets\` out of its range"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":8000}}"
expect job_target_too_large 422 "lower target_tets (now 8000)" "a \`target_tets\` whose mesh exceeds \`--max-job-memory-mb\` (with the estimate)"
job -d "{\"volume_id\":\"$VOL\",\"params\":{\"target_tets\":50000000}}"
expect job_target_unreachable 422 "is out of reach on this volume" "a \`target_tets\` no TELM reaches between the hmin and hmax clamps (with the nearest count)"
job -d "{\"volume_id\":\"$VOL\",\"external_id\":\"$(printf 'x%.0s' $(seq 1 129))\"}"
expect job_external_id 400 "external_id: 1 to 128 characters" "an \`external_id\` over 128 characters or with one outside A-Z a-z 0-9 . _ - :"
job -d "{\"volume_id\":\"$VOL\",\"external_id\":\"taken-1\"}"
job -d "{\"volume_id\":\"$VOL\",\"external_id\":\"taken-1\"}"
if [ "$(jget existing)" = "/v1/jobs/$(jget existing_id)" ]; then :; else CODE="$CODE(no existing member)"; fi
expect job_external_id_taken 409 "of this token already has it" "an \`external_id\` another job of the token has (\`existing_id\` and \`existing\` name it; volumes likewise)"
job -d "{\"volume_id\":\"$VOL\",\"labels\":[\"a\"]}"
expect job_labels_type 400 "labels: expected an object of strings" "\`labels\` that is not an object"
job -d "{\"volume_id\":\"$VOL\",\"labels\":{\"-site\":\"a\"}}"
expect job_label_key 400 "a key starts with a letter or digit" "a label key not of 1 to 63 of A-Z a-z 0-9 . _ - (starting with a letter or digit)"
job -d "{\"volume_id\":\"$VOL\",\"labels\":{\"site\":\"$(printf 'v%.0s' $(seq 1 129))\"}}"
expect job_label_value 400 "labels.site: a value has at most 128 bytes" "a label value over 128 bytes or with a control character"
job -d "{\"volume_id\":\"$VOL\",\"labels\":{$(seq 1 17 | sed 's/.*/"k&":"v"/' | paste -sd,)}}"
expect job_labels_many 400 "at most 16 labels" "more than 16 labels"
job -d "{\"volume_id\":\"$VOL\",\"retain_days\":0}"
expect job_retain_days 400 "retain_days: a number of days > 0 and <= 36500" "a \`retain_days\` that is not a number in (0, 36500]"
job -H "Idempotency-Key: $(printf 'k%.0s' $(seq 1 201))" -d "{\"volume_id\":\"$VOL\"}"
expect idem_key_bad 400 "Idempotency-Key" "an \`Idempotency-Key\` over 200 characters or not visible ASCII"
job -H "Idempotency-Key: once" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5},\"outputs\":[\"vtu\"]}"
JOB=$(jget id)
# Its volume deleted at once, while the job is certainly queued or running
# (its slow output takes 2 s); the answer is checked under "states" below.
req DELETE "/v1/volumes/$VOL" -H "$AA"
INUSE=$CODE
cp "$TMP/body" "$TMP/inuse.body"
cp "$TMP/hdr" "$TMP/inuse.hdr"
job -H "Idempotency-Key: once" -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":6}}"
expect idem_key_reused 422 "already used with a different request body" "an \`Idempotency-Key\` reused with another body"

# ---- lists ----
req GET "/v1/jobs?status=done" -H "$AA"
expect list_status 400 "status: must be" "\`?status=\` other than the five states"
req GET "/v1/jobs?limit=1000" -H "$AA"
expect list_limit 400 "limit: must be an integer from 1 to 100" "\`?limit=\` outside 1..100"
req GET "/v1/jobs?cursor=zz" -H "$AA"
expect list_cursor 400 "cursor: not a cursor" "a \`?cursor=\` not returned by the list"
req GET "/v1/jobs?cursor=00000000-0000-4000-8000-000000000000" -H "$AA"
expect list_cursor_foreign 400 "cursor: not a cursor" "a cursor of another token's list, or of an item deleted since"

# ---- states and outputs ----
CODE=$INUSE
cp "$TMP/inuse.body" "$TMP/body"
cp "$TMP/inuse.hdr" "$TMP/hdr"
expect volume_in_use 409 "" "deleting a volume a queued or running job uses"
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA"
if [ "$CODE" = 409 ]; then
    expect output_too_early 409 "outputs exist once it has succeeded" "an output of a job that has not succeeded"
fi
wait_status "$JOB" succeeded 60 "$TA"
req GET "/v1/jobs/$JOB/outputs/mesh.msh" -H "$AA"
expect output_not_requested 404 "was not among the outputs requested" "an output the job did not ask for"
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA" -H "Range: bytes=99999999-"
if [ "$CODE" = 416 ] && [ -n "$(header Content-Range)" ]; then :; else CODE="$CODE(no Content-Range)"; fi
expect range_outside 416 "the range lies outside the file" "a \`Range\` starting past the end (\`Content-Range: bytes */SIZE\`)"
req POST "/v1/jobs/$JOB/cancel" -H "$AA"
expect cancel_finished 409 "nothing to cancel" "cancelling a job that has finished"
# ---- list filters ----
req GET "/v1/jobs?volume_id=x" -H "$AA"
expect list_volume_id 400 "volume_id: a volume's id" "a \`?volume_id=\` that is not a UUID"
req GET "/v1/jobs?label=site:a&label=site:b" -H "$AA"
expect list_label_twice 400 "the key site is given twice" "one label key twice in \`?label=\` (a volume or job has one value per key; different keys are ANDed)"
req GET "/v1/volumes?label=s*te:a" -H "$AA"
expect list_label_key 400 "a key is made of A-Z a-z 0-9 . _ -" "a \`?label=\` key with another character"
req GET /healthz
check bad_input_daemon_alive [ "$CODE" = 200 ]
stop_daemon
check bad_input_clean_exit [ "$DRC" = 0 ]
check bad_input_sanitizers_clean sanitizer_clean
[ -n "$BADINPUT_TABLE" ] && cat "$TMP/table"
finish
