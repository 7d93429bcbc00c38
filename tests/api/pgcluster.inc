# Sourced after common.inc by the tests of several nodes on one PostgreSQL:
#   pg_cluster NAME   a real PostgreSQL 15 (tests/pg/pgtmp.sh) in $TMP/pg,
#                     stopped at exit with every node; sets PG and $TMP/var.
#                     Without the server binaries: a SKIP line and exit 0.
#   start_node NAME [FLAGS...]  a node on a free port (NODE_FLAGS, then
#                     FLAGS), log $TMP/NAME.log; sets NAME_URL and NAME_PID
#                     (without waiting for it to be up).
#   wait_up URL       until its /healthz answers (15 s at most).
#   psql_q SQL        one statement on the database, unaligned.
PGTMP="$(dirname "$0")/../pg/pgtmp.sh"
NODE_PIDS=""
NODE_FLAGS=""
cluster_cleanup() {
    [ -n "$NODE_PIDS" ] && kill -9 $NODE_PIDS 2>/dev/null
    sh "$PGTMP" stop "$TMP/pg"
    cleanup
}
pg_cluster() {
    if ! sh "$PGTMP" available; then
        echo "SKIP $1: PostgreSQL 15 server binaries not installed (deploy/deps.sh installs postgresql-15)"
        exit 0
    fi
    trap cluster_cleanup EXIT
    PG=$(sh "$PGTMP" start "$TMP/pg") || { fail pg_start; exit 1; }
    mkdir -p "$TMP/var"
}
psql_q() { psql "$PG" -Atq -c "$1"; }
start_node() {
    _n=$1
    shift
    _p=$(free_port)
    "$VD" --listen "127.0.0.1:$_p" --data-dir "$TMP/var" --store "$PG" --node-id "$_n" \
        $NODE_FLAGS "$@" >>"$TMP/$_n.log" 2>&1 &
    eval "${_n}_PID=$!"
    eval "${_n}_URL=http://127.0.0.1:$_p"
    NODE_PIDS="$NODE_PIDS $!"
}
wait_up() {
    _i=0
    while [ $_i -lt 150 ]; do
        curl -s -o /dev/null "$1/healthz" && return 0
        sleep 0.1
        _i=$((_i + 1))
    done
    return 1
}
