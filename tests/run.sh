#!/bin/sh
# Runs every test: the cmocka binaries under $B/tests, then the script tests
# (tests/cli/*.sh, tests/api/*.sh, tests/ui/*.sh), which drive the real
# binaries (tests/ui: the dashboard in headless chromium).  Each
# script prints "PASS name" / "FAIL name" lines.  Ends with one line
# "N passed, N failed" and a non-zero exit if anything failed.
B=${1:-build/debug}
export VOXTET_BUILD="$B"
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
passed=0
failed=0
failures=""
log=$(mktemp)
for t in "$B"/tests/core/*_test "$B"/tests/server/*_test; do
    [ -x "$t" ] || continue
    "$t" >"$log" 2>&1
    rc=$?
    cat "$log"
    # A binary may run several groups (one suite on two backends): sum them.
    p=$(sed -n 's/^\[  PASSED  \] \([0-9]*\) test.*/\1/p' "$log" | awk '{s += $1} END {print s + 0}')
    f=$(sed -n 's/^\[  FAILED  \] \([0-9]*\) test.*/\1/p' "$log" | awk '{s += $1} END {print s + 0}')
    passed=$((passed + ${p:-0}))
    failed=$((failed + ${f:-0}))
    if [ "$rc" -ne 0 ] && [ "${f:-0}" -eq 0 ]; then
        failed=$((failed + 1))
        failures="$failures $(basename "$t")(exit $rc)"
    elif [ "${f:-0}" -ne 0 ]; then
        failures="$failures $(basename "$t")"
    fi
done
for s in tests/cli/*.sh tests/api/*.sh tests/ui/*.sh; do
    [ -f "$s" ] || continue
    echo "== $s"
    sh "$s" >"$log" 2>&1
    rc=$?
    cat "$log"
    p=$(grep -c '^PASS ' "$log")
    f=$(grep -c '^FAIL ' "$log")
    passed=$((passed + p))
    failed=$((failed + f))
    if [ "$rc" -ne 0 ] && [ "$f" -eq 0 ]; then
        failed=$((failed + 1))
        failures="$failures $s(exit $rc)"
    elif [ "$f" -ne 0 ]; then
        failures="$failures $s"
    fi
done
rm -f "$log"
[ -n "$failures" ] && echo "failing:$failures"
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ] && [ "$passed" -gt 0 ]
