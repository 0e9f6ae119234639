#!/usr/bin/env python3
"""The PyTorch side of `coprou-bench train-step` and `coprou-bench depthnet-train`: the same work
in PyTorch (autograd, torch.optim.AdamW), CPU, a fixed thread count. Prints one JSON line with
median_ms, like coprou-bench.

  train_step_torch.py train-step [--batch 4 --width 104 --height 32] [--depth-width 0.25 --pose-width 0.25]
                                 [--preset coprou-paper] [--scales 3] [--threads 2] [--repeats 5]
                                 [--phases 1]
      coprou's train::TrainStep::run (include/coprou/train/step.hpp) + one AdamW step:
      zero the gradients; the DepthNet in training mode on the target, then on each of the two
      references (separate calls: separate BatchNorm statistics); D = 1/(10 s + 0.01) and
      Sigma = the second sigmoid of the finest output (all four heads are computed, as coprou's
      DepthNet does); the PoseNet on (t, t-1), (t-1, t), (t, t+1), (t+1, t); the objective of
      bench/objective_torch.py; backward; AdamW(lr 1e-4, betas (0.9, 0.999), eps 1e-8, wd 0).
  train_step_torch.py depthnet-train [--batch 12 --width 192 --height 64] [--depth-width 1] [--threads 2] [--repeats 5]
      zero the gradients, a training-mode DepthNet forward of [B,3,H,W], the loss
      1/2 sum(out_0^2) over the finest output's two channels, backward, one AdamW step.
  train_step_torch.py check-arch
      checks that the width-1 networks are torchvision's resnet18 (6-channel stem for the PoseNet):
      the same parameter names and shapes, and the same outputs with the same weights.

One warm-up run, then --repeats timed runs; median/min/max in ms.

The networks (coprou's include/coprou/nn/resnet.hpp, depthnet.hpp, posenet.hpp), with a width
multiplier that scales every channel count: scaled_channels(c, w) = max(1, floor(c w + 0.5)).
  - ResNet-18 encoder: stem 7x7/2 (no bias) + BN + ReLU, max-pool 3x3/2 pad 1, layer1..4 of two
    BasicBlocks at 64, 128, 256, 512 (scaled), 1x1/2 + BN downsample where the stride is 2 or the
    channels change; features [stem, layer1, layer2, layer3, layer4]. Names as torchvision's.
  - DepthNet (SC-Depth's DispResNet with 2 output channels): decoder channels 16, 32, 64, 128, 256
    (scaled); for i = 4..0: u = ELU(conv3x3(x)); nearest upsampling of u to the size of the skip
    feature f_{i-1} (to the input size at i = 0), concatenated [u ; f_{i-1}]; x = ELU(conv3x3(.));
    out_i = sigmoid(conv3x3(x)) for i = 0..3 (all four heads, as coprou's DepthNet computes them).
    Every decoder conv is reflection-padded; along a dimension of size 1 (a 32-row input gives a
    1-row layer4) coprou replicates instead (PyTorch's reflection raises there), and so does this.
    State-dict names follow the released DispResNet (encoder.encoder.*, decoder.decoder.<i>.*).
  - PoseNet: the encoder on 6 channels, decoder 1x1 c4->cd + ReLU, 3x3 cd->cd + ReLU, 3x3 + ReLU,
    1x1 cd->6 (cd = scaled 256), mean over H, W, times 0.01. Names encoder.encoder.*, decoder.net.*.
Weights are drawn like bench/bench_args.hpp's init_weights (conv weights U(-1,1)*sqrt(6/fan_in),
biases and running means U(-0.1,0.1), BN gains and running variances U(0.8,1.2)), from torch's
generator (seeded): the same distributions as coprou-bench, not the same values.
Inputs: the smooth images of `coprou-bench loss` (sin/cos pattern + 0.1 U(-1,1), shifts 0, -2, +2,
coprou::Rng(5)), K with fx = fy = 0.58 W, cx = W/2, cy = H/2.
"""
import argparse
import json
import os
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import objective_torch as obj  # noqa: E402


def scaled_channels(c, width):
    """coprou's nn::scaled_channels (nn/param.hpp)."""
    return max(1, int(c * width + 0.5))


# ---------------------------------------------------------------------------------------------
# ResNet-18 with a width multiplier


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision's resnet18 layout and names (no avgpool/fc), `in_channels` input channels,
    every channel count scaled by `width`."""

    def __init__(self, in_channels=3, width=1.0):
        super().__init__()
        c0 = scaled_channels(64, width)
        self.conv1 = nn.Conv2d(in_channels, c0, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(c0)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.num_ch = [c0]
        cin = c0
        for s in range(4):
            c = scaled_channels(64 << s, width)
            layer = nn.Sequential(BasicBlock(cin, c, 1 if s == 0 else 2), BasicBlock(c, c, 1))
            setattr(self, "layer%d" % (s + 1), layer)
            self.num_ch.append(c)
            cin = c

    def forward(self, x):
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


class ResnetEncoder(nn.Module):
    """The released wrapper (names encoder.encoder.*)."""

    def __init__(self, in_channels=3, width=1.0):
        super().__init__()
        self.encoder = ResNet18(in_channels, width)
        self.num_ch_enc = self.encoder.num_ch

    def forward(self, x):
        return self.encoder(x)


# ---------------------------------------------------------------------------------------------
# DepthNet


def reflect_pad1(x):
    """ReflectionPad2d(1); along a dimension of size 1, replication (coprou's nn/conv.hpp)."""
    H, W = x.shape[-2:]
    if H > 1 and W > 1:
        return F.pad(x, (1, 1, 1, 1), mode="reflect")
    x = F.pad(x, (1, 1, 0, 0), mode="reflect" if W > 1 else "replicate")
    return F.pad(x, (0, 0, 1, 1), mode="reflect" if H > 1 else "replicate")


class Conv3x3(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        return self.conv(reflect_pad1(x))


class ConvBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Monodepth2's decoder as in the released DispResNet, 2 output channels, 4 heads; names
    decoder.<2(4-i)+j> for upconv(i, j) and decoder.<10+s> for dispconv(s)."""

    def __init__(self, num_ch_enc, width=1.0, scales=4, outputs=2):
        super().__init__()
        dec = [scaled_channels(c, width) for c in (16, 32, 64, 128, 256)]
        self.num_ch_dec = dec
        self.scales = scales
        mods = []
        for i in range(4, -1, -1):
            cin = num_ch_enc[4] if i == 4 else dec[i + 1]
            mods.append(ConvBlock(cin, dec[i]))
            mods.append(ConvBlock(dec[i] + (num_ch_enc[i - 1] if i > 0 else 0), dec[i]))
        for s in range(scales):
            mods.append(Conv3x3(dec[s], outputs))
        self.decoder = nn.ModuleList(mods)

    def forward(self, feats, size):
        x = feats[4]
        outs = [None] * self.scales
        for i in range(4, -1, -1):
            x = self.decoder[2 * (4 - i)](x)
            skip = feats[i - 1] if i > 0 else None
            x = F.interpolate(x, size=tuple(skip.shape[-2:]) if i > 0 else tuple(size), mode="nearest")
            if i > 0:
                x = torch.cat([x, skip], 1)
            x = self.decoder[2 * (4 - i) + 1](x)
            if i < self.scales:
                outs[i] = torch.sigmoid(self.decoder[10 + i](x))
        return outs


class DepthNet(nn.Module):
    def __init__(self, width=1.0, scales=4):
        super().__init__()
        self.encoder = ResnetEncoder(3, width)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, width, scales)

    def forward(self, x):
        """[B,3,H,W] -> [out_0, ..., out_3], out_i [B,2,ceil(H/2^i),ceil(W/2^i)] (sigmoids)."""
        return self.decoder(self.encoder(x), x.shape[-2:])


# ---------------------------------------------------------------------------------------------
# PoseNet


class PoseDecoder(nn.Module):
    def __init__(self, c4, width=1.0):
        super().__init__()
        cd = scaled_channels(256, width)
        self.net = nn.ModuleList([nn.Conv2d(c4, cd, 1), nn.Conv2d(cd, cd, 3, 1, 1),
                                  nn.Conv2d(cd, cd, 3, 1, 1), nn.Conv2d(cd, 6, 1)])

    def forward(self, f4):
        x = f4
        for i, conv in enumerate(self.net):
            x = conv(x)
            if i < 3:
                x = F.relu(x, inplace=True)
        return 0.01 * x.mean(3).mean(2).view(-1, 6)


class PoseNet(nn.Module):
    def __init__(self, width=1.0):
        super().__init__()
        self.encoder = ResnetEncoder(6, width)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[4], width)

    def forward(self, a, b):
        return self.decoder(self.encoder(torch.cat([a, b], 1))[4])


def init_weights(net, seed):
    """The distributions of bench/bench_args.hpp's init_weights (values from torch's generator)."""
    g = torch.Generator().manual_seed(seed)

    def u(t, lo, hi):
        t.copy_(torch.rand(t.shape, generator=g, dtype=torch.float64).mul_(hi - lo).add_(lo).to(t.dtype))

    with torch.no_grad():
        for name, t in list(net.named_parameters()) + list(net.named_buffers()):
            if name.endswith("num_batches_tracked"):
                continue
            if t.dim() == 4:
                fan = t.shape[1] * t.shape[2] * t.shape[3]
                u(t, -(6.0 / fan) ** 0.5, (6.0 / fan) ** 0.5)
            elif "bias" in name or "running_mean" in name:
                u(t, -0.1, 0.1)
            else:
                u(t, 0.8, 1.2)


# ---------------------------------------------------------------------------------------------
# The step


def bench_images(B, H, W, seed):
    rng = obj.CoprouRng(seed)
    return [torch.from_numpy(obj.smooth_image(rng, B, H, W, s)) for s in (0.0, -2.0, 2.0)]


def depth_sigma(out0):
    """D = 1/(10 s + 0.01), Sigma = the second sigmoid, [B,1,H,W] each."""
    return 1.0 / (10.0 * out0[:, 0:1] + 0.01), out0[:, 1:2]


def train_step(depth_net, pose_net, opt, cfg, tgt, refs, K, laps=None):
    """train::TrainStep::run + the optimiser step; returns the objective's values."""
    opt.zero_grad()
    v = forward_backward(depth_net, pose_net, cfg, tgt, refs, K, laps)
    opt.step()
    if laps:
        laps("optimizer")
    return v


class Laps:
    """The parts of each step in ms (`--phases 1`): forward (zeroing the gradients, the networks
    and the objective), backward (autograd through the objective and both networks), and
    the optimizer. coprou-bench's phases_ms splits the backward in two."""

    def __init__(self):
        self.ms = {"forward": [], "backward": [], "optimizer": []}
        self.t = None

    def start(self):
        self.t = time.perf_counter()

    def __call__(self, part):
        now = time.perf_counter()
        self.ms[part].append((now - self.t) * 1000.0)
        self.t = now

    def medians(self):  # the warm-up run left out
        return {k: round(statistics.median(v[1:]), 3) for k, v in self.ms.items()}


def forward_backward(depth_net, pose_net, cfg, tgt, refs, K, laps=None):
    """Steps 2-5 of train::TrainStep::run: networks, objective, backward (gradients accumulate).
    `laps`, when given, is called after the forward (networks and objective) and after backward."""
    depth_net.train()
    pose_net.train()
    depths, sigmas = [], []
    for img in [tgt] + refs:
        d, s = depth_sigma(depth_net(img)[0])
        depths.append(d)
        sigmas.append(s)
    poses, poses_inv = [], []
    for r in refs:
        poses.append(pose_net(tgt, r))
        poses_inv.append(pose_net(r, tgt))
    inp = {"tgt_img": tgt, "intrinsics": K, "tgt_depth": depths[0], "tgt_sigma": sigmas[0],
           "ref_imgs": refs, "ref_depths": depths[1:], "ref_sigmas": sigmas[1:],
           "poses": poses, "poses_inv": poses_inv}
    if not obj.uses_sigma(cfg):
        inp["tgt_sigma"], inp["ref_sigmas"] = None, []
    v = obj.objective(cfg, inp)
    if laps:
        laps("forward")
    v["total"].backward()
    if laps:
        laps("backward")
    v["depths"], v["sigmas"], v["poses"], v["poses_inv"] = depths, sigmas, poses, poses_inv
    return v


def make_opt(params):
    return torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)


def cmd_train_step(a):
    B, W, H = a.batch or 4, a.width or 104, a.height or 32
    dw = a.depth_width if a.depth_width is not None else 0.25
    pw = a.pose_width if a.pose_width is not None else 0.25
    cfg = obj.preset_config(a.preset or "coprou-paper")
    cfg["scales"] = a.scales if a.scales is not None else 3
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet(dw), PoseNet(pw)
    init_weights(depth_net, 1)
    init_weights(pose_net, 2)
    tgt, r0, r1 = bench_images(B, H, W, 5)
    K = torch.from_numpy(obj.bench_intrinsics(B, H, W))
    opt = make_opt(list(pose_net.parameters()) + list(depth_net.parameters()))
    laps = Laps() if a.phases else None

    def step():
        if laps:
            laps.start()
        train_step(depth_net, pose_net, opt, cfg, tgt, [r0, r1], K, laps)

    ms = obj.timed(step, 1, a.repeats)
    extra = {"depth_width": dw, "pose_width": pw, "preset": cfg["preset"], "scales": cfg["scales"],
             "torch": torch.__version__}
    if laps:
        extra["phases_ms"] = laps.medians()
    return obj.timing_report("train-step", B, W, H, a.threads, ms, extra)


def cmd_depthnet_train(a):
    B, W, H = a.batch or 12, a.width or 192, a.height or 64
    dw = a.depth_width if a.depth_width is not None else 1.0
    torch.manual_seed(0)
    net = DepthNet(dw)
    init_weights(net, 1)
    net.train()
    x = bench_images(B, H, W, 5)[0]
    opt = make_opt(net.parameters())

    def step():
        opt.zero_grad()
        out0 = net(x)[0]
        (0.5 * (out0 * out0).sum()).backward()
        opt.step()

    ms = obj.timed(step, 1, a.repeats)
    return obj.timing_report("depthnet-train", B, W, H, a.threads, ms,
                             {"depth_width": dw, "torch": torch.__version__})


def cmd_check_arch(a):
    """Width 1 against torchvision: names, shapes and outputs."""
    import torchvision
    res = {}
    for cin in (3, 6):
        ref = torchvision.models.resnet18(weights=None)
        if cin != 3:
            ref.conv1 = nn.Conv2d(cin, 64, kernel_size=7, stride=2, padding=3, bias=False)
        mine = ResNet18(cin, 1.0)
        want = {k: v.shape for k, v in ref.state_dict().items() if not k.startswith("fc.")}
        have = {k: v.shape for k, v in mine.state_dict().items()}
        same_names = want == have
        mine.load_state_dict({k: v for k, v in ref.state_dict().items() if not k.startswith("fc.")})
        ref.train()
        mine.train()
        x = torch.randn(2, cin, 64, 96)
        e = ref
        y_ref = e.layer4(e.layer3(e.layer2(e.layer1(e.maxpool(e.relu(e.bn1(e.conv1(x))))))))
        y = mine(x)[4]
        res["resnet18_%dch" % cin] = {"names_and_shapes": same_names, "max_abs_diff": float((y - y_ref).abs().max())}
    dn, pn = DepthNet(1.0), PoseNet(1.0)
    res["depthnet_params"] = sum(p.numel() for p in dn.parameters())
    res["posenet_params"] = sum(p.numel() for p in pn.parameters())
    res["depthnet_state_dict_tensors"] = len(dn.state_dict())
    res["posenet_state_dict_tensors"] = len(pn.state_dict())
    ok = all(v["names_and_shapes"] and v["max_abs_diff"] == 0.0 for k, v in res.items() if k.startswith("resnet"))
    res["pass"] = ok
    print(json.dumps(res))
    return 0 if ok else 1


def hash_rule_values(name, shape, center, scale):
    """parity/depthnet-vits-s5/weights_rule.md: float32(center + scale v(name, i)), vectorised."""
    import numpy as np
    h = 0xCBF29CE484222325
    for byte in name.encode("utf-8"):
        h = ((h ^ byte) * 0x100000001B3) & obj.M64
    n = 1
    for d in shape:
        n *= d
    with np.errstate(over="ignore"):
        i = np.arange(n, dtype=np.uint64)
        z = np.uint64(h) ^ (i * np.uint64(0x9E3779B97F4A7C15))
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    v = ((z >> np.uint64(40)).astype(np.int64) - 8388608) / 8388608.0
    return (float(center) + float(scale) * v).astype(np.float32).reshape(shape)


def cmd_check_parity(a):
    """One training step at width 1, coprou-official, against parity/train-step-s7 (float64)."""
    import hashlib
    import numpy as np
    folder = a.check_dir
    with open(os.path.join(folder, "expected.json")) as f:
        e = json.load(f)
    torch.manual_seed(0)
    nets = {"posenet": PoseNet(1.0), "depthnet": DepthNet(1.0)}
    states = {k: n.state_dict() for k, n in nets.items()}
    loaded, skipped, sha_bad = 0, [], []
    with open(os.path.join(folder, "state_dict.txt")) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            hname, dtype, shape, _rule, center, scale, sha = line.split()
            net, key = hname.split("/", 1)
            if dtype != "float32":
                continue  # num_batches_tracked: int64 0, as constructed
            if key not in states[net]:
                skipped.append(hname)  # encoder.encoder.fc.*: torchvision's classifier, unused
                continue
            shp = tuple(int(x) for x in shape.split(","))
            val = hash_rule_values(hname, shp, center, scale)
            if hashlib.sha256(val.astype("<f4").tobytes()).hexdigest() != sha:
                sha_bad.append(hname)
            with torch.no_grad():
                states[net][key].copy_(torch.from_numpy(val))
            loaded += 1
    missing = sum(len(s) for s in states.values()) - loaded - sum(
        1 for s in states.values() for k in s if k.endswith("num_batches_tracked"))
    pose_net, depth_net = nets["posenet"].double(), nets["depthnet"].double()
    u8 = np.load(os.path.join(folder, "inputs", "images_u8.npy"))
    lut = np.load(os.path.join(folder, "inputs", "norm_lut_float64.npy"))
    imgs = torch.from_numpy(lut[u8])  # [B, frame, 3, H, W]
    tgt, refs = imgs[:, 0].contiguous(), [imgs[:, 1].contiguous(), imgs[:, 2].contiguous()]
    K = torch.from_numpy(np.load(os.path.join(folder, "inputs", "intrinsics.npy"))).double()
    cfg = obj.preset_config("coprou-official")
    params = list(pose_net.parameters()) + list(depth_net.parameters())
    opt = make_opt(params)
    opt.zero_grad()
    v = forward_backward(depth_net, pose_net, cfg, tgt, refs, K)
    named = {("%s.%s" % (n, k)): p for n, net in nets.items() for k, p in net.named_parameters()}
    grads = {k: p.grad.detach().clone() for k, p in named.items() if p.grad is not None}
    before = {k: p.detach().clone() for k, p in named.items()}
    opt.step()
    err = {}
    rel = lambda x, y: float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-300))
    losses = e["float64"]["losses"]
    err["losses"] = max(abs(float(v[k]) - losses[k]) / abs(losses[k]) for k in losses)
    ex = os.path.join(folder, "expected")
    err["tgt_depth"] = rel(v["depths"][0].detach().numpy(), np.load(os.path.join(ex, "tgt_depth.npy")))
    err["tgt_sigma"] = rel(v["sigmas"][0].detach().numpy(), np.load(os.path.join(ex, "tgt_sigma.npy")))
    for k in range(2):
        err["pose_%d" % k] = rel(v["poses"][k].detach().numpy(), np.load(os.path.join(ex, "pose_%d.npy" % k)))
        err["pose_inv_%d" % k] = rel(v["poses_inv"][k].detach().numpy(),
                                     np.load(os.path.join(ex, "pose_inv_%d.npy" % k)))
    counts = [int(t["mask_count"]) for t in v["terms"]]
    counts_ok = counts == [int(t["auto_mask"]) for t in e["terms"]]
    for fn in sorted(os.listdir(os.path.join(ex, "grad"))):
        key = fn[:-4]
        g = grads.get(key)
        ref = np.load(os.path.join(ex, "grad", fn))
        err["grad:" + key] = rel(g.numpy(), ref) if g is not None else float("inf")
        upd_ref = np.load(os.path.join(ex, "updated", fn)) - before[key].numpy()
        upd = named[key].detach().numpy() - before[key].numpy()
        err["update:" + key] = rel(upd, upd_ref)
    # gradient L2 norms of every parameter (expected.json params.*.grad_l2)
    worst_l2 = 0.0
    for key, row in e["params"].items():
        k = key.replace("/", ".", 1)
        if "grad_l2" in row and row["grad_l2"] is not None and k in named:
            g = grads.get(k)
            l2 = float(g.norm()) if g is not None else 0.0
            if row["grad_l2"] > 0:
                worst_l2 = max(worst_l2, abs(l2 - row["grad_l2"]) / row["grad_l2"])
    err["all_params_grad_l2"] = worst_l2
    for fn in sorted(os.listdir(os.path.join(ex, "bn"))):
        net, rest = fn[:-4].split(".", 1)
        buf = dict(nets[net].named_buffers())[rest]
        ref = np.load(os.path.join(ex, "bn", fn))
        if rest.endswith("num_batches_tracked"):
            err["bn:" + fn[:-4]] = 0.0 if int(buf) == int(ref) else float("inf")
        else:
            err["bn:" + fn[:-4]] = rel(buf.detach().numpy(), ref)
    worst = max(err.values())
    ok = worst <= a.tol and counts_ok and not sha_bad and missing == 0
    print(json.dumps({"check": folder, "impl": "pytorch", "torch": torch.__version__, "weights_loaded": loaded,
                      "weights_not_in_network": skipped, "weights_sha256_mismatch": sha_bad,
                      "network_tensors_not_loaded": missing, "mask_counts_match": counts_ok,
                      "max_rel_err": float("%.3e" % worst),
                      "rel_err": {k: float("%.3e" % x) for k, x in err.items()}, "tol": a.tol, "pass": ok}))
    return 0 if ok else 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("bench", choices=["train-step", "depthnet-train", "check-arch", "check-parity"])
    p.add_argument("check_dir", nargs="?", metavar="DIR", help="check-parity: a train-step-s7 folder")
    p.add_argument("--tol", type=float, default=1e-6)
    p.add_argument("--batch", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--depth-width", type=float)
    p.add_argument("--pose-width", type=float)
    p.add_argument("--preset", choices=obj.PRESET_NAMES)
    p.add_argument("--scales", type=int)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--phases", type=int, choices=[0, 1], default=0,
                   help="train-step: also the medians of its parts (phases_ms)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.bench == "check-arch":
        return cmd_check_arch(a)
    if a.bench == "check-parity":
        if not a.check_dir:
            p.error("check-parity needs DIR (e.g. ../shared/parity/train-step-s7)")
        return cmd_check_parity(a)
    print(cmd_train_step(a) if a.bench == "train-step" else cmd_depthnet_train(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
