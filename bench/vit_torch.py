#!/usr/bin/env python3
"""The PyTorch side of `coprou-bench vit-forward` and `coprou-bench dpt-train`: our own PyTorch
implementation of the paper's DepthNet (DINOv2 ViT-S/14 + the two-branch DPT head), written from
parity/depthnet-vits-s5/README.md, CPU, a fixed thread count. Prints one JSON line with
median_ms, like coprou-bench.

  vit_torch.py vit-forward [--batch 1 --width 826 --height 266] [--threads 2] [--repeats 5] [--onednn 1]
      one forward of the frozen backbone under torch.no_grad() on [B,3,H,W] (H, W multiples of
      14) to its four feature maps [B,384,H/14,W/14]. Debian's torch 1.13 runs nn.Linear and
      matmul on its generic (reference) BLAS (torch.__config__.show(): BLAS_INFO=generic), about
      2 GFLOP/s here; --onednn 1 converts the Linear layers (and the patch conv) with
      torch.utils.mkldnn.to_mkldnn so they run on oneDNN, as the convolutions do (the attention's
      two batched matmuls stay on the generic BLAS).
  vit_torch.py dpt-train [--batch 4 --width 826 --height 266] [--out-width 416 --out-height 128]
                         [--threads 2] [--repeats 5]
      zero the gradients, the head's forward from four random feature maps (no gradient) to
      [B,2,Ho,Wo] and autograd's backward from a random output gradient (parameter gradients).
  vit_torch.py check-parity DIR [--threads 1]
      the hash-rule weights of DIR (parity/depthnet-vits-s5: weights_rule.md, state_dict.txt,
      its test vectors and sha256 digests), the input prepared from image.png, then the network in
      float32 (D, Sigma and the intermediates against the float32 files, <= 1e-4) and in float64
      (against the _float64 files, --tol64).

One warm-up run, then --repeats timed runs; median/min/max in ms.

The network (README sections 4-5; names are the released state_dict keys, `pretrained.*`,
`depth_head.*`):
  - patch embedding Conv2d 3->384, 14x14/14; class token first; position embeddings: the class row,
    the 37x37 grid resized bicubically with scale_factor ((ph+0.1)/37, (pw+0.1)/37),
    align_corners=False, in float32 whatever the model's dtype (as released);
  - 12 pre-norm blocks: x += ls1 * proj(attn(LN1(x))), x += ls2 * fc2(GELU(fc1(LN2(x)))), 6 heads
    of 64, q scaled by 1/8 before q k^T, exact GELU, LayerNorm eps 1e-6;
  - features: the outputs of blocks 2, 5, 8, 11 through the final norm, class token dropped,
    [B,384,ph,pw];
  - head: projects (1x1), resize layers (ConvT 4/4, ConvT 2/2, identity, conv 3x3/2),
    layerK_rn (3x3, no bias), fusion blocks with residual conv units (ReLU before each conv),
    bilinear align_corners=True resizes, two output branches with sigmoids, the final resize of
    [s ; Sigma] to the output size (depth D = 1/(10 s + 0.01) is never interpolated).
Benchmark weights are drawn like coprou-bench's init_vit_weights (matrices and kernels
U(-1,1) sqrt(3/fan_in), LayerNorm gains 1 + U(-0.1,0.1), LayerScale 0.15 + U(-0.05,0.05), biases
U(-0.02,0.02), tokens and embeddings U(-1,1)) from torch's seeded generator: the same
distributions as coprou-bench, not the same values.
"""
import argparse
import hashlib
import json
import math
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import objective_torch as obj  # noqa: E402  (timed, timing_report)

PATCH, GRID, OFFSET = 14, 37, 0.1


# ---------------------------------------------------------------- backbone (README section 4)

class Mlp(nn.Module):
    def __init__(self, d, hidden):
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.fc2 = nn.Linear(hidden, d)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))  # exact (erf) GELU


class Attention(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)

    def forward(self, x):
        B, T, d = x.shape
        dh = d // self.heads
        qkv = self.qkv(x).reshape(B, T, 3, self.heads, dh).permute(2, 0, 3, 1, 4)  # [3, B, heads, T, dh]
        q, k, v = qkv[0] * dh ** -0.5, qkv[1], qkv[2]
        a = torch.softmax(q @ k.transpose(-2, -1), dim=-1)
        o = (a @ v).transpose(1, 2).reshape(B, T, d)  # heads concatenated head-major
        return self.proj(o)


class LayerScale(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(d))

    def forward(self, x):
        return x * self.gamma


class Block(nn.Module):
    def __init__(self, d, heads, hidden):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.attn = Attention(d, heads)
        self.ls1 = LayerScale(d)
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.mlp = Mlp(d, hidden)
        self.ls2 = LayerScale(d)

    def forward(self, x, tap=None):
        h = self.norm1(x)
        a = self.attn(h)
        x = x + self.ls1(a)
        m = self.mlp(self.norm2(x))
        if tap is not None:
            tap["norm1"], tap["attn"], tap["mlp"] = h, a, m
        return x + self.ls2(m)


class PatchEmbed(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.proj = nn.Conv2d(3, d, PATCH, stride=PATCH)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)  # [B, ph*pw, d], token 1 + py*pw + px


class Vit(nn.Module):
    """DINOv2 ViT-S/14: dim 384, 12 blocks, 6 heads, features after blocks 2, 5, 8, 11."""

    def __init__(self, d=384, depth=12, heads=6, out_indices=(2, 5, 8, 11)):
        super().__init__()
        self.out_indices = out_indices
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + GRID * GRID, d))
        self.mask_token = nn.Parameter(torch.zeros(1, d))  # unused
        self.patch_embed = PatchEmbed(d)
        self.blocks = nn.ModuleList(Block(d, heads, 4 * d) for _ in range(depth))
        self.norm = nn.LayerNorm(d, eps=1e-6)

    def pos_embed_for(self, ph, pw):
        pe = self.pos_embed
        if ph * pw == GRID * GRID and ph == pw:
            return pe  # the released early return
        d = pe.shape[-1]
        grid = pe[:, 1:].float().reshape(1, GRID, GRID, d).permute(0, 3, 1, 2)  # rows = image rows
        sf = ((ph + OFFSET) / GRID, (pw + OFFSET) / GRID)
        g = F.interpolate(grid, scale_factor=sf, mode="bicubic", align_corners=False)
        assert g.shape[-2:] == (ph, pw), g.shape
        g = g.to(pe.dtype).permute(0, 2, 3, 1).reshape(1, ph * pw, d)
        return torch.cat([pe[:, :1], g], dim=1)

    def forward(self, x, taps=None):
        B, _, H, W = x.shape
        assert H % PATCH == 0 and W % PATCH == 0, "H and W must be multiples of 14"
        ph, pw = H // PATCH, W // PATCH
        patches = self.patch_embed(x)
        pos = self.pos_embed_for(ph, pw)
        t = torch.cat([self.cls_token.expand(B, -1, -1), patches], dim=1) + pos
        if taps is not None:
            taps.update(patch_embed=patches, pos_embed_added=pos, tokens_in=t)
        feats = []
        for i, blk in enumerate(self.blocks):
            tap = {} if taps is not None and i == 0 else None
            t = blk(t, tap)
            if tap:
                taps.update({"block00_" + k: v for k, v in tap.items()})
            if taps is not None:
                taps["block%02d" % i] = t
            if i in self.out_indices:
                f = self.norm(t)
                if taps is not None:
                    taps["feat_block%02d" % i], taps["cls_block%02d" % i] = f[:, 1:], f[:, 0]
                feats.append(f[:, 1:].transpose(1, 2).reshape(B, -1, ph, pw))
        return feats


# ---------------------------------------------------------------- head (README section 5)

def up(x, size):
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


class ResidualConvUnit(nn.Module):
    def __init__(self, f):
        super().__init__()
        self.conv1 = nn.Conv2d(f, f, 3, padding=1)
        self.conv2 = nn.Conv2d(f, f, 3, padding=1)

    def forward(self, z):
        return self.conv2(F.relu(self.conv1(F.relu(z)))) + z


class FusionBlock(nn.Module):
    def __init__(self, f):
        super().__init__()
        self.out_conv = nn.Conv2d(f, f, 1)
        self.resConfUnit1 = ResidualConvUnit(f)
        self.resConfUnit2 = ResidualConvUnit(f)

    def forward(self, x0, x1, size):
        if x1 is not None:
            x0 = x0 + self.resConfUnit1(x1)
        return self.out_conv(up(self.resConfUnit2(x0), size))


class Scratch(nn.Module):
    def __init__(self, out_channels, f, f2):
        super().__init__()
        for k, c in enumerate(out_channels):
            setattr(self, "layer%d_rn" % (k + 1), nn.Conv2d(c, f, 3, padding=1, bias=False))
        for k in range(4):
            setattr(self, "refinenet%d" % (k + 1), FusionBlock(f))
        for name in ("output", "uncertainty"):
            setattr(self, name + "_conv1", nn.Conv2d(f, f // 2, 3, padding=1))
            setattr(self, name + "_conv2", nn.Sequential(nn.Conv2d(f // 2, f2, 3, padding=1), nn.ReLU(),
                                                         nn.Conv2d(f2, 1, 1)))


class DptHead(nn.Module):
    """The `vits` head: features 64, out_channels 48, 96, 192, 384, two sigmoid branches."""

    def __init__(self, d=384, f=64, out_channels=(48, 96, 192, 384), f2=32):
        super().__init__()
        self.projects = nn.ModuleList(nn.Conv2d(d, c, 1) for c in out_channels)
        c = out_channels
        self.resize_layers = nn.ModuleList([nn.ConvTranspose2d(c[0], c[0], 4, stride=4),
                                            nn.ConvTranspose2d(c[1], c[1], 2, stride=2), nn.Identity(),
                                            nn.Conv2d(c[3], c[3], 3, stride=2, padding=1)])
        self.scratch = Scratch(out_channels, f, f2)

    def forward(self, feats, out_size, taps=None):
        """feats: 4 x [B,d,ph,pw] -> [B,2,Ho,Wo] = up([s ; Sigma], out_size)."""
        ph, pw = feats[0].shape[-2:]
        s = self.scratch
        proj = [p(x) for p, x in zip(self.projects, feats)]
        layer = [r(x) for r, x in zip(self.resize_layers, proj)]
        rn = [getattr(s, "layer%d_rn" % (k + 1))(layer[k]) for k in range(4)]
        path4 = s.refinenet4(rn[3], None, rn[2].shape[-2:])
        path3 = s.refinenet3(path4, rn[2], rn[1].shape[-2:])
        path2 = s.refinenet2(path3, rn[1], rn[0].shape[-2:])
        h0, w0 = rn[0].shape[-2:]
        path1 = s.refinenet1(path2, rn[0], (2 * h0, 2 * w0))
        branch = []
        for name in ("output", "uncertainty"):
            c1 = getattr(s, name + "_conv1")(path1)
            branch.append(torch.sigmoid(getattr(s, name + "_conv2")(up(c1, (PATCH * ph, PATCH * pw)))))
        if taps is not None:
            for k in range(4):
                taps["proj%d" % (k + 1)], taps["layer%d" % (k + 1)] = proj[k], layer[k]
                taps["layer%d_rn" % (k + 1)] = rn[k]
            taps.update(path_4=path4, path_3=path3, path_2=path2, path_1=path1,
                        head_depth_sigmoid=branch[0], head_sigma_sigmoid=branch[1])
        return up(torch.cat(branch, dim=1), out_size)


class VitDepthNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.pretrained = Vit()
        self.depth_head = DptHead()

    def forward(self, x, out_size, taps=None):
        out = self.depth_head(self.pretrained(x, taps), out_size, taps)
        return 1.0 / (10.0 * out[:, :1] + 0.01), out[:, 1:]  # D, Sigma


# ---------------------------------------------------------------- benchmarks

def init_bench_weights(net, seed):
    """coprou-bench's init_vit_weights: the same distributions, torch's generator."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in net.named_parameters():
            center, scale = 0.0, 1.0
            if p.dim() >= 2 and name.endswith("weight"):
                scale = math.sqrt(3.0 / (p[0].numel()))
            elif name.endswith("gamma"):
                center, scale = 0.15, 0.05
            elif name.endswith("weight"):
                center, scale = 1.0, 0.1
            elif name.endswith("bias"):
                scale = 0.02
            p.copy_(center + scale * (2 * torch.rand(p.shape, generator=g) - 1))


def uniform(shape, lo, hi, g):
    return lo + (hi - lo) * torch.rand(shape, generator=g)


def check_size(W, H):
    if W % PATCH or H % PATCH:
        sys.exit("vit_torch.py: --width %d --height %d: both must be multiples of 14" % (W, H))


def cmd_vit_forward(a):
    B, W, H = a.batch or 1, a.width or 826, a.height or 266
    check_size(W, H)
    vit = Vit().eval()
    init_bench_weights(vit, 11)
    vit.requires_grad_(False)
    if a.onednn:
        from torch.utils import mkldnn
        vit = mkldnn.to_mkldnn(vit)
    x = uniform((B, 3, H, W), -2, 2, torch.Generator().manual_seed(12))

    def run():
        with torch.no_grad():
            vit(x)

    ms = obj.timed(run, 1, a.repeats)
    return obj.timing_report("vit-forward", B, W, H, a.threads, ms,
                             {"tokens": 1 + (H // PATCH) * (W // PATCH), "onednn_linear": bool(a.onednn),
                              "torch": torch.__version__})


def cmd_dpt_train(a):
    B, W, H = a.batch or 4, a.width or 826, a.height or 266
    Wo, Ho = a.out_width or 416, a.out_height or 128
    check_size(W, H)
    head = DptHead()
    init_bench_weights(head, 13)
    g = torch.Generator().manual_seed(14)
    feats = [uniform((B, 384, H // PATCH, W // PATCH), -1.7, 1.7, g) for _ in range(4)]  # no grad
    d_out = uniform((B, 2, Ho, Wo), -1, 1, g)
    params = list(head.parameters())

    def step():
        for p in params:
            p.grad = None
        head(feats, (Ho, Wo)).backward(d_out)

    ms = obj.timed(step, 1, a.repeats)
    return obj.timing_report("dpt-train", B, W, H, a.threads, ms,
                             {"out_width": Wo, "out_height": Ho, "torch": torch.__version__})


# ---------------------------------------------------------------- parity (parity/depthnet-vits-s5)

def hash_weights(folder, net, e):
    """Fills `net` from state_dict.txt with the hash rule; checks the rule's test vectors, every
    tensor's sha256 and the whole model's. Returns a dict of the checks."""
    import numpy as np
    from train_step_torch import hash_rule_values  # the rule of weights_rule.md, vectorised
    rows = []
    with open(os.path.join(folder, "state_dict.txt")) as f:
        for line in f:
            if line.strip() and not line.startswith("#"):
                name, dtype, shape, _rule, center, scale, sha = line.split()
                rows.append((name, tuple(int(s) for s in shape.split(",")), center, scale, sha))
    # the rule's test vectors first (expected.json weight_test_vectors: bit patterns)
    vec_bad = 0
    for tv in e["weight_test_vectors"]:
        shape = next(r[1] for r in rows if r[0] == tv["name"])
        vals = hash_rule_values(tv["name"], shape, tv["center"], tv["scale"]).reshape(-1)
        for el in tv["elements"]:
            if "0x%08x" % int(vals[el["i"]:el["i"] + 1].view(np.uint32)[0]) != el["bits"]:
                vec_bad += 1
    state = net.state_dict()
    whole = hashlib.sha256()
    sha_bad, missing = [], []
    for name, shape, center, scale, sha in rows:
        val = hash_rule_values(name, shape, center, scale)
        b = val.astype("<f4").tobytes()
        whole.update(b)
        if hashlib.sha256(b).hexdigest() != sha:
            sha_bad.append(name)
        if name not in state:
            missing.append(name)
            continue
        with torch.no_grad():
            state[name].copy_(torch.from_numpy(val))
    unfilled = sorted(set(state) - {r[0] for r in rows})
    return {"tensors": len(rows), "test_vector_mismatches": vec_bad, "sha256_mismatches": sha_bad,
            "model_sha256_ok": whole.hexdigest() == e["weights_sha256"], "not_in_network": missing,
            "network_tensors_not_filled": unfilled}


def prepared_input(folder):
    """README section 3: a = float32(p)/255 in float32; x = float32((a - mean)/std) in float64."""
    import numpy as np
    from torchvision.io import read_image
    p = read_image(os.path.join(folder, "image.png")).numpy()  # uint8 [3, H, W], RGB
    a = p.astype(np.float32) / np.float32(255.0)
    mean = np.array([0.485, 0.456, 0.406]).reshape(3, 1, 1)
    std = np.array([0.229, 0.224, 0.225]).reshape(3, 1, 1)
    return ((a.astype(np.float64) - mean) / std).astype(np.float32)[None]


def cmd_check_parity(a):
    import numpy as np
    folder = a.check_dir
    with open(os.path.join(folder, "expected.json")) as f:
        e = json.load(f)
    net = VitDepthNet().eval()
    weights = hash_weights(folder, net, e)
    inter = os.path.join(folder, "expected_intermediate")
    x_ref = np.load(os.path.join(inter, "input.npy"))
    x_np = prepared_input(folder)
    input_exact = bool(np.array_equal(x_np, x_ref))
    out_size = tuple(e["forward"]["input_size_hw"])
    res = {"check": folder, "impl": "pytorch", "torch": torch.__version__, "weights": weights,
           "input_from_png_bit_exact": input_exact}
    errs = {}
    ok = input_exact and not weights["sha256_mismatches"] and weights["model_sha256_ok"] and \
        weights["test_vector_mismatches"] == 0 and not weights["not_in_network"] and \
        not weights["network_tensors_not_filled"]
    for dtype, suffix, tol in ((torch.float32, "", 1e-4), (torch.float64, "_float64", a.tol64)):
        net = net.to(dtype)
        taps = {} if dtype == torch.float32 else None
        with torch.no_grad():
            D, S = net(torch.from_numpy(x_np).to(dtype), out_size, taps)
        D_ref = np.load(os.path.join(folder, "expected_depth%s.npy" % suffix))
        S_ref = np.load(os.path.join(folder, "expected_sigma%s.npy" % suffix))
        key = "float32" if dtype == torch.float32 else "float64"
        d_rel = float((np.abs(D.numpy() - D_ref) / D_ref).max())
        s_abs = float(np.abs(S.numpy() - S_ref).max())
        errs[key] = {"depth_max_rel": float("%.3e" % d_rel), "sigma_max_abs": float("%.3e" % s_abs), "tol": tol}
        ok = ok and d_rel <= tol and s_abs <= tol
        if taps is not None:
            worst, worst_name, n = 0.0, "", 0
            for fn in sorted(os.listdir(inter)):
                name = fn[:-4]
                if name == "input":
                    continue
                t = taps[name].numpy()
                ref = np.load(os.path.join(inter, fn))
                dev = float(np.abs(t.reshape(ref.shape) - ref).max())
                n += 1
                if dev > worst:
                    worst, worst_name = dev, name
            errs[key]["intermediates"] = n
            errs[key]["intermediates_max_abs"] = float("%.3e" % worst)
            errs[key]["intermediates_worst"] = worst_name
            ok = ok and n == 37 and worst <= 1e-4
    res["errors"] = errs
    res["pass"] = bool(ok)
    print(json.dumps(res))
    return 0 if ok else 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("bench", choices=["vit-forward", "dpt-train", "check-parity"])
    p.add_argument("check_dir", nargs="?", metavar="DIR", help="check-parity: a depthnet-vits-s5 folder")
    p.add_argument("--tol64", type=float, default=1e-10, help="check-parity: float64 D (relative) and Sigma")
    p.add_argument("--batch", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--out-width", type=int)
    p.add_argument("--out-height", type=int)
    p.add_argument("--onednn", type=int, default=0, help="vit-forward: Linear layers on oneDNN (1) or nn.Linear (0)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.bench == "check-parity":
        if not a.check_dir:
            p.error("check-parity needs DIR (e.g. ../shared/parity/depthnet-vits-s5)")
        return cmd_check_parity(a)
    print(cmd_vit_forward(a) if a.bench == "vit-forward" else cmd_dpt_train(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
