#!/usr/bin/env bash
# The main job: synthesise a certified controller for shipped microgrids and package each
# as an FMI 2.0 co-simulation FMU in out/.
#   scripts/run.sh                      paper-4dg and paper-10dg (hard graph), each with
#                                       its certificate with the converter limits
#   scripts/run.sh examples/x.json ...  the given microgrids
# Environment: MODE (certified|paper|local, default certified), GRAPH (hard|soft, default
# hard), LIMITS (1: also certify the loop with the converter limits, `--limits-certificate`;
# default 1 for the shipped grids, 0 for given ones: its SDP grows with the whole loop,
# minutes at 10 DGs).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
mode=${MODE:-certified}
graph=${GRAPH:-hard}
grids=("$@")
limits=${LIMITS:-0}
if ((${#grids[@]} == 0)); then
    grids=(examples/paper-4dg.json examples/paper-10dg.json)
    limits=${LIMITS:-1}
fi
extra=()
[[ $limits == 1 ]] && extra+=(--limits-certificate)
cargo build --release --locked
mkdir -p out
for grid in "${grids[@]}"; do
    name=$(basename "$grid" .json)
    echo "== $name: Theorem 1"
    ./target/release/dcmg equilibrium "$grid"
    echo "== $name: synthesis ($mode, $graph graph)"
    ./target/release/dcmg synthesize "$grid" --mode "$mode" --graph "$graph" "${extra[@]}" \
        -o "out/$name.design.json"
    echo "== $name: FMU"
    ./target/release/dcmg package "out/$name.design.json" -o "out/$name.fmu"
done
echo "FMUs in out/: $(cd out && ls *.fmu | tr '\n' ' ')"
