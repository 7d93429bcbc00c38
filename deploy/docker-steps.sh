#!/bin/sh
# The steps of deploy/Dockerfile in a plain shell, for machines without a
# Docker engine (tests/cli/deploy.sh runs it):
#
#   sh deploy/docker-steps.sh ROOT [release|debug]
#
# It reads the Dockerfile itself, so the two cannot drift apart:
#  1. build stage: the apt-get packages must be installed here (checked with
#     dpkg-query; nothing is installed); the COPY'd paths are copied to
#     ROOT/src, nothing else, so a file the build needs but the Dockerfile
#     does not copy makes this fail; then the stage's `make` line runs there
#     with DESTDIR=/out turned into ROOT/out.  In debug mode the build
#     directory build/debug is copied along (timestamps kept) and the
#     release build is skipped, so the test reuses the ASan binaries.
#  2. runtime stage: the apt-get packages must be installed; in release mode
#     every shared library the binaries need directly must come from one of
#     them (readelf + dpkg -S), which proves the runtime list complete.
#  3. run: the ENV lines are exported (VOXTET_LISTEN moved to a free
#     loopback port, VOXTET_DATA_DIR to ROOT/data, the VOLUME), the
#     ENTRYPOINT starts from ROOT/out as an unprivileged user (USER: as root
#     this is `nobody`, since no user is created on the host), the
#     HEALTHCHECK command must succeed, a token is made, a volume uploaded
#     into the data volume, and SIGTERM (STOPSIGNAL) must end it with 0.
# Prints one "step: ..." line per step; exits non-zero at the first failure.
set -u
ROOT=${1:?usage: docker-steps.sh ROOT [release|debug]}
MODE=${2:-release}
HERE=$(cd "$(dirname "$0")/.." && pwd)
DF="$HERE/deploy/Dockerfile"
die() { echo "docker-steps: $*" >&2; exit 1; }
mkdir -p "$ROOT" || die "cannot create $ROOT"
ROOT=$(cd "$ROOT" && pwd)

# Joined logical lines of one stage (1 = build, 2 = runtime).
stage() {
    awk -v want="$1" '
        /^FROM / { n++ }
        n == want {
            line = line $0
            if (sub(/\\$/, "", line)) next
            print line
            line = ""
        }' "$DF"
}
packages() { stage "$1" | sed -n 's/.*apt-get install -y --no-install-recommends \(.*\)/\1/p' | sed 's/&&.*//'; }

for s in 1 2; do
    pk=$(packages $s)
    [ -n "$pk" ] || die "no apt-get install line in stage $s of $DF"
    for p in $pk; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' ||
            die "stage $s package $p is not installed here"
    done
    echo "step: stage $s packages present: $(echo $pk | wc -w)"
done

# ---- build stage ----
rm -rf "$ROOT/src" "$ROOT/out" "$ROOT/data"
mkdir -p "$ROOT/src"
stage 1 | sed -n 's/^COPY \(.*\) [^ ]*$/\1/p' | while read -r srcs; do
    for p in $srcs; do
        cp -a "$HERE/$p" "$ROOT/src/" || exit 1
    done
done || die "a COPY source is missing"
echo "step: build context copied: $(ls "$ROOT/src" | tr '\n' ' ')"
run=$(stage 1 | sed -n 's/^RUN \(make .*\)$/\1/p')
[ -n "$run" ] || die "no RUN make line in the build stage"
run=$(echo "$run" | sed "s|DESTDIR=/out|DESTDIR=$ROOT/out|")
if [ "$MODE" = debug ]; then
    mkdir -p "$ROOT/src/build"
    cp -a "$HERE/build/debug" "$ROOT/src/build/" || die "no build/debug to reuse"
    run=$(echo "$run" | sed 's/^make release && //; s/INSTALL_MODE=release/INSTALL_MODE=debug/')
fi
(cd "$ROOT/src" && sh -c "$run") >"$ROOT/build.log" 2>&1 ||
    { tail -n 20 "$ROOT/build.log" >&2; die "build stage failed: $run"; }
echo "step: build stage ran: $run"

# ---- runtime stage ----
ep=$(stage 2 | sed -n 's/^ENTRYPOINT \["\([^"]*\)".*/\1/p')
BIN="$ROOT/out$ep"
[ -x "$BIN" ] || die "ENTRYPOINT $ep is not in the installed tree"
if [ "$MODE" = release ]; then
    rt=$(packages 2)
    for b in "$BIN" "$(dirname "$BIN")/voxtet"; do
    for lib in $(readelf -d "$b" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p'); do
        path=$(ldd "$b" | sed -n "s|^[[:space:]]*$lib => \([^ ]*\) .*|\1|p")
        pkg=$(dpkg -S "$path" 2>/dev/null || dpkg -S "$(readlink -f "$path")" 2>/dev/null)
        pkg=$(echo "$pkg" | head -n 1 | cut -d: -f1)
        case " $rt libc6 libgcc-s1 " in
        *" $pkg "*) ;;
        *) die "$lib ($path, package '$pkg') is not in the runtime stage" ;;
        esac
    done
    done
    echo "step: every library of voxtetd and voxtet comes from the runtime stage"
fi

# ---- run ----
eval "$(stage 2 | sed -n 's/^ENV \([A-Z_]*\)=\(.*\)$/export \1="\2"/p')"
PORT=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export VOXTET_LISTEN="127.0.0.1:$PORT" VOXTET_DATA_DIR="$ROOT/data"
vol=$(stage 2 | sed -n 's/^VOLUME \["\(.*\)"\]/\1/p')
[ "$vol" = /var/lib/voxtet ] || die "VOLUME is '$vol'"
user=$(stage 2 | sed -n 's/^USER \(.*\)/\1/p')
[ -n "$user" ] && [ "$user" != root ] || die "USER is '$user'"
mkdir -m 0700 "$ROOT/data"
AS=""
if [ "$(id -u)" = 0 ]; then
    chown nobody:nogroup "$ROOT/data"
    chmod o+x "$ROOT" # nobody must reach ROOT/data and ROOT/out
    AS="setpriv --reuid=nobody --regid=nogroup --clear-groups"
fi
$AS "$BIN" >"$ROOT/daemon.log" 2>&1 &
PID=$!
hc=$(stage 2 | sed -n 's/^HEALTHCHECK .* CMD \(.*\)$/\1/p' | sed "s|127.0.0.1:8080|127.0.0.1:$PORT|")
[ -n "$hc" ] || die "no HEALTHCHECK CMD"
i=0
until sh -c "$hc" 2>/dev/null; do
    i=$((i + 1))
    if [ $i -ge 100 ] || ! kill -0 $PID 2>/dev/null; then
        kill $PID 2>/dev/null
        tail -n 5 "$ROOT/daemon.log" >&2
        die "HEALTHCHECK never passed: $hc"
    fi
    sleep 0.1
done
echo "step: running as $($AS id -un), HEALTHCHECK passes: $hc"
TOKEN=$($AS "$BIN" token create --name steps) || die "token create failed"
"$ROOT/out/usr/local/bin/voxtet" phantom sphere -o "$ROOT/s.nii.gz" --n 8 >/dev/null ||
    die "voxtet phantom failed"
code=$(curl -s -o "$ROOT/up.json" -w '%{http_code}' -H "Authorization: Bearer $TOKEN" \
    -H 'Content-Type: application/octet-stream' --data-binary @"$ROOT/s.nii.gz" \
    "http://127.0.0.1:$PORT/v1/volumes")
[ "$code" = 201 ] || { kill $PID; die "upload answered $code"; }
owner=$(stat -c %U "$ROOT/data/voxtetd.db")
echo "step: upload stored in the data volume (database owned by $owner)"
kill -TERM $PID
wait $PID
rc=$?
[ $rc = 0 ] || die "exit status $rc after SIGTERM"
echo "step: SIGTERM: exit 0"
