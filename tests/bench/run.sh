#!/bin/sh
# The paper's experiments regenerated as a report (issue 5):
#
#   sh tests/bench/run.sh BUILD [--quick] [--out DIR]
#
# BUILD holds voxtet (and tests/bench/metric_bench for the full run); the
# report, plots, CSV and raw JSON go to DIR (default tests/bench/out).
# The full run (make bench, release build) takes under 20 minutes on two
# cores, plus the shape section (shape.py, about 5 minutes; with MMG3D=path
# to an mmg3d binary, Mmg runs side by side: 15 minutes more) and the budget
# section (budget.py, about 60 minutes); --quick (small phantoms, two TELM values, 2,000 samples) is the
# smoke run of tests/cli/bench_quick.sh.  The work lives in bench.py (next
# to this file) and the plot scripts fig4a.gp / fig4b.gp.  Benchmarks never
# fail on time; the exit status is non-zero only when a run fails.
B=${1:-build/release}
[ $# -gt 0 ] && shift
quick=""
out=""
while [ $# -gt 0 ]; do
    case $1 in
    --quick) quick=--quick ;;
    --out)
        [ $# -ge 2 ] || { echo "run.sh: --out needs a directory" >&2; exit 2; }
        out=$2
        shift
        ;;
    *) echo "usage: run.sh BUILD [--quick] [--out DIR]" >&2; exit 2 ;;
    esac
    shift
done
here=$(dirname "$0")
out=${out:-$here/out}
if [ ! -x "$B/voxtet" ]; then
    echo "run.sh: $B/voxtet not built (make bench builds it)" >&2
    exit 2
fi
mkdir -p "$out" || exit 2
# the meshes of the runs are scratch: only the report and numbers are kept
/usr/bin/python3 "$here/bench.py" "$B" "$out" $quick
rc=$?
# Shape against the metric, next to Mmg when MMG3D names an mmg3d binary
# (built apart from the project; the recorded figures stand in otherwise).
/usr/bin/python3 "$here/shape.py" "$B" "$out" $quick ${MMG3D:+--mmg "$MMG3D"} ||
    rc=1
# Element budgets: target_tets counts, cost, job creation, recipes.
/usr/bin/python3 "$here/budget.py" "$B" "$out" $quick || rc=1
rm -rf "$out/work"
exit $rc
