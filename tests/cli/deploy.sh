#!/bin/sh
# The files of deploy/, exercised: `make install` with PREFIX and DESTDIR
# (layout, modes, @PREFIX@ filled in, an edited env file kept, the
# installed voxtetd finding its migrations), the systemd unit through
# `systemd-analyze verify` (with a misspelt key as the control that it
# complains) and `systemd-analyze security --offline` (exposure at most
# 2.5), the env file against `voxtetd --help` (every variable documented,
# nothing unknown set) and a daemon started from it, and the Dockerfile's
# steps through deploy/docker-steps.sh (debug binaries, as an unprivileged
# user, HEALTHCHECK, upload into the data volume, SIGTERM).
B=${VOXTET_BUILD:-build/debug}
MODE=$(basename "$B")
PY=/usr/bin/python3
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }
check() {
    _n=$1
    shift
    if "$@"; then pass "$_n"; else fail "$_n"; fi
}
T=$(mktemp -d /tmp/vt-deploy-XXXXXX)
DPID=""
trap '[ -n "$DPID" ] && kill -9 $DPID 2>/dev/null; rm -rf "$T"' EXIT
trap 'exit 1' INT TERM

# ---- make install into a staging root ----
if make -s --no-print-directory install PREFIX=/usr DESTDIR="$T/dest" INSTALL_MODE="$MODE" \
    >"$T/install.log" 2>&1; then pass install_runs; else fail install_runs "$(tail -n 5 "$T/install.log")"; fi
D="$T/dest"
ok=1
for f in usr/bin/voxtet usr/bin/voxtetd; do [ -x "$D/$f" ] || ok=0; done
for f in usr/share/voxtet/migrations/001_init.sql usr/share/doc/voxtet/README.md \
    usr/lib/systemd/system/voxtetd.service etc/voxtet/voxtetd.env; do [ -f "$D/$f" ] || ok=0; done
check install_layout [ $ok = 1 ]
check install_env_mode [ "$(stat -c %a "$D/etc/voxtet/voxtetd.env")" = 640 ]
if grep -q '^ExecStart=/usr/bin/voxtetd ' "$D/usr/lib/systemd/system/voxtetd.service" &&
    ! grep -q '@PREFIX@' "$D/usr/lib/systemd/system/voxtetd.service"; then
    pass install_unit_prefix_filled
else
    fail install_unit_prefix_filled
fi
echo "VOXTET_WORKERS=7" >>"$D/etc/voxtet/voxtetd.env"
make -s --no-print-directory install PREFIX=/usr DESTDIR="$D" INSTALL_MODE="$MODE" >"$T/install2.log" 2>&1
check install_keeps_env [ "$(tail -n 1 "$D/etc/voxtet/voxtetd.env")" = VOXTET_WORKERS=7 ]
# The installed daemon finds PREFIX/share/voxtet/migrations by itself.
if (cd / && "$D/usr/bin/voxtetd" token create --name t --data-dir "$T/tokdata") | grep -q '^vtk_'; then
    pass installed_finds_migrations
else
    fail installed_finds_migrations
fi

# ---- systemd unit ----
if command -v systemd-analyze >/dev/null; then
    # ExecStart must exist for verify: a PREFIX without DESTDIR.
    make -s --no-print-directory install PREFIX="$T/prefix" SYSCONFDIR="$T/etc" \
        INSTALL_MODE="$MODE" >/dev/null 2>&1
    U="$T/prefix/lib/systemd/system/voxtetd.service"
    out=$(systemd-analyze verify "$U" 2>&1)
    if [ -z "$out" ]; then pass unit_verify_clean; else fail unit_verify_clean "$out"; fi
    sed 's/^NoNewPrivileges=/NoNewPrivilege=/' "$U" >"$T/typo.service"
    systemd-analyze verify "$T/typo.service" 2>&1 | grep -q "Unknown key" &&
        pass unit_verify_catches_typo || fail unit_verify_catches_typo
    sec=$(systemd-analyze security --offline=yes "$U" 2>/dev/null |
        sed -n 's/.*Overall exposure level for voxtetd.service: \([0-9.]*\).*/\1/p')
    echo "# systemd-analyze security exposure: $sec"
    check unit_exposure_low $PY -c "import sys; sys.exit(0 if 0 < float('${sec:-99}') <= 2.5 else 1)"
else
    echo "# systemd-analyze not available: unit checks skipped"
fi
ok=1
for k in DynamicUser=yes ProtectSystem=strict NoNewPrivileges=yes StateDirectory=voxtet \
    EnvironmentFile=/etc/voxtet/voxtetd.env; do
    grep -q "^$k\$" deploy/voxtetd.service || { ok=0; echo "# unit lacks $k"; }
done
check unit_sandboxing_keys [ $ok = 1 ]

# ---- env file ----
"$B/voxtetd" --help 2>&1 | sed -n 's/^  --[a-z-]* *\(VOXTET_[A-Z_]*\) .*/\1/p' | sort >"$T/vars"
missing=""
for v in $(cat "$T/vars"); do
    grep -q "^#\{0,1\}$v=" deploy/voxtetd.env || missing="$missing $v"
done
check env_documents_every_variable [ -z "$missing" ] || echo "# undocumented:$missing"
unknown=""
for v in $(sed -n 's/^\(VOXTET_[A-Z_]*\)=.*/\1/p' deploy/voxtetd.env); do
    grep -qx "$v" "$T/vars" || unknown="$unknown $v"
done
check env_sets_only_known_variables [ -z "$unknown" ]
check env_each_variable_has_comment $PY - deploy/voxtetd.env <<'PYEOF'
import re, sys
lines = open(sys.argv[1]).read().split('\n')
for i, l in enumerate(lines):
    if re.match(r'^#?VOXTET_[A-Z_]+=', l):
        j = i - 1
        while j >= 0 and re.match(r'^#?VOXTET_[A-Z_]+=', lines[j]):
            j -= 1
        assert j >= 0 and lines[j].startswith('# '), l
PYEOF
PORT=$($PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
(
    set -a
    . ./deploy/voxtetd.env
    set +a
    exec "$B/voxtetd" --listen "127.0.0.1:$PORT" --data-dir "$T/envdata" --workers 1
) >"$T/env.log" 2>&1 &
DPID=$!
i=0
until curl -s -o /dev/null "http://127.0.0.1:$PORT/healthz" || [ $i -ge 100 ]; do sleep 0.1; i=$((i + 1)); done
check env_file_daemon_starts curl -sf -o /dev/null "http://127.0.0.1:$PORT/readyz"
kill -TERM $DPID
wait $DPID
rc=$?
DPID=""
check env_file_daemon_clean_exit [ $rc = 0 ]

# ---- Dockerfile, by its steps ----
chmod 711 "$T" # the unprivileged user of the steps must reach T/docker
if sh deploy/docker-steps.sh "$T/docker" debug >"$T/steps.log" 2>&1; then
    pass docker_steps
else
    fail docker_steps "$(tail -n 3 "$T/steps.log")"
fi
sed 's/^/# /' "$T/steps.log"
check dockerfile_two_debian12_stages [ "$(grep -c '^FROM debian:12' deploy/Dockerfile)" = 2 ]
check dockerfile_healthz sh -c "grep -A1 '^HEALTHCHECK' deploy/Dockerfile | grep -q 'CMD curl .*/healthz'"
[ $fails -eq 0 ]
