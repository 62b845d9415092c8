# Shared helpers of the bench scripts (sourced, not run).
# Every script runs from the repository root and writes its raw output under bench/out/.
set -u
cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT=$PWD
OUT=$ROOT/bench/out
mkdir -p "$OUT"
DCMG=${DCMG:-$ROOT/target/release/dcmg}

# GNU time (Debian package `time`) for the peak resident set size.
ensure_time() {
    if [ ! -x /usr/bin/time ]; then
        echo "installing Debian's time package for /usr/bin/time -v" >&2
        (apt-get install -y -q time || (apt-get update -q && apt-get install -y -q time)) >/dev/null
    fi
}

# The dcmg binary (release) of this tree (a no-op when up to date; it embeds the FMU).
ensure_dcmg() {
    if [ "$DCMG" = "$ROOT/target/release/dcmg" ]; then
        cargo build -q --release --bin dcmg >&2
    fi
}

# The benchmark venv (cvxpy + Clarabel + fmpy), separate from the test venv.
ensure_venv() {
    PY=$ROOT/bench/.venv/bin/python
    if [ ! -x "$PY" ]; then
        echo "creating bench/.venv from bench/requirements.txt" >&2
        python3 -m venv "$ROOT/bench/.venv"
        "$ROOT/bench/.venv/bin/pip" install -q -r "$ROOT/bench/requirements.txt" >&2
    fi
}

# Lines for N DGs at the paper's 10-DG density (2.4 N), capped at the N(N-1)/2 pairs.
lines_for() {
    local n=$1
    local l=$(( (24 * n + 5) / 10 ))
    local max=$(( n * (n - 1) / 2 ))
    [ "$l" -gt "$max" ] && l=$max
    echo "$l"
}

machine() {
    echo "machine: $(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'), $(free -g | awk '/^Mem:/ {print $2}') GiB RAM, load $(cut -d' ' -f1-3 /proc/loadavg)"
}
