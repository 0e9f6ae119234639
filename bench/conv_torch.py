#!/usr/bin/env python3
"""The PyTorch side of `coprou-bench conv`: one 3x3 stride-1 padding-1 convolution (zero or
reflection padding, with bias), forward and backward to the input, the weight and the bias, on CPU
with a fixed thread count. Prints one JSON object with median_ms, like coprou-bench.

  conv_torch.py [--batch 4 --in 64 --out 64 --width 104 --height 32] [--reflect 0] [--repeats 5] [--threads 2]
"""
import argparse
import json
import os
import statistics
import sys

import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from objective_torch import timed  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--in", dest="cin", type=int, default=64)
    p.add_argument("--out", type=int, default=64)
    p.add_argument("--width", type=int, default=104)
    p.add_argument("--height", type=int, default=32)
    p.add_argument("--reflect", type=int, default=0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    conv = nn.Conv2d(a.cin, a.out, 3, padding=1, bias=True,
                     padding_mode="reflect" if a.reflect else "zeros")
    x = (torch.rand(a.batch, a.cin, a.height, a.width) * 2 - 1).requires_grad_(True)
    dy = torch.rand(a.batch, a.out, a.height, a.width) * 2 - 1

    def step():
        x.grad = None
        conv.zero_grad()
        conv(x).backward(dy)
    ms = timed(step, 1, a.repeats)
    print(json.dumps({"bench": "conv", "impl": "pytorch " + torch.__version__, "batch": a.batch,
                      "width": a.width, "height": a.height, "threads": a.threads, "repeats": len(ms),
                      "in": a.cin, "out": a.out, "reflect": bool(a.reflect),
                      "median_ms": round(statistics.median(ms), 3), "min_ms": round(min(ms), 3),
                      "max_ms": round(max(ms), 3)}))


if __name__ == "__main__":
    main()
