#!/usr/bin/env bash
# The main job on a shipped example: solve Theorem 1 for paper-4dg, synthesise a design and
# write it to out/. Usage: scripts/run.sh [microgrid.json]   (default examples/paper-4dg.json)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
grid=${1:-examples/paper-4dg.json}
name=$(basename "$grid" .json)
cargo build --release --locked
mkdir -p out
./target/release/dcmg equilibrium "$grid"
./target/release/dcmg synthesize "$grid" --mode local --allow-uncertified -o "out/$name.design.json"
