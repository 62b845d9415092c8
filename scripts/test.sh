#!/usr/bin/env bash
# Run every test: the Rust unit and integration tests of the whole workspace, then the
# Python tests (fmpy, fmutool, libcosim, numpy/scipy cross-checks) against the release build.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
echo "== cargo build --release"
cargo build --release --workspace --locked
echo "== cargo test --release --workspace"
cargo test --release --workspace --locked
echo "== pytest tests/python"
.venv/bin/python -m pytest -q --durations=15 tests/python
