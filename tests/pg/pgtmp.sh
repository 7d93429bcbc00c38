#!/bin/sh
# A throw-away PostgreSQL 15 server for the tests (Debian postgresql-15):
#   pgtmp.sh start DIR   initdb in DIR, start on a free 127.0.0.1 port, create
#                        the database "voxtet"; prints its postgresql:// URL
#   pgtmp.sh stop DIR    stops it (fast shutdown) and removes its files
#   pgtmp.sh restart DIR stops and starts it again on the same port
#   pgtmp.sh down DIR / up DIR   the two halves of restart
#   pgtmp.sh available   exit 0 when the server binaries are installed
# The server runs as an unprivileged user: initdb refuses root, so as root
# it runs as `nobody`, in a directory of its own under /tmp (DIR, often
# inside a private temporary directory, only records where: DIR/home).
# Trust authentication on loopback only; the socket lives in that home.
set -e
PGBIN=${PGBIN:-/usr/lib/postgresql/15/bin}
# Tests run with fsync off (nothing to keep); benchmarks set PG_FSYNC=on.
FSYNC=${PG_FSYNC:-off}
cmd=$1
dir=$2
as_user() {
    if [ "$(id -u)" = 0 ]; then
        runuser -u nobody -- "$@"
    else
        "$@"
    fi
}
case "$cmd" in
available)
    [ -x "$PGBIN/initdb" ] && [ -x "$PGBIN/pg_ctl" ]
    ;;
start)
    mkdir -p "$dir"
    home=$(mktemp -d /tmp/vt-pgdata-XXXXXX)
    [ "$(id -u)" = 0 ] && chown nobody "$home"
    echo "$home" >"$dir/home"
    dir=$home
    as_user "$PGBIN/initdb" -D "$dir/data" -U voxtet --auth=trust -E UTF8 \
        --no-sync >"$dir/initdb.log" 2>&1
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    echo "$port" >"$dir/port"
    as_user "$PGBIN/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
        -o "-h 127.0.0.1 -p $port -k $dir -c fsync=$FSYNC -c max_connections=200" \
        start >/dev/null
    as_user "$PGBIN/psql" -h 127.0.0.1 -p "$port" -U voxtet -d postgres -q \
        -c "CREATE DATABASE voxtet" >/dev/null
    echo "postgresql://voxtet@127.0.0.1:$port/voxtet"
    ;;
stop)
    [ -f "$dir/home" ] || exit 0
    home=$(cat "$dir/home")
    case "$home" in /tmp/vt-pgdata-*) ;; *) exit 1 ;; esac
    [ -d "$home/data" ] && as_user "$PGBIN/pg_ctl" -D "$home/data" -m fast -w stop \
        >/dev/null 2>&1 || true
    rm -rf "$home" "$dir/home"
    ;;
restart | down | up)
    dir=$(cat "$dir/home")
    port=$(cat "$dir/port")
    [ "$cmd" = up ] || as_user "$PGBIN/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    [ "$cmd" = down ] && exit 0
    as_user "$PGBIN/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
        -o "-h 127.0.0.1 -p $port -k $dir -c fsync=$FSYNC -c max_connections=200" \
        start >/dev/null
    ;;
*)
    echo "usage: pgtmp.sh start|stop|restart|down|up DIR | available" >&2
    exit 2
    ;;
esac
