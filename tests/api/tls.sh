#!/bin/sh
# HTTPS with --tls-cert/--tls-key, verified the way a client should: a
# self-signed certificate for IP 127.0.0.1 made here, and curl --cacert
# trusting exactly that certificate (errors.sh only checks that TLS
# answers, with -k).  Checked: the chain verifies and a whole upload and
# job request go over it; another CA's client refuses the server; plain
# HTTP on the TLS port gets no HTTP answer; the same pair given through
# VOXTET_TLS_CERT/VOXTET_TLS_KEY works; a key that does not match the
# certificate, a missing file, or only one of the two is refused at start
# with a clear message.
. "$(dirname "$0")/common.inc"

if ! command -v openssl >/dev/null; then
    echo "# openssl missing: TLS checks skipped"
    exit 0
fi
mkcert() { # NAME: NAME.key, NAME.pem for IP 127.0.0.1
    openssl req -x509 -newkey rsa:2048 -nodes -keyout "$TMP/$1.key" -out "$TMP/$1.pem" \
        -days 2 -subj "/CN=voxtetd test $1" -addext "subjectAltName=IP:127.0.0.1" \
        >/dev/null 2>&1
}
mkcert server || { fail tls_cert_made; exit 1; }
mkcert other
mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"

wait_tls() {
    _i=0
    until curl -s --cacert "$TMP/server.pem" -o /dev/null "https://127.0.0.1:$PORT/healthz"; do
        _i=$((_i + 1))
        if [ $_i -ge 100 ] || ! kill -0 "$DPID" 2>/dev/null; then return 1; fi
        sleep 0.1
    done
}
PORT=$(free_port)
"$VD" --listen "127.0.0.1:$PORT" --data-dir "$TMP/var" --workers 1 \
    --tls-cert "$TMP/server.pem" --tls-key "$TMP/server.key" >>"$TMP/daemon.log" 2>&1 &
DPID=$!
wait_tls
S="https://127.0.0.1:$PORT"
code=$(curl -s --cacert "$TMP/server.pem" -o /dev/null -w '%{http_code} %{ssl_verify_result}' "$S/healthz")
check tls_verified_with_cacert [ "$code" = "200 0" ]
phantom "$TMP/s.nii.gz" 8
code=$(curl -s --cacert "$TMP/server.pem" -o "$TMP/up.json" -w '%{http_code}' -H "$AA" \
    -H 'Content-Type: application/octet-stream' --data-binary @"$TMP/s.nii.gz" "$S/v1/volumes")
VOL=$(jget id "$TMP/up.json")
code2=$(curl -s --cacert "$TMP/server.pem" -o "$TMP/get.json" -w '%{http_code}' -H "$AA" "$S/v1/volumes/$VOL")
if [ "$code" = 201 ] && [ "$code2" = 200 ] && [ "$(jget id "$TMP/get.json")" = "$VOL" ]; then
    pass tls_upload_and_get
else
    fail tls_upload_and_get "$code $code2"
fi
curl -s --cacert "$TMP/other.pem" -o /dev/null "$S/healthz"
rc=$?
if [ $rc = 60 ] || [ $rc = 35 ]; then pass tls_other_ca_refused; else fail tls_other_ca_refused "curl exit $rc"; fi
plain=$(curl -s -o /dev/null -w '%{http_code}' --max-time 5 "http://127.0.0.1:$PORT/healthz")
check tls_no_plain_http [ "$plain" != 200 ]
stop_daemon
check tls_clean_exit [ "$DRC" = 0 ]

# The same pair through the environment.
PORT=$(free_port)
VOXTET_TLS_CERT="$TMP/server.pem" VOXTET_TLS_KEY="$TMP/server.key" \
    "$VD" --listen "127.0.0.1:$PORT" --data-dir "$TMP/var" --workers 1 >>"$TMP/daemon.log" 2>&1 &
DPID=$!
if wait_tls; then pass tls_from_environment; else fail tls_from_environment; fi
stop_daemon
check tls_sanitizers_clean sanitizer_clean

# Refused at start, with the reason.
refused() { # NAME PATTERN ARGS...
    _n=$1
    _p=$2
    shift 2
    "$VD" --listen "127.0.0.1:$(free_port)" --data-dir "$TMP/var" "$@" >"$TMP/start.log" 2>&1 &
    _pid=$!
    _i=0
    while kill -0 $_pid 2>/dev/null && [ $_i -lt 50 ]; do sleep 0.1; _i=$((_i + 1)); done
    if kill -0 $_pid 2>/dev/null; then
        kill -9 $_pid
        wait $_pid 2>/dev/null
        fail "$_n" "still running"
        return
    fi
    wait $_pid
    _rc=$?
    if [ $_rc -ne 0 ] && grep -q -i -E "$_p" "$TMP/start.log"; then
        pass "$_n"
    else
        fail "$_n" "rc=$_rc $(head -c 300 "$TMP/start.log")"
    fi
}
refused tls_mismatched_key_refused "key does not match the certificate" --tls-cert "$TMP/server.pem" --tls-key "$TMP/other.key"
refused tls_missing_file_refused "cannot read --tls-cert" --tls-cert "$TMP/nothere.pem" --tls-key "$TMP/server.key"
refused tls_half_pair_refused "go together" --tls-cert "$TMP/server.pem"
grep -h "" "$TMP/start.log" | head -n 1 | sed 's/^/# /'
finish
