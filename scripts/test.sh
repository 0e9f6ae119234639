#!/usr/bin/env bash
# Installs what is missing (Debian 12), configures, builds (Release) and runs the whole ctest
# suite. Usage: scripts/test.sh [build-dir]   (COPROU_SHARED_DIR may point at the shared data)
# ctest also writes [build-dir]/ctest-junit.xml, which scripts/check_no_skips.sh reads.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR="${1:-build}"
JOBS="${JOBS:-$(nproc)}"

# python3-torch: the PyTorch side of the benchmarks is tested against the parity data too
bash scripts/install_deps.sh python3-torch python3-torchvision

SHARED_ARG=()
[ -n "${COPROU_SHARED_DIR:-}" ] && SHARED_ARG=("-DCOPROU_SHARED_DIR=${COPROU_SHARED_DIR}")
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release "${SHARED_ARG[@]}"
cmake --build "$BUILD_DIR" -j "$JOBS"
cd "$BUILD_DIR"
OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}" ctest --output-on-failure -j "$JOBS" --output-junit ctest-junit.xml
