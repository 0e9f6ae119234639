#!/usr/bin/env bash
# Installs what is missing (Debian 12), configures, builds (Release) and runs the whole ctest
# suite. Usage: scripts/test.sh [build-dir]   (COPROU_SHARED_DIR may point at the shared data)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR="${1:-build}"
JOBS="${JOBS:-$(nproc)}"

need=()
for pkg in cmake g++ make libeigen3-dev catch2 nlohmann-json3-dev libstb-dev; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ "${#need[@]}" -gt 0 ]; then
  echo "scripts/test.sh: installing ${need[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

SHARED_ARG=()
[ -n "${COPROU_SHARED_DIR:-}" ] && SHARED_ARG=("-DCOPROU_SHARED_DIR=${COPROU_SHARED_DIR}")
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release "${SHARED_ARG[@]}"
cmake --build "$BUILD_DIR" -j "$JOBS"
cd "$BUILD_DIR"
OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}" ctest --output-on-failure -j "$JOBS"
