#!/usr/bin/env bash
# The main job: synthesise a certified controller for shipped microgrids and package each
# as an FMI 2.0 co-simulation FMU in out/.
#   scripts/run.sh                      paper-4dg and paper-10dg (hard graph)
#   scripts/run.sh examples/x.json ...  the given microgrids
# Environment: MODE (certified|paper|local, default certified), GRAPH (hard|soft, default hard).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
mode=${MODE:-certified}
graph=${GRAPH:-hard}
grids=("$@")
((${#grids[@]})) || grids=(examples/paper-4dg.json examples/paper-10dg.json)
cargo build --release --locked
mkdir -p out
for grid in "${grids[@]}"; do
    name=$(basename "$grid" .json)
    echo "== $name: Theorem 1"
    ./target/release/dcmg equilibrium "$grid"
    echo "== $name: synthesis ($mode, $graph graph)"
    ./target/release/dcmg synthesize "$grid" --mode "$mode" --graph "$graph" -o "out/$name.design.json"
    echo "== $name: FMU"
    ./target/release/dcmg package "out/$name.design.json" -o "out/$name.fmu"
done
echo "FMUs in out/: $(cd out && ls *.fmu | tr '\n' ' ')"
