# Shared helpers of the API tests (sourced, not run: no .sh suffix).
# Each test starts the real voxtetd from $VOXTET_BUILD on 127.0.0.1 with a
# free port and a temporary data directory, drives it with curl, prints
# "PASS name" / "FAIL name: why", and always kills the daemon on exit
# (KEEP_TMP=1 keeps the temporary directory and its logs for a look).

B=${VOXTET_BUILD:-build/debug}
VD="$B/voxtetd"
VT="$B/voxtet"
PY=/usr/bin/python3
TMP=$(mktemp -d /tmp/vt-api-XXXXXX)
DPID=""
NFAIL=0
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0}

cleanup() {
    [ -n "$DPID" ] && kill -9 "$DPID" 2>/dev/null
    [ -n "$EXTRA_PIDS" ] && kill -9 $EXTRA_PIDS 2>/dev/null
    [ -n "$KEEP_TMP" ] || rm -rf "$TMP"
}
trap cleanup EXIT
trap 'exit 1' INT TERM

pass() { echo "PASS $1"; }
fail() {
    echo "FAIL $1${2:+: $2}"
    NFAIL=$((NFAIL + 1))
}
# check NAME COMMAND...: PASS when the command succeeds.
check() {
    _n=$1
    shift
    if "$@"; then pass "$_n"; else fail "$_n"; fi
}

free_port() {
    $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# start_daemon [FLAGS...]: sets PORT, URL, DPID; log in $TMP/daemon.log.
start_daemon() {
    PORT=$(free_port)
    URL="http://127.0.0.1:$PORT"
    "$VD" --listen "127.0.0.1:$PORT" --data-dir "$TMP/var" "$@" >>"$TMP/daemon.log" 2>&1 &
    DPID=$!
    _i=0
    while [ $_i -lt 100 ]; do
        curl -s -o /dev/null "$URL/healthz" && return 0
        kill -0 "$DPID" 2>/dev/null || break
        sleep 0.1
        _i=$((_i + 1))
    done
    echo "daemon did not start; log:"
    tail -n 20 "$TMP/daemon.log"
    return 1
}

# stop_daemon: SIGTERM, wait; sets DRC to the exit status.
stop_daemon() {
    kill -TERM "$DPID" 2>/dev/null
    wait "$DPID"
    DRC=$?
    DPID=""
}

# sanitizer_clean: nothing from ASan, UBSan or LeakSanitizer in the log.
sanitizer_clean() {
    ! grep -q -E 'ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:' "$TMP/daemon.log"
}

new_token() { "$VD" token create --name "$1" --data-dir "$TMP/var"; }

# phantom OUT N: the sphere phantom of `voxtet phantom`; when that tool is
# not built yet, the same binary sphere written by a small NIfTI-1 writer.
phantom() {
    if [ -x "$VT" ] && "$VT" phantom sphere -o "$1" --n "$2" >/dev/null 2>&1; then
        return 0
    fi
    echo "# note: $VT phantom unavailable, using the built-in NIfTI writer"
    $PY - "$1" "$2" <<'PYEOF'
import gzip, struct, sys
out, n = sys.argv[1], int(sys.argv[2])
h = bytearray(348)
struct.pack_into('<i', h, 0, 348)
struct.pack_into('<8h', h, 40, 3, n, n, n, 1, 1, 1, 1)
struct.pack_into('<hh', h, 70, 16, 32)
d = 3.0 / n
struct.pack_into('<8f', h, 76, 1, d, d, d, 1, 1, 1, 1)
struct.pack_into('<ff', h, 108, 352.0, 1.0)
h[344:348] = b'n+1\0'
vox = bytearray()
for k in range(n):
    for j in range(n):
        for i in range(n):
            x, y, z = ((i + 0.5) * d - 1.5, (j + 0.5) * d - 1.5, (k + 0.5) * d - 1.5)
            vox += struct.pack('<f', 1.0 if x * x + y * y + z * z <= 1 else 0.0)
data = bytes(h) + b'\0' * 4 + bytes(vox)
(gzip.open(out, 'wb') if out.endswith('.gz') else open(out, 'wb')).write(data)
PYEOF
}

# req METHOD PATH [CURL ARGS...]: sets CODE; body in $TMP/body, headers in $TMP/hdr.
req() {
    _m=$1
    _p=$2
    shift 2
    CODE=$(curl -s -o "$TMP/body" -D "$TMP/hdr" -w '%{http_code}' -X "$_m" "$@" "$URL$_p")
}

# jq-like: jget PATH [FILE]: prints the value at a dotted path (a.b.0).
jget() {
    $PY - "$1" "${2:-$TMP/body}" <<'PYEOF'
import json, sys
v = json.load(open(sys.argv[2]))
for k in sys.argv[1].split('.'):
    if k == '':
        continue
    if isinstance(v, list):
        v = v[int(k)] if int(k) < len(v) else None
    else:
        v = v.get(k) if isinstance(v, dict) else None
    if v is None:
        break
print(json.dumps(v) if isinstance(v, (dict, list)) else ('null' if v is None else v))
PYEOF
}

header() { grep -i "^$1:" "$TMP/hdr" | head -n 1 | cut -d' ' -f2- | tr -d '\r'; }

# A problem+json body with type, title, status == CODE and a detail, and
# no file path, SQL text or pointer in it.
is_problem() {
    case "$(header Content-Type)" in application/problem+json*) ;; *) return 1 ;; esac
    $PY - "$TMP/body" "$CODE" "$TMP" <<'PYEOF'
import json, re, sys
d = json.load(open(sys.argv[1]))
ok = all(k in d for k in ('type', 'title', 'status', 'detail'))
ok = ok and d['status'] == int(sys.argv[2]) and len(d['detail']) > 10
text = json.dumps(d)
ok = ok and sys.argv[3] not in text and '/var/' not in text and '0x' not in text
ok = ok and not re.search(r'\b(SELECT|INSERT|UPDATE|sqlite)\b', text, re.I)
sys.exit(0 if ok else 1)
PYEOF
}

# detail_has TEXT: the problem detail contains TEXT.
detail_has() { jget detail | grep -q -F -- "$1"; }

# wait_status JOB STATUS SECONDS TOKEN: polls until the job has STATUS.
wait_status() {
    _t=0
    while [ $_t -lt $(($3 * 10)) ]; do
        req GET "/v1/jobs/$1" -H "Authorization: Bearer $4"
        [ "$(jget status)" = "$2" ] && return 0
        case "$(jget status)" in succeeded | failed | cancelled) [ "$2" = any ] && return 0 ;; esac
        sleep 0.1
        _t=$((_t + 1))
    done
    return 1
}

finish() {
    [ "$NFAIL" -eq 0 ]
}
