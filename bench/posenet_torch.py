#!/usr/bin/env python3
"""The PyTorch side of coprou-bench: the same work with torchvision's ResNet-18 (6-channel
stem) and the PoseNet decoder of SPEC section 4, on CPU with a fixed thread count. Prints one
JSON object with median_ms, like coprou-bench.

  posenet_torch.py posenet-infer [--width 832 --height 256] [--repeats 10] [--threads 2]
  posenet_torch.py posenet-train [--batch 4 --width 416 --height 128] [--repeats 5] [--threads 2]
"""
import argparse
import os
import sys
import json
import statistics
import time

import torch
import torch.nn as nn
import torchvision

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from objective_torch import timed  # noqa: E402


class PoseNet(nn.Module):
    def __init__(self):
        super().__init__()
        enc = torchvision.models.resnet18(weights=None)
        enc.conv1 = nn.Conv2d(6, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.enc = enc
        self.dec = nn.Sequential(
            nn.Conv2d(512, 256, 1), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
            nn.Conv2d(256, 6, 1))

    def forward(self, x):
        e = self.enc
        x = e.maxpool(e.relu(e.bn1(e.conv1(x))))
        x = e.layer4(e.layer3(e.layer2(e.layer1(x))))
        return 0.01 * self.dec(x).mean(3).mean(2)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("bench", choices=["posenet-infer", "posenet-train"])
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--width", type=int, default=None)
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = PoseNet()
    infer = a.bench == "posenet-infer"
    B = a.batch or (1 if infer else 4)
    W = a.width or (832 if infer else 416)
    H = a.height or (256 if infer else 128)
    x = torch.rand(B, 6, H, W) * 4 - 2
    if infer:
        net.eval()

        def step():
            with torch.no_grad():
                net(x)
        ms = timed(step, 2, a.repeats or 10)
    else:
        net.train()
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)

        def step():
            opt.zero_grad()
            loss = 0.5 * (net(x) ** 2).sum()
            loss.backward()
            opt.step()
        ms = timed(step, 1, a.repeats or 5)
    print(json.dumps({"bench": a.bench, "impl": "pytorch " + torch.__version__, "batch": B,
                      "width": W, "height": H, "threads": a.threads, "repeats": len(ms),
                      "median_ms": round(statistics.median(ms), 3), "min_ms": round(min(ms), 3),
                      "max_ms": round(max(ms), 3)}))


if __name__ == "__main__":
    main()
