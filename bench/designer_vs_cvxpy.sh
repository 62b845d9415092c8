#!/usr/bin/env bash
# dcmg paper mode against the same LMIs posed through cvxpy + Clarabel (bench/cvxpy_paper.py),
# on the same generated instances, in the same run, with per-stage and total ratios.
#
#   bench/designer_vs_cvxpy.sh        # N = 4 10, seed 1; cvxpy under a 240 s timeout, 8 GiB cap
#
# Both processes run with OPENBLAS_NUM_THREADS=1 unless it is set: Clarabel's PSD cones call
# BLAS/LAPACK on tiny matrices, and OpenBLAS's idle worker threads spin in sched_yield
# (perf: ~30 % of dcmg's samples in __schedule/sched_yield on this shared 2-core machine).
# OPENBLAS_NUM_THREADS=0 in the environment keeps OpenBLAS's own default.
source "$(dirname "$0")/common.sh"
SIZES=${SIZES:-"4 10"}
SEED=${SEED:-1}
TIMEOUT=${TIMEOUT:-240}
if [ "${OPENBLAS_NUM_THREADS:-1}" = 0 ]; then unset OPENBLAS_NUM_THREADS; else export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}; fi
echo "OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-(OpenBLAS default)}"
ensure_time
ensure_dcmg
ensure_venv
D=$OUT/cvxpy
mkdir -p "$D"
machine
for n in $SIZES; do
    l=$(lines_for "$n")
    grid=$D/grid-${n}dg-seed$SEED.json
    "$DCMG" generate --dgs "$n" --lines "$l" --seed "$SEED" -o "$grid" >/dev/null 2>&1
    echo
    echo "== $n DGs, $l lines (seed $SEED) =="
    /usr/bin/time -v -o "$D/$n-dcmg.time" "$DCMG" synthesize "$grid" --mode paper --allow-uncertified \
        -o "$D/$n-dcmg.design.json" 2>"$D/$n-dcmg.stderr" >/dev/null
    (ulimit -v 8388608; /usr/bin/time -v -o "$D/$n-cvxpy.time" timeout "$TIMEOUT" \
        "$PY" bench/cvxpy_paper.py "$grid" >"$D/$n-cvxpy.out" 2>"$D/$n-cvxpy.stderr")
    rc=$?
    "$PY" - "$D/$n-dcmg.stderr" "$D/$n-cvxpy.out" "$rc" "$TIMEOUT" "$D/$n-dcmg.time" "$D/$n-cvxpy.time" <<'PYEOF'
import re, sys
dstderr, cout, rc, timeout, dtime, ctime = sys.argv[1:]
rc, timeout = int(rc), float(timeout)
def rss(path):
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", open(path).read())
    return int(m.group(1)) / 1024 if m else float("nan")
d, dsum = {}, {}
for line in open(dstderr):
    m = re.match(r"\[\s*([^\]]+)\]\s+([0-9.]+) s\s+(.*)", line)
    if m:
        d[m.group(1)] = (float(m.group(2)), m.group(3))
c = {}
for line in open(cout):
    name, sec, summary = line.rstrip("\n").split(" ", 2)
    c[name] = (float(sec), summary)
print(f"{'stage':<8} {'dcmg s':>9} {'cvxpy s':>10} {'cvxpy/dcmg':>11}  dcmg | cvxpy")
tot_d = tot_c = 0.0
complete = True
for st in ("lines", "local", "global"):
    ds = d.get(st, (float("nan"), "-"))
    tot_d += ds[0]
    if st in c:
        tot_c += c[st][0]
        # the CLI prints milliseconds: a stage under 0.5 ms counts as 0.5 ms (ratio "≥")
        ge = ">=" if ds[0] < 0.0005 else "  "
        print(f"{st:<8} {ds[0]:>9.3f} {c[st][0]:>10.3f} {ge}{c[st][0] / max(ds[0], 0.0005):>8.1f}x  {ds[1][:70]} | {c[st][1][:70]}")
    else:
        complete = False
        why = f"timed out ({timeout:.0f} s)" if rc == 124 else f"failed (exit {rc})"
        print(f"{st:<8} {ds[0]:>9.3f} {why:>10}")
if complete:
    print(f"{'total':<8} {tot_d:>9.3f} {tot_c:>10.3f} {tot_c / tot_d:>10.1f}x   peak RSS dcmg {rss(dtime):.0f} MiB, cvxpy {rss(ctime):.0f} MiB")
else:
    lower = (tot_c + timeout - tot_c) / tot_d
    print(f"{'total':<8} {tot_d:>9.3f} {'>' + str(int(timeout)):>10} {'>' + format(lower, '.1f'):>10}x   "
          f"(cvxpy stopped at the timeout; peak RSS dcmg {rss(dtime):.0f} MiB, cvxpy {rss(ctime):.0f} MiB)")
PYEOF
done
