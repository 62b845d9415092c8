#!/usr/bin/env bash
# The FMU's shared library under valgrind memcheck (issue 7, items 2 and 3): the libloading
# integration tests of fmu/ffi/tests/ — random call sequences (plain and against the
# state-machine oracle), 100 instantiate/initialize/step/free lifecycles, 20 dlopen/dlclose
# cycles, the call-sequence table, bad values, FMU-state round trips and corrupt buffers,
# eight threads — each test binary run once under memcheck with full leak checking.
#
# Fails (non-zero exit) on any memcheck error: invalid reads/writes, use of uninitialised
# values, invalid frees, and "definitely" or "indirectly" lost blocks. Memory that is still
# reachable at exit (the test harness's statics, the callback structs the tests keep on
# purpose) is reported but is not an error.
#
# Usage: scripts/valgrind.sh            (a few minutes on 2 cores)
#   DCMG_VALGRIND_CASES=N   random sequences per proptest (default 300; the normal test run
#                           uses 10 000 plain and 2 000 oracle sequences)
# Logs: target/valgrind/<test binary>.log
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v valgrind >/dev/null; then
    echo "valgrind.sh: installing Debian's valgrind"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends valgrind >/dev/null
fi

CASES=${DCMG_VALGRIND_CASES:-300}
OUT=target/valgrind
mkdir -p "$OUT"

echo "== building the test binaries (release; the same artifacts as the normal test run)"
# --workspace, not -p dcmg-fmi: the same feature set as `cargo test --release --workspace`,
# so nothing is rebuilt; libdcmg.so is built next to the test binaries (target/release/deps).
cargo test --release --workspace --locked --no-run --message-format=json >"$OUT/build.json"
# The integration-test executables, by test target name.
mapfile -t BINS < <(python3 - "$OUT/build.json" <<'EOF'
import json, sys
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") \
            and m["target"]["kind"] == ["test"] and m["target"]["name"] in ("random", "reliability", "shell"):
        print(m["target"]["name"] + " " + m["executable"])
EOF
)
if ((${#BINS[@]} != 3)); then
    echo "valgrind.sh: expected the random, reliability and shell test binaries, got: ${BINS[*]}" >&2
    exit 2
fi

export DCMG_RANDOM_CASES=$CASES DCMG_ORACLE_CASES=$CASES
# OpenBLAS (used by the designer that makes the test design) in one thread: fewer threads
# for valgrind to serialise, same results.
export OPENBLAS_NUM_THREADS=1
status=0
for entry in "${BINS[@]}"; do
    name=${entry%% *}
    exe=${entry#* }
    log="$OUT/$name.log"
    echo "== valgrind memcheck: $name ($CASES random cases)"
    start=$(date +%s)
    set +e
    valgrind --tool=memcheck --leak-check=full \
        --show-leak-kinds=definite,indirect --errors-for-leak-kinds=definite,indirect \
        --error-exitcode=42 --log-file="$log" \
        "$exe" --test-threads=1 -q >"$OUT/$name.stdout" 2>&1
    rc=$?
    set -e
    secs=$(($(date +%s) - start))
    summary=$(grep -E "ERROR SUMMARY|definitely lost|indirectly lost|still reachable" "$log" | sed 's/^==[0-9]*== *//' | tr '\n' ';')
    tests=$(grep -E "^test result" "$OUT/$name.stdout" | tail -1)
    echo "   exit $rc in ${secs}s; $tests"
    echo "   $summary"
    if ((rc != 0)); then
        status=1
        echo "   FAILED: see $log and $OUT/$name.stdout" >&2
    fi
done
if ((status == 0)); then
    echo "valgrind.sh: no memcheck errors, no leaks"
fi
exit $status
