#!/usr/bin/env bash
# The criterion benches of the hot paths (one model step with the step matrix cached, the
# matrix-exponential build, the paper-mode LMI stages and their assembly), plus the
# criterion-free `step` micro benchmark. Prints criterion's "time: [low mid high]" lines.
#
#   bench/cargo_benches.sh
source "$(dirname "$0")/common.sh"
machine
for spec in "dcmg-fmu hot" "dcmg-fmu step" "dcmg-designer lmi"; do
    set -- $spec
    echo
    echo "== cargo bench -p $1 --bench $2 =="
    cargo bench -q -p "$1" --bench "$2" 2>/dev/null | grep -vE '^\s*$|^(Found|Benchmarking|  [0-9]+ \(|change:|No change|Performance|Change within)' |
        grep -vE '^\s+(change|Performance)'
done
