#!/usr/bin/env bash
# FMU stepping cost: fmpy (FMU2Slave) per-step cost of the shipped FMU against the trivial
# FMU of the same FMI shell, the Rust-driven rate (libloading, no Python) and the memory
# per instance, for the shipped paper-4dg and paper-10dg with certified designs.
#
#   bench/fmu_stepping.sh            # STEPS=20000 (fmpy), RUST_STEPS=200000
#
# The trivial FMU: `cargo build -p dcmg-fmi --features trivial` (fmi2DoStep returns fmi2OK
# without running the model; same lookup, lock, catch_unwind and status path) in its own
# target dir, packaged by copying the real .fmu and replacing binaries/linux64/dcmg.so.
# The shipped binary (embedded by build.rs, built without features) is never affected.
source "$(dirname "$0")/common.sh"
STEPS=${STEPS:-20000}
RUST_STEPS=${RUST_STEPS:-200000}
MODE=${MODE:-certified}
ensure_dcmg
ensure_venv
F=$OUT/fmu
mkdir -p "$F"
machine
echo "building the trivial FMI library (feature trivial, target/bench-trivial)" >&2
cargo build --release -p dcmg-fmi --lib --features trivial --target-dir target/bench-trivial >&2 2>"$F/trivial-build.log" ||
    { tail -20 "$F/trivial-build.log"; exit 1; }
TRIVIAL_SO=$ROOT/target/bench-trivial/release/libdcmg.so
pairs=()
designs=()
for name in paper-4dg paper-10dg; do
    "$DCMG" synthesize "examples/$name.json" --mode "$MODE" --allow-uncertified \
        -o "$F/$name.design.json" 2>"$F/$name.synthesize.log" >/dev/null ||
        { cat "$F/$name.synthesize.log"; exit 1; }
    "$DCMG" package "$F/$name.design.json" -o "$F/$name.fmu" >/dev/null 2>&1
    "$PY" - "$F/$name.fmu" "$F/$name-trivial.fmu" "$TRIVIAL_SO" <<'PYEOF'
import sys, zipfile
src, dst, so = sys.argv[1:]
with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zo:
    for item in zi.infolist():
        data = open(so, "rb").read() if item.filename == "binaries/linux64/dcmg.so" else zi.read(item)
        zo.writestr(item, data)
PYEOF
    pairs+=("$name=$F/$name.fmu:$F/$name-trivial.fmu")
    designs+=("$name=$F/$name.design.json")
done
echo
"$PY" bench/fmu_step_fmpy.py --steps "$STEPS" "${pairs[@]}"
echo
# Rust-driven: the bench binary of dcmg-fmi, pointed at the library inside the shipped .fmu
mkdir -p "$F/shipped"
"$PY" -c "import zipfile,sys; open(sys.argv[2],'wb').write(zipfile.ZipFile(sys.argv[1]).read('binaries/linux64/dcmg.so'))" \
    "$F/paper-10dg.fmu" "$F/shipped/libdcmg.so"
DCMG_BENCH_LIB=$F/shipped/libdcmg.so DCMG_BENCH_TRIVIAL_LIB=$TRIVIAL_SO \
    DCMG_BENCH_DESIGNS=$(IFS=,; echo "${designs[*]}") DCMG_BENCH_STEPS=$RUST_STEPS \
    cargo bench -q -p dcmg-fmi --bench fmi_rate 2>/dev/null
