#!/bin/sh
# tools/convert_checkpoint.py both ways, through PyTorch: a coprou-trained full-width PoseNet
# becomes a .pth.tar, our PyTorch PoseNet (torchvision's resnet18, 6-channel stem) with it gives
# coprou vo's trajectory to 1e-5, and the weights come back to coprou unchanged (also through a
# Lightning-style checkpoint holding both networks). Skips (77) without torch.
# Usage: test_convert_checkpoint.sh BUILD_DIR SOURCE_DIR
set -eu
build=$1
src=$2
py=/usr/bin/python3
$py -c 'import torch, torchvision' 2>/dev/null || { echo "SKIP: python3-torch / python3-torchvision not installed"; exit 77; }
work="$build/test_convert_checkpoint.$$"
rm -rf "$work"
mkdir -p "$work"
coprou="$build/bin/coprou"
conv="$py $src/tools/convert_checkpoint.py"

"$coprou" synth --out "$work/data" --sequences 2 --frames 10 --width 64 --height 32 --seed 4 2>/dev/null
cat > "$work/config.json" <<JSON
{"dataset": {"root": "$work/data", "train_sequences": ["00"], "val_sequences": ["01"], "width": 64, "height": 32},
 "batch_size": 2, "steps": 3, "checkpoint_every": 0, "validate_every": 0, "seed": 2, "threads": 2,
 "model": {"depth_width": 0.125, "pose_width": 1.0}}
JSON
"$coprou" train --config "$work/config.json" --out "$work/run" --quiet
seq="$work/data/sequences/01"
"$coprou" vo --weights "$work/run/final/posenet.safetensors" --sequence "$seq" --out "$work/coprou.txt" 2>/dev/null

# coprou → PyTorch: the same trajectory
$conv to-torch "$work/run/final/posenet.safetensors" --out "$work/pose.pth.tar"
$conv check-posenet "$work/pose.pth.tar" --sequence "$seq" --poses "$work/coprou.txt" --width 64 --height 32

# PyTorch → coprou: identical poses
$conv to-coprou "$work/pose.pth.tar" --net posenet --out "$work/back"
"$coprou" vo --weights "$work/back/posenet.safetensors" --sequence "$seq" --out "$work/back.txt" 2>/dev/null
cmp "$work/coprou.txt" "$work/back.txt"

# both networks through one Lightning-style checkpoint: every tensor comes back bit for bit
$conv to-torch "$work/run/final" --format lightning --out "$work/both.ckpt"
$conv to-coprou "$work/both.ckpt" --out "$work/back2"
$py - "$src/tools" "$work" <<'PY'
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
import convert_checkpoint as cc
w = sys.argv[2]
for n in ("posenet", "depthnet"):
    a = cc.read_safetensors("%s/run/final/%s.safetensors" % (w, n))
    b = cc.read_safetensors("%s/back2/%s.safetensors" % (w, n))
    assert list(a) == list(b), (n, "names or order differ")
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and np.array_equal(a[k], b[k]), (n, k)
    print(n, len(a), "tensors identical")
PY

# a bare state_dict without prefixes needs --net: one clear line, exit 1, nothing written
$conv to-torch "$work/run/final/posenet.safetensors" --format state-dict --out "$work/bare.pth"
if $conv to-coprou "$work/bare.pth" --out "$work/back3" 2>"$work/err"; then echo "expected a failure"; exit 1; fi
grep -q "neither a pose_net. nor a disp_net. prefix" "$work/err"
[ "$(wc -l < "$work/err")" -eq 1 ]
[ ! -e "$work/back3/posenet.safetensors" ]
rm -rf "$work"
echo "convert_checkpoint: ok"
