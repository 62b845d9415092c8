#!/usr/bin/env bash
# Designer scaling: `dcmg generate --dgs N --lines ≈2.4N --seed S`, then
# `dcmg synthesize --mode certified` and `--mode paper` with wall time per stage (the CLI's
# stage lines on stderr), total wall time and peak RSS (/usr/bin/time -v), each run under a
# timeout. Prints one row per (N, mode); raw logs in bench/out/designer/.
#
#   bench/designer_scaling.sh                  # N = 4 10 20 50 100, seed 1
#   SIZES="4 10" SEED=2 TIMEOUT=60 bench/designer_scaling.sh
source "$(dirname "$0")/common.sh"
SIZES=${SIZES:-"4 10 20 50 100"}
SEED=${SEED:-1}
TIMEOUT=${TIMEOUT:-120}        # seconds per run for N < 100
TIMEOUT_100=${TIMEOUT_100:-180} # seconds per run for N >= 100
MODES=${MODES:-"certified paper"}
ensure_time
ensure_dcmg
D=$OUT/designer
mkdir -p "$D"
TSV=$OUT/designer.tsv
machine
printf 'N\tlines\tmode\tstatus\twall_s\tpeak_MiB\tstages\n' | tee "$TSV"
for n in $SIZES; do
    l=$(lines_for "$n")
    grid=$D/grid-${n}dg-seed$SEED.json
    "$DCMG" generate --dgs "$n" --lines "$l" --seed "$SEED" -o "$grid" >/dev/null 2>&1
    t=$TIMEOUT
    [ "$n" -ge 100 ] && t=$TIMEOUT_100
    for mode in $MODES; do
        base=$D/${n}dg-$mode
        /usr/bin/time -v -o "$base.time" timeout "$t" "$DCMG" synthesize "$grid" \
            --mode "$mode" --allow-uncertified -o "$base.design.json" 2>"$base.stderr" >/dev/null
        rc=$?
        wall=$(sed -n 's/.*Elapsed (wall clock) time (h:mm:ss or m:ss): //p' "$base.time" |
            awk -F: '{ s = 0; for (i = 1; i <= NF; i++) s = s * 60 + $i; printf "%.2f", s }')
        rss=$(awk '/Maximum resident set size/ { printf "%.1f", $NF / 1024 }' "$base.time")
        if grep -q 'Command terminated by signal\|exit status: 124' "$base.time" || [ "$rc" -eq 124 ]; then
            status="timed out (${t} s)"
        elif [ "$rc" -ne 0 ]; then
            status="failed (exit $rc: $(grep -m1 '^error' "$base.stderr" | cut -c1-80))"
        elif grep -q 'certificate HOLDS\|certificate holds' "$base.stderr"; then
            status="certified"
        else
            status="not certified"
        fi
        stages=$(sed -nE 's/^\[ *([^]]+)\] +([0-9.]+) s .*/\1=\2/p' "$base.stderr" | paste -sd' ')
        printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$n" "$l" "$mode" "$status" "$wall" "$rss" "$stages" | tee -a "$TSV"
    done
done
