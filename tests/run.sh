#!/bin/sh
# Runs every test: the cmocka binaries under $B/tests, then the script tests
# (tests/cli/*.sh, tests/api/*.sh, tests/ui/*.sh), which drive the real
# binaries (tests/ui: the dashboard in headless chromium).  Each
# script prints "PASS name" / "FAIL name" lines.
#
#   sh tests/run.sh [BUILD] [NAME...]
#
# NAMEs (a binary's or a script's base name, without .sh) restrict the run.
# VOXTET_TEST_JOBS tests run at once (default: the number of cores); every
# test picks its own free ports and temporary directories, so they do not
# meet.  Each test's output is printed whole when it ends, with its time;
# the run ends with the slowest tests and one line "N passed, N failed",
# and a non-zero exit if anything failed.
B=${1:-build/debug}
[ $# -gt 0 ] && shift
export VOXTET_BUILD="$B"
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
jobs=${VOXTET_TEST_JOBS:-$(nproc 2>/dev/null || echo 1)}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT INT TERM

# The list, slowest first where known, so that the long ones do not end
# the run alone.
slow="adapt_test ops_test bench_quick cluster spectrum_test dicom mesh webhooks fairness"
slow="$slow dashboard crash eval jobstore_test killpoints"
all=""
for t in "$B"/tests/core/*_test "$B"/tests/server/*_test \
    tests/cli/*.sh tests/api/*.sh tests/ui/*.sh; do
    [ -f "$t" ] || continue
    all="$all $t"
done
selected() {
    [ -z "$names" ] && return 0
    n=$(basename "$1" .sh)
    for w in $names; do [ "$w" = "$n" ] && return 0; done
    return 1
}
names="$*"
list=""
for s in $slow; do
    for t in $all; do
        [ "$(basename "$t" .sh)" = "$s" ] && selected "$t" && list="$list $t"
    done
done
for t in $all; do
    case "$list " in *" $t "*) continue ;; esac
    selected "$t" && list="$list $t"
done
[ -n "$list" ] || { echo "run.sh: no test matches: $names" >&2; exit 2; }

# One test: its output to $out/KEY.log, exit status and seconds beside it.
cat >"$out/one.sh" <<'EOF'
t=$1
out=$2
key=$(echo "$t" | tr '/.' '__')
start=$(date +%s)
case $t in
*.sh) sh "$t" >"$out/$key.log" 2>&1 ;;
*) "$t" >"$out/$key.log" 2>&1 ;;
esac
echo $? >"$out/$key.rc"
end=$(date +%s)
echo $((end - start)) >"$out/$key.secs"
{
    echo "== $t ($((end - start)) s)"
    cat "$out/$key.log"
} >"$out/$key.done"
# One writer at a time on the terminal.
while ! mkdir "$out/lock" 2>/dev/null; do sleep 0.05; done
cat "$out/$key.done"
rmdir "$out/lock"
EOF
for t in $list; do echo "$t"; done | xargs -P "$jobs" -I{} sh "$out/one.sh" {} "$out"

passed=0
failed=0
failures=""
for t in $list; do
    key=$(echo "$t" | tr '/.' '__')
    log="$out/$key.log"
    if [ ! -f "$out/$key.rc" ]; then
        failed=$((failed + 1))
        failures="$failures $(basename "$t")(did not run)"
        continue
    fi
    rc=$(cat "$out/$key.rc")
    case $t in
    *.sh)
        p=$(grep -c '^PASS ' "$log")
        f=$(grep -c '^FAIL ' "$log")
        ;;
    *)
        # A binary may run several groups (one suite on two backends): sum them.
        p=$(sed -n 's/^\[  PASSED  \] \([0-9]*\) test.*/\1/p' "$log" | awk '{s += $1} END {print s + 0}')
        f=$(sed -n 's/^\[  FAILED  \] \([0-9]*\) test.*/\1/p' "$log" | awk '{s += $1} END {print s + 0}')
        ;;
    esac
    passed=$((passed + ${p:-0}))
    failed=$((failed + ${f:-0}))
    if [ "$rc" -ne 0 ] && [ "${f:-0}" -eq 0 ]; then
        failed=$((failed + 1))
        failures="$failures $(basename "$t")(exit $rc)"
    elif [ "${f:-0}" -ne 0 ]; then
        failures="$failures $(basename "$t")"
    fi
done
echo "slowest:"
for t in $list; do
    key=$(echo "$t" | tr '/.' '__')
    [ -f "$out/$key.secs" ] && echo "$(cat "$out/$key.secs") $t"
done | sort -rn | head -12 | awk '{printf "  %5d s  %s\n", $1, $2}'
[ -n "$failures" ] && echo "failing:$failures"
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ] && [ "$passed" -gt 0 ]
