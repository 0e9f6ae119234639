#!/usr/bin/env python3
"""The PyTorch side of coprou-memory-step: peak memory of one training step of the CNN networks,
on CPU with a fixed thread count. Prints one JSON object with peak_rss_mib.

  memory_torch.py [--width 416 --height 128] [--batch 4] [--threads 2] [--steps 2]

The step, in float32 with full-width networks in training mode:
  DepthNet (torchvision resnet18 encoder + the Monodepth2 DepthDecoder with 2 output channels,
  nearest upsampling to the skip's size, SPEC section 4) forward on 3 frames;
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

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision


def rss_mib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return -1.0


class Encoder(nn.Module):
    """torchvision resnet18; features [stem, layer1, layer2, layer3, layer4] (Monodepth2)."""

    def __init__(self, in_channels):
        super().__init__()
        e = torchvision.models.resnet18(weights=None)
        if in_channels != 3:
            e.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        e.fc = nn.Identity()
        self.e = e

    def forward(self, x):
        e = self.e
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]


class Conv3x3(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Monodepth2's DepthDecoder (as in SC-Depth's DispResNet), 2 output channels, scales 0-3,
    nearest upsampling to the size of the skip it is concatenated with (the input size at 0)."""

    def __init__(self, enc_ch=(64, 64, 128, 256, 512), dec_ch=(16, 32, 64, 128, 256), outputs=2):
        super().__init__()
        self.up = nn.ModuleList()
        for i in range(4, -1, -1):
            cin = enc_ch[4] if i == 4 else dec_ch[i + 1]
            cskip = enc_ch[i - 1] if i > 0 else 0
            self.up.append(nn.ModuleList([ConvBlock(cin, dec_ch[i]), ConvBlock(dec_ch[i] + cskip, dec_ch[i])]))
        self.disp = nn.ModuleList([Conv3x3(dec_ch[s], outputs) for s in range(4)])

    def forward(self, feats, size):
        x = feats[4]
        out = {}
        for n, i in enumerate(range(4, -1, -1)):
            x = self.up[n][0](x)
            target = feats[i - 1].shape[2:] if i > 0 else size
            x = F.interpolate(x, size=tuple(target), mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], 1)
            x = self.up[n][1](x)
            if i < 4:
                out[i] = torch.sigmoid(self.disp[i](x))
        return out


class DepthNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = Encoder(3)
        self.decoder = DepthDecoder()

    def forward(self, x):
        return self.decoder(self.encoder(x), x.shape[2:])


class PoseNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = Encoder(6)
        self.dec = nn.Sequential(
            nn.Conv2d(512, 256, 1), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
            nn.Conv2d(256, 6, 1))

    def forward(self, x):
        return 0.01 * self.dec(self.encoder(x)[4]).mean(3).mean(2)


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
    depth_net, pose_net = DepthNet().train(), PoseNet().train()
    frames = [torch.rand(B, 3, H, W) * 4 - 2 for _ in range(3)]
    pairs = [torch.cat([frames[i], frames[j]], 1) for i, j in ((0, 1), (1, 0), (0, 2), (2, 0))]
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
        poses = [pose_net(x) for x in pairs]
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
