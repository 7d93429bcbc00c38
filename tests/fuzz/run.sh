#!/bin/sh
# `make fuzz` runs this as `sh tests/fuzz/run.sh build/fuzz SECONDS`: each
# libFuzzer target in turn for SECONDS (FUZZ_SECONDS, default 60) under
# ASan/UBSan, starting from the committed seeds (tests/fuzz/corpus/NAME)
# and the committed regressions (tests/fuzz/regressions/NAME), growing a
# working corpus in build/fuzz/corpus/NAME.  A crash, leak, timeout or
# broken property leaves its input in build/fuzz/artifacts/NAME/; commit it
# under tests/fuzz/regressions/NAME/ (the replay test picks it up) and fix
# the cause.  Prints one line per target with executions and coverage and
# exits non-zero if any target failed.
B=${1:-build/fuzz}
SECS=${2:-60}
rc=0
for t in "$B"/tests/fuzz/*_fuzz; do
    [ -x "$t" ] || continue
    name=$(basename "$t" _fuzz)
    work="$B/corpus/$name"
    art="$B/artifacts/$name"
    mkdir -p "$work" "$art"
    seeds="tests/fuzz/corpus/$name"
    regs="tests/fuzz/regressions/$name"
    [ -d "$regs" ] || regs=""
    log="$B/$name.log"
    ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=1 \
        "$t" -max_total_time="$SECS" -timeout=10 -rss_limit_mb=1536 -max_len=4096 \
        -print_final_stats=1 -artifact_prefix="$art/" "$work" "$seeds" $regs >"$log" 2>&1
    r=$?
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log")
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -n 1)
    if [ $r -eq 0 ]; then
        echo "PASS fuzz_$name: ${execs:-?} runs in ${SECS}s, $cov"
    else
        echo "FAIL fuzz_$name: exit $r, input in $art/ (log $log)"
        grep -E 'ERROR|SUMMARY|property violated' "$log" | head -n 5
        rc=1
    fi
done
exit $rc
