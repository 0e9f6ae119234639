#!/bin/sh
# Runs coprou-bench and the PyTorch scripts interleaved over several rounds and prints the ratio
# PyTorch/coprou per round and its median.  usage: bench/compare.sh BUILD_DIR [THREADS] [ROUNDS]
# (bench/compare.py takes more options: --only NAME,... --json FILE)
set -e
exec python3 "$(dirname "$0")/compare.py" "${1:?usage: compare.sh BUILD_DIR [THREADS] [ROUNDS]}" \
  --threads "${2:-2}" --rounds "${3:-4}"
