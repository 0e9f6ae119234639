#!/usr/bin/env bash
# The main job, on a fresh machine: install what is missing, build the tool, render a synthetic
# benchmark (training sequences and one held-out sequence with moving cars and curves), train
# the DepthNet and the PoseNet from random weights on the CPU, then compare the trained and the
# initial PoseNet and a constant-velocity baseline on the held-out sequence.
#   scripts/demo.sh           examples/configs/demo.json, into runs/demo (about 5 minutes here)
#   scripts/demo.sh --quick   tiny sizes and few steps, into runs/demo-quick (under 3 minutes)
# Output: RUN/summary.json (printed as a table), RUN/trajectories.svg, RUN/maps_*.png,
# RUN/vo_*.txt and their coprou eval plots, RUN/log.jsonl (docs/training.md).
set -euo pipefail
cd "$(dirname "$0")/.."
QUICK=0
for a in "$@"; do
  case "$a" in
    --quick) QUICK=1 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "demo.sh: unknown argument '$a' (see --help)" >&2; exit 2 ;;
  esac
done
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-$(nproc)}"
BUILD_DIR="${BUILD_DIR:-build}"

bash scripts/install_deps.sh
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$BUILD_DIR" --target coprou_tool -j "$(nproc)"
COPROU="$BUILD_DIR/bin/coprou"

if [ "$QUICK" = 1 ]; then
  CONFIG=examples/configs/demo-quick.json RUN=runs/demo-quick DATA=data/demo-quick
  SYNTH=(--sequences 2 --frames 120 --width 104 --height 32)
  VAL=01
else
  CONFIG=examples/configs/demo.json RUN=runs/demo DATA=data/demo
  SYNTH=(--sequences 5 --frames 1000 --width 208 --height 64)
  VAL=04
fi

# 1. the synthetic benchmark (deterministic: the same bytes on every run; skipped when present)
if [ ! -f "$DATA/synth.json" ]; then
  "$COPROU" synth --out "$DATA" "${SYNTH[@]}" --seed 0
fi
# 2. training (a fresh run each time)
rm -rf "$RUN"
"$COPROU" train --config "$CONFIG" --set dataset.root="$DATA" --out "$RUN"
# 3. VO on the held-out sequence with the trained and the initial PoseNet, and their plots
W=$(sed -n 's/.*"width": *\([0-9]*\).*/\1/p' "$RUN/config.json" | head -1)
H=$(sed -n 's/.*"height": *\([0-9]*\).*/\1/p' "$RUN/config.json" | head -1)
for net in final initial; do
  "$COPROU" vo --weights "$RUN/$net/posenet.safetensors" --sequence "$DATA/sequences/$VAL" \
    --width "$W" --height "$H" --out "$RUN/vo_$net.txt"
  "$COPROU" eval --gt "$DATA/poses/$VAL.txt" --pred "$RUN/vo_$net.txt" --plot "$RUN/eval_$net.svg" >/dev/null
done
# 4. the verdict: trained vs untrained vs constant velocity (summary.json, table, pictures)
"$COPROU" report --run "$RUN" --sequence "$VAL"
# coprou vo and the report's own VO run must agree to the byte
for pair in "final trained" "initial untrained"; do
  set -- $pair
  cmp -s "$RUN/vo_$1.txt" "$RUN/poses_$2.txt" || { echo "demo: coprou vo and coprou report disagree ($1)" >&2; exit 1; }
done
echo "demo: results in $RUN (summary.json, trajectories.svg, maps_trained.png)"
