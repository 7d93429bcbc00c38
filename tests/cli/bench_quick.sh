#!/bin/sh
# Smoke run of the benchmark report: `tests/bench/run.sh --quick` on the
# build under test (small phantoms, a few TELM values) into a temporary
# directory; checks that the report, the CSV tables and the raw JSON exist
# and are not empty, that the report has each section, and that the CSV
# rows hold sane numbers.  Timing is never checked.
B=${VOXTET_BUILD:-build/debug}
PY=/usr/bin/python3
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT INT TERM

if sh tests/bench/run.sh "$B" --quick --out "$T/out" >"$T/log" 2>&1; then
    pass bench_quick_runs
else
    fail bench_quick_runs "$(tail -n 20 "$T/log")"
    exit 1
fi
for f in report.md fig6.csv fig4.csv fig4_staged.csv fig4_staged2.csv fig4_staged2h.csv fig7.csv trunk.csv timing.csv runs.csv bench.json shape.md shape.json budget.md; do
    if [ -s "$T/out/$f" ]; then pass "bench_quick_file $f"; else fail "bench_quick_file $f" missing; fi
done
cat >"$T/check.py" <<'EOF'
import csv, json, math, os, sys
d = sys.argv[1]
rep = open(os.path.join(d, "report.md")).read()
for s in ("Figure 6", "Figure 4a/4b", "Figure 7", "Tables II-IV", "Mesh timing", "Every run"):
    assert "## " + s in rep, "section %s missing" % s
sh = json.load(open(os.path.join(d, "shape.json")))
for ini in ("coarse", "dual"):
    r = sh["sphere"][ini]
    assert r["nt"] > 0 and 0 < r["in_band"] <= 1 and 0 < r["q_min"] <= 1, r
    assert r["nc_median"] <= r["nc_mean"] * 10 and 0 < r["inside"] < 4.2, r
bud = open(os.path.join(d, "budget.md")).read()
for s in ("Counts: target_tets alone", "Cost:", "Cost of jobs:", "Job creation:",
          "Recipes at equal counts"):
    assert "## " + s in bud, "budget section %s missing" % s
shp = open(os.path.join(d, "shape.md")).read()
assert "## Shape against the metric" in shp and "| voxtet, dual start |" in shp, "shape.md"
rows = list(csv.DictReader(open(os.path.join(d, "fig6.csv"))))
assert len(rows) >= 2, "fig6 rows"
for r in rows:
    assert int(r["tets"]) > 0 and int(r["vertices"]) > 0, r
    assert 0 < float(r["len_mean"]) < 3, r
rows = list(csv.DictReader(open(os.path.join(d, "fig4.csv"))))
assert {r["mode"] for r in rows} == {"aniso", "iso", "staged", "staged2", "staged2h"}, "fig4 modes"
for r in rows:
    assert 0 < float(r["inside_over_sphere"]) < 1.05, r
    assert math.isfinite(float(r["r2m_max_ratio"])), r
rows = list(csv.DictReader(open(os.path.join(d, "trunk.csv"))))
assert len(rows) == 6, "one row per structure"
for r in rows:
    for mode in ("aniso", "iso"):
        # the count matching stops within 5% unless its TELM runs ran out
        k, nt = int(r[mode + "_telm_runs"]), int(r[mode + "_tets"])
        assert 0 <= k <= 4 and (k == 4 or abs(nt / int(r["target"]) - 1) <= 0.05), r
b = json.load(open(os.path.join(d, "bench.json")))
assert 0 < b["dual_inside"] < 4 / 3 * math.pi, "dual inside volume"
assert not os.path.exists(os.path.join(d, "work")), "scratch meshes left behind"
EOF
if out=$("$PY" "$T/check.py" "$T/out" 2>&1); then
    pass bench_quick_contents
else
    fail bench_quick_contents "$out"
fi
[ "$fails" -eq 0 ]
