#!/bin/sh
# Runs each benchmark with coprou-bench and with the PyTorch script, one after the other in the
# same run, and prints one JSON line per measurement.  usage: bench/compare.sh BUILD_DIR [THREADS]
set -e
build=${1:?usage: compare.sh BUILD_DIR [THREADS]}
threads=${2:-2}
here=$(dirname "$0")
# The Debian python3-torch lives in the system interpreter, which a pyenv shim may hide.
py=${PYTHON:-python3}
if ! "$py" -c "import torch, torchvision" 2>/dev/null && [ -x /usr/bin/python3 ]; then py=/usr/bin/python3; fi
run() {
  "$build/bin/coprou-bench" "$@" --threads "$threads"
  if "$py" -c "import torch, torchvision" 2>/dev/null; then
    "$py" "$here/posenet_torch.py" "$@" --threads "$threads"
  else
    echo '{"impl": "pytorch", "skipped": "python3-torch / python3-torchvision not installed"}'
  fi
}
run posenet-infer --width 832 --height 256
run posenet-infer --width 208 --height 64 --repeats 30
run posenet-train --batch 4 --width 416 --height 128
