#!/bin/sh
# The PyTorch re-implementation of the objective (bench/objective_torch.py) against the released
# code's values in SHARED/parity/loss-coprou-official-s1 (float64, <= 1e-6), plus a smoke run of
# the two PyTorch benchmarks (bench/objective_torch.py, bench/train_step_torch.py) that checks
# each prints a JSON line with a positive median_ms.
#   usage: tests/test_torch_objective.sh SHARED
# Exit 77 (skipped) when python3-torch or the parity folder is missing.
shared=${1:?usage: test_torch_objective.sh SHARED}
here=$(cd "$(dirname "$0")" && pwd)
bench="$here/../bench"
py=/usr/bin/python3

if ! "$py" -c "import torch" >/dev/null 2>&1; then
  echo "SKIP: python3-torch not installed (bench/objective_torch.py needs it)"
  exit 77
fi
parity="$shared/parity/loss-coprou-official-s1"
if [ ! -d "$parity" ]; then
  echo "SKIP: parity folder $parity not found"
  exit 77
fi

"$py" "$bench/objective_torch.py" --check "$parity" --preset coprou-official --threads 1
status=$?
if [ "$status" -ne 0 ]; then
  echo "FAIL: objective_torch.py --check $parity (exit $status)"
  exit "$status"
fi

# A JSON line on stdout with a positive median_ms.
smoke() {
  name=$1
  shift
  out=$("$py" "$@")
  rc=$?
  if [ "$rc" -ne 0 ]; then
    echo "FAIL: $name exited with $rc"
    exit 1
  fi
  printf '%s\n' "$out"
  if ! printf '%s\n' "$out" | "$py" -c '
import json, sys
lines = [l for l in sys.stdin.read().splitlines() if l.strip()]
j = json.loads(lines[-1])
sys.exit(0 if isinstance(j.get("median_ms"), (int, float)) and j["median_ms"] > 0 and j.get("impl") == "pytorch" else 1)
'; then
    echo "FAIL: $name did not print a JSON line with a positive median_ms"
    exit 1
  fi
}

smoke train-step "$bench/train_step_torch.py" train-step --batch 2 --width 64 --height 32 --repeats 1 --threads 1
smoke loss "$bench/objective_torch.py" --batch 2 --width 64 --height 32 --repeats 1 --threads 1 --preset coprou-paper --scales 3
echo "PASS"
exit 0
