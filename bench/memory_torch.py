#!/usr/bin/env python3
"""The PyTorch side of coprou-memory-step: peak memory of one training step of the CNN networks,
on CPU with a fixed thread count. Prints one JSON object with peak_rss_mib.

  memory_torch.py [--width 416 --height 128] [--batch 4] [--threads 2] [--steps 2]

The step, in float32 with full-width networks in training mode:
  DepthNet (bench/train_step_torch.py's networks at width 1: the torchvision resnet18
  architecture + the Monodepth2 DepthDecoder with 2 output channels, nearest upsampling to the
  skip's size, SPEC section 4) forward on 3 frames;
  PoseNet (resnet18 with a 6-channel stem + the PoseNet decoder of SPEC section 4) forward on
  the 4 pairs (t, t-1), (t-1, t), (t, t+1), (t+1, t);
  one backward of everything with fixed random gradients of the scale-0 outputs and the poses
  (the released objective is not available here; compare with coprou-memory-step --objective 0).
peak_rss_mib is ru_maxrss of getrusage(RUSAGE_SELF) (the process's peak resident set, which
includes the interpreter and libtorch: rss_before_mib says how much of it was there before the
first step).
"""
import argparse
import json
import resource
import time

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step_torch import DepthNet, PoseNet  # noqa: E402  (width 1: torchvision's resnet18)


def rss_mib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return -1.0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--width", type=int, default=416)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    B, H, W = a.batch, a.height, a.width
    depth_net, pose_net = DepthNet(1.0).train(), PoseNet(1.0).train()
    frames = [torch.rand(B, 3, H, W) * 4 - 2 for _ in range(3)]
    pairs = [(frames[i], frames[j]) for i, j in ((0, 1), (1, 0), (0, 2), (2, 0))]
    d_out = [torch.rand(B, 2, H, W) * 2e-3 - 1e-3 for _ in range(3)]
    d_pose = [torch.rand(B, 6) * 2 - 1 for _ in range(4)]
    rss_before = rss_mib()
    rss_after, step_ms = [], []
    for _ in range(a.steps):
        t0 = time.perf_counter()
        for net in (depth_net, pose_net):
            for q in net.parameters():
                if q.grad is not None:
                    q.grad.zero_()
        outs = [depth_net(f)[0] for f in frames]
        poses = [pose_net(x, y) for x, y in pairs]
        torch.autograd.backward(outs + poses, d_out + d_pose)
        del outs, poses
        step_ms.append(round((time.perf_counter() - t0) * 1000.0))
        rss_after.append(round(rss_mib(), 1))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    print(json.dumps({
        "bench": "memory-step", "impl": "pytorch", "torch": torch.__version__, "batch": B, "width": W,
        "height": H, "threads": a.threads, "steps": a.steps, "objective": "random-gradients",
        "peak_rss_mib": round(peak, 1), "rss_before_mib": round(rss_before, 1),
        "rss_after_step_mib": rss_after, "step_ms": step_ms}))


if __name__ == "__main__":
    main()
