#!/usr/bin/env bash
# Install what dcmg needs on a fresh Debian machine (Rust toolchain and Python 3.11 present,
# run as root or with sudo). Idempotent: a second run installs nothing and takes a second.
#   - Debian packages: OpenBLAS (Clarabel's SDP support), gfortran's runtime link library,
#     pkg-config (how openblas-src finds OpenBLAS), binutils (readelf, for the FMU tests),
#     zip/unzip (FMU and SSP archives), libtbb12 (oneTBB, which libcosim's ecospy loads).
#   - A Python venv in .venv with the pinned packages of tests/python/requirements.txt
#     (fmpy, fmu-manipulation-toolbox, libcosimpy, numpy, scipy, matplotlib, pytest,
#     dask[distributed], pyarrow).
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libopenblas-dev gfortran pkg-config binutils zip unzip libtbb12)
missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "setup: installing Debian packages: ${missing[*]}"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
REQ=tests/python/requirements.txt
STAMP=.venv/.requirements.sha256
want=$(sha256sum "$REQ" | cut -d' ' -f1)
if [ ! -x .venv/bin/python ] || [ "$(cat "$STAMP" 2>/dev/null)" != "$want" ]; then
    echo "setup: creating the Python venv in .venv from $REQ"
    [ -x .venv/bin/python ] || "$PY" -m venv .venv
    .venv/bin/python -m pip install -q --disable-pip-version-check -r "$REQ"
    echo "$want" > "$STAMP"
fi
