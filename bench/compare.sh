#!/bin/sh
# Runs coprou-bench and the PyTorch scripts interleaved over several rounds and prints the ratio
# PyTorch/coprou per round and its median.
# usage: bench/compare.sh BUILD_DIR [THREADS] [ROUNDS] [compare.py options: --only NAME,... --json FILE]
set -e
build="${1:?usage: compare.sh BUILD_DIR [THREADS] [ROUNDS] [--only NAME,...] [--json FILE]}"
threads="${2:-2}"
rounds="${3:-4}"
[ $# -gt 3 ] && shift 3 || shift $#
exec python3 "$(dirname "$0")/compare.py" "$build" --threads "$threads" --rounds "$rounds" "$@"
