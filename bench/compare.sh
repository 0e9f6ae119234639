#!/bin/sh
# Runs each benchmark with coprou-bench and with the PyTorch script, one after the other in the
# same run, and prints one JSON line per measurement.  usage: bench/compare.sh BUILD_DIR [THREADS]
set -e
build=${1:?usage: compare.sh BUILD_DIR [THREADS]}
threads=${2:-2}
here=$(dirname "$0")
run() {
  "$build/bin/coprou-bench" "$@" --threads "$threads"
  if python3 -c "import torch, torchvision" 2>/dev/null; then
    python3 "$here/posenet_torch.py" "$@" --threads "$threads"
  else
    echo '{"impl": "pytorch", "skipped": "python3-torch / python3-torchvision not installed"}'
  fi
}
run posenet-infer --width 832 --height 256
run posenet-infer --width 208 --height 64 --repeats 30
run posenet-train --batch 4 --width 416 --height 128
