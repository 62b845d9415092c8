#!/usr/bin/env bash
# Every benchmark in sequence (≈ 10–15 min on the 2-core machine); output tee'd to
# bench/out/all.txt. Benchmarks are run on purpose, never by cargo test, pytest or CI.
source "$(dirname "$0")/common.sh"
{
    date -u
    machine
    for s in designer_scaling designer_vs_cvxpy fmu_stepping cargo_benches; do
        echo
        echo "######## bench/$s.sh"
        bash "bench/$s.sh"
    done
} 2>&1 | tee "$OUT/all.txt"
