#!/usr/bin/env bash
# Installs the build in BUILD_DIR to a scratch prefix, then builds and runs examples/custom_loss as
# a standalone project against it (find_package(coprou)) — what a user of the headers does.
# Usage: scripts/check_install.sh BUILD_DIR
set -euo pipefail
src="$(cd "$(dirname "$0")/.." && pwd)"
build="$(cd "$1" && pwd)"
prefix="$build/install-check/prefix"
rm -rf "$build/install-check"
cmake --install "$build" --prefix "$prefix" >/dev/null
cmake -S "$src/examples/custom_loss" -B "$build/install-check/custom_loss" -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_PREFIX_PATH="$prefix" >/dev/null
cmake --build "$build/install-check/custom_loss" >/dev/null
"$build/install-check/custom_loss/custom_loss"
