#!/usr/bin/env python3
"""The coprou objective (SPEC section 3) re-implemented in PyTorch, with autograd for the backward:
the PyTorch side of `coprou-bench loss`, and a parity check against parity/loss-*-s1.

  objective_torch.py --check DIR [--preset P] [--set KEY=VALUE,...]
      DIR is a parity folder (inputs/*.npy, expected.json, expected/d_*.npy). Computes the
      objective in float64 (preset: --preset, else expected.json's), prints one JSON line with the
      max relative error of the four scalars and max|dg|/max|g| per gradient file, and exits 0
      when all are <= --tol (1e-6), else 1.
  objective_torch.py --inputs DIR [--preset P] [--scales S] [--threads T] [--repeats 5] [--dtype float32]
      Times forward + backward (autograd) on the .npy inputs of DIR (the file names of a parity
      inputs/ folder), cast to --dtype; one warm-up run, then --repeats timed runs.
  objective_torch.py [--batch 4 --width 416 --height 128] [--preset P] [--scales S] [--threads T] [--repeats 5]
      The same timing on the synthetic inputs of `coprou-bench loss` (bench/coprou_bench.cpp):
      the same formulas and the same random stream (coprou::Rng(4), xoshiro256** seeded by
      SplitMix64, ported below), so both programs see the same float32 values.
  The timing modes print one JSON object:
      {"bench": "loss-<preset>[-s<scales>]", "impl": "pytorch", "batch", "width", "height",
       "threads", "repeats", "median_ms", "min_ms", "max_ms", "dtype", "torch"}

Importable: `config = preset_config("coprou-paper"); config["scales"] = 3;
values = objective(config, inputs)` with `inputs` a dict of tensors (see `load_inputs`);
`values["total"]` is a 0-dim tensor to call backward() on.

Conventions, as coprou does them (include/coprou/loss/, include/coprou/geometry/warp.hpp):
- X = D K^-1 p, X' = R X + t, (a, b, c) = K X', Z = max(c, 1e-3) (no gradient where clamped),
  (u, v) = (a, b) / Z; R = Rx Ry Rz (or Rodrigues with rotation=axis_angle).
- sampling `official`: u_n = 2u/(W-1) - 1 (v_n likewise), a coordinate with |u_n| > 1 (or NaN)
  is replaced by 2 (no gradient); valid = both kept; grid_sample(align_corners=False, zeros).
  `exact`: valid = 0 <= u <= W-1 and 0 <= v <= H-1, sampled at (u, v) itself
  (grid_sample(align_corners=True) of 2u/(W-1) - 1); invalid pixels sample exactly 0 in both
  (their coordinates are moved far outside the image), as coprou does.
- The warped reference sigma is clamped to [0, 1] after sampling (PyTorch's clamp passes the
  gradient on the closed interval, as coprou's clamp_backward).
- SSIM: 3x3 means of reflection-padded inputs, sigma = E[x^2] - mu^2, clamp((1 - S)/2, 0, 1).
- auto-mask: mean_c L1 (clamped in sc-depth) < mean_c |I_T - I_S|, strict, times valid; it
  is data (no gradient) and replaces valid in both means.
- geometry weighting `sigma`: diff * (1 - sigma_eff).detach() (the released stop-gradient);
  self-mask `constant`: r * (1 - diff).detach(); `with_gradient`: r * (1 - diff).
- masked means over the mask expanded over channels; rules fraction (n/(B H W) > 0.05),
  count (n C > 10000), plain (n > 0); a mean not taken is the constant 0.
- smoothness on d = D / (mean_HW D + 1e-7), forward differences, edge weights from the image.
- scales > 1: the whole objective again on 2x2 area-averaged images, depths and sigmas
  (odd last row/column dropped) with fx' = fx/2 (row 0 and 1, columns 0 and 1 halved) and
  c' = (c + 1/2)/2 - 1/2 (include/coprou/loss/pyramid.hpp), recursively; each value is
  (1/S) level_0 + ((S-1)/S) (mean of the coarser levels), as Objective::forward does; the
  poses are shared by every level.
"""
import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

PRESET_NAMES = ("coprou-official", "coprou-paper", "single-uncertainty", "sc-depth")


def default_config():
    """LossConfig's defaults (= the coprou-official preset)."""
    return {
        "preset": "coprou-official",
        "sampling": "official",      # official | exact
        "rotation": "euler",         # euler | axis_angle
        "min_depth": 1e-3,
        "uncertainty": "combined",   # combined | single | none
        "geometry_weighting": "sigma",  # sigma | plain
        "self_mask": "off",          # off | with_gradient | constant
        "auto_mask": True,
        "clamp_l1": False,
        "with_ssim": True,
        "alpha": 0.85,
        "ssim_c1": 0.01 ** 2,
        "ssim_c2": 0.03 ** 2,
        "sigma_min": 0.0,
        "sigma_max": 1.0,
        "sigma_eff_min": 0.0,
        "masked_mean": "fraction",   # fraction | count | plain
        "fraction_threshold": 0.05,
        "count_threshold": 10000.0,
        "w_photo": 1.0,
        "w_geo": 0.6,
        "w_smooth": 0.1,
        "smooth_eps": 1e-7,
        "scales": 1,
    }


def preset_config(name):
    """The presets of SPEC section 3 (LossConfig::preset_config)."""
    c = default_config()
    c["preset"] = name
    if name == "coprou-official":
        return c
    if name == "coprou-paper":
        c.update(sampling="exact", geometry_weighting="plain", masked_mean="plain", w_geo=0.5)
        return c
    if name == "single-uncertainty":
        c.update(uncertainty="single")
        return c
    if name == "sc-depth":
        c.update(uncertainty="none", geometry_weighting="plain", self_mask="with_gradient",
                 clamp_l1=True, masked_mean="count", w_geo=0.5)
        return c
    raise ValueError("unknown loss preset '%s' (expected %s)" % (name, ", ".join(PRESET_NAMES)))


_CHOICES = {
    "sampling": ("official", "exact"), "rotation": ("euler", "axis_angle"),
    "uncertainty": ("combined", "single", "none"), "geometry_weighting": ("plain", "sigma"),
    "self_mask": ("off", "with_gradient", "constant"), "masked_mean": ("fraction", "count", "plain"),
}


def set_option(c, key, value):
    """One switch by name, as coprou's LossConfig::set (and `coprou loss --set`)."""
    if key in _CHOICES:
        if key == "rotation" and value == "axis-angle":
            value = "axis_angle"
        if value not in _CHOICES[key]:
            raise ValueError("loss option %s: expected one of %s, got '%s'" % (key, _CHOICES[key], value))
        c[key] = value
    elif key in ("auto_mask", "clamp_l1", "with_ssim"):
        if value in ("on", "true", "1"):
            c[key] = True
        elif value in ("off", "false", "0"):
            c[key] = False
        else:
            raise ValueError("loss option %s: expected on/off, got '%s'" % (key, value))
    elif key == "scales":
        n = int(value)
        if not 1 <= n <= 6:
            raise ValueError("loss option scales: expected 1 to 6 levels, got %d" % n)
        c[key] = n
    elif key in ("fraction_threshold", "count_threshold", "alpha", "ssim_c1", "ssim_c2", "w_photo",
                 "w_geo", "w_smooth", "min_depth", "sigma_eff_min"):
        c[key] = float(value)
    else:
        raise ValueError("unknown loss option '%s'" % key)


def uses_sigma(c):
    return c["uncertainty"] != "none"


# ---------------------------------------------------------------------------------------------
# Geometry


def pose_vec2mat(pose, rotation="euler"):
    """[B,6] = [tx ty tz r0 r1 r2] -> R [B,3,3], t [B,3]."""
    t = pose[:, :3]
    r = pose[:, 3:]
    one = torch.ones_like(r[:, 0])
    zero = torch.zeros_like(r[:, 0])
    if rotation == "euler":
        cx, sx = torch.cos(r[:, 0]), torch.sin(r[:, 0])
        cy, sy = torch.cos(r[:, 1]), torch.sin(r[:, 1])
        cz, sz = torch.cos(r[:, 2]), torch.sin(r[:, 2])
        Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).view(-1, 3, 3)
        Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).view(-1, 3, 3)
        Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).view(-1, 3, 3)
        return Rx @ Ry @ Rz, t
    # Rodrigues: R = I + sin(th)/th [w]x + (1 - cos th)/th^2 [w]x^2, and I + [w]x near 0.
    wx, wy, wz = r[:, 0], r[:, 1], r[:, 2]
    K = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], 1).view(-1, 3, 3)
    th2 = (r * r).sum(1)
    small = th2 < 1e-20
    th2s = torch.where(small, torch.ones_like(th2), th2)
    th = torch.sqrt(th2s)
    a = torch.where(small, torch.ones_like(th), torch.sin(th) / th)
    b = torch.where(small, torch.zeros_like(th), (1 - torch.cos(th)) / th2s)
    eye = torch.eye(3, dtype=pose.dtype, device=pose.device).expand_as(K)
    return eye + a.view(-1, 1, 1) * K + b.view(-1, 1, 1) * (K @ K), t


_PIXELS = {}


def pixel_grid(H, W, dtype, device):
    """[3, H*W] homogeneous pixel coordinates (x = column, y = row, 1), cached."""
    key = (H, W, dtype, device)
    g = _PIXELS.get(key)
    if g is None:
        ys, xs = torch.meshgrid(torch.arange(H, dtype=dtype, device=device),
                                torch.arange(W, dtype=dtype, device=device), indexing="ij")
        g = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(H * W, dtype=dtype, device=device)], 0)
        _PIXELS[key] = g
    return g


def warp(depth, pose, K, c):
    """-> grid [B,H,W,2] for grid_sample, valid [B,1,H,W] (0/1, no gradient), Z [B,1,H,W]."""
    B, _, H, W = depth.shape
    R, t = pose_vec2mat(pose, c["rotation"])
    ray = torch.linalg.inv(K) @ pixel_grid(H, W, depth.dtype, depth.device)      # [B,3,HW]
    X = depth.reshape(B, 1, H * W) * ray
    abc = K @ (R @ X + t.unsqueeze(2))
    Z = abc[:, 2].clamp(min=c["min_depth"])
    u = abc[:, 0] / Z
    v = abc[:, 1] / Z
    un = 2 * u / (W - 1) - 1
    vn = 2 * v / (H - 1) - 1
    if c["sampling"] == "official":
        okx = (un.abs() <= 1).detach()
        oky = (vn.abs() <= 1).detach()
        un = un.masked_fill(~okx, 2.0)
        vn = vn.masked_fill(~oky, 2.0)
        valid = okx & oky
    else:
        valid = ((u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)).detach()
        # invalid pixels sample 0: move them outside (4 -> position 2.5(W-1) >= W for W >= 2)
        un = un.masked_fill(~valid, 4.0)
        vn = vn.masked_fill(~valid, 4.0)
    grid = torch.stack([un, vn], 2).view(B, H, W, 2)
    return grid, valid.view(B, 1, H, W).to(depth.dtype), Z.view(B, 1, H, W)


def sample(src, grid, c):
    return F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros",
                         align_corners=c["sampling"] == "exact")


# ---------------------------------------------------------------------------------------------
# Loss pieces


def ssim_loss(x, y, C1, C2):
    xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
    yp = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mx = F.avg_pool2d(xp, 3, 1)
    my = F.avg_pool2d(yp, 3, 1)
    vx = F.avg_pool2d(xp * xp, 3, 1) - mx * mx
    vy = F.avg_pool2d(yp * yp, 3, 1) - my * my
    cxy = F.avg_pool2d(xp * yp, 3, 1) - mx * my
    S = ((2 * mx * my + C1) * (2 * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2))
    return torch.clamp((1 - S) / 2, 0, 1)


def masked_mean(V, M, c):
    """Sum(V M)/Sum(M expanded over V's channels) under the rule; (value, taken, n)."""
    B, C, H, W = V.shape
    n = float(M.sum())
    rule = c["masked_mean"]
    if rule == "fraction":
        taken = n / (B * H * W) > c["fraction_threshold"]
    elif rule == "count":
        taken = n * C > c["count_threshold"]
    else:
        taken = n > 0
    if not taken:
        return V.new_zeros(()), False, n
    return (V * M).sum() / (n * C), True, n


def pairwise(c, I_T, I_S, D_T, D_S, S_T, S_S, pose, K):
    """One term L(T <- S): (photometric, geometry, stats)."""
    grid, valid, Z = warp(D_T, pose, K, c)
    combined = c["uncertainty"] == "combined"
    warped_img = sample(I_S, grid, c)
    if combined:
        ws = sample(torch.cat([D_S, S_S], 1), grid, c)
        warped_depth, warped_sigma = ws[:, :1], ws[:, 1:]
        warped_sigma = warped_sigma.clamp(c["sigma_min"], c["sigma_max"])
    else:
        warped_depth = sample(D_S, grid, c)
    l1 = (I_T - warped_img).abs()
    if c["clamp_l1"]:
        l1 = l1.clamp(0, 1)
    if c["auto_mask"]:
        with torch.no_grad():
            ident = (I_T - I_S).abs().mean(1, keepdim=True)
            M = (l1.mean(1, keepdim=True) < ident).to(I_T.dtype) * valid
    else:
        M = valid
    if c["with_ssim"]:
        a = c["alpha"]
        r = (1 - a) * l1 + a * ssim_loss(I_T, warped_img, c["ssim_c1"], c["ssim_c2"])
    else:
        r = l1
    diff = ((Z - warped_depth).abs() / (Z + warped_depth)).clamp(0, 1)
    if c["self_mask"] == "with_gradient":
        r = r * (1 - diff)
    elif c["self_mask"] == "constant":
        r = r * (1 - diff).detach()
    if uses_sigma(c):
        sigma = torch.sqrt(S_T * S_T + warped_sigma * warped_sigma) if combined else S_T
        if c["sigma_eff_min"] > 0:
            sigma = sigma.clamp(min=c["sigma_eff_min"])
        photo = r / sigma + torch.log(sigma)
        geo = diff * (1 - sigma).detach() if c["geometry_weighting"] == "sigma" else diff
    else:
        photo = r
        geo = diff
    p, p_taken, n = masked_mean(photo, M, c)
    g, g_taken, _ = masked_mean(geo, M, c)
    stats = {"valid_inbounds": float(valid.sum()), "mask_count": n, "photo_taken": p_taken,
             "geo_taken": g_taken}
    return p, g, stats


def smoothness(D, I, eps):
    d = D / (D.mean((2, 3), keepdim=True) + eps)
    gx = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    gy = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    with torch.no_grad():
        wx = torch.exp(-(I[:, :, :, :-1] - I[:, :, :, 1:]).abs().mean(1, keepdim=True))
        wy = torch.exp(-(I[:, :, :-1, :] - I[:, :, 1:, :]).abs().mean(1, keepdim=True))
    return (gx * wx).mean() + (gy * wy).mean()


def objective_level(c, inp):
    """One resolution: Objective::forward_level."""
    photometric = 0
    geometry = 0
    terms = []
    nref = len(inp["ref_imgs"])
    sig = uses_sigma(c)
    for k in range(nref):
        for fwd in (True, False):
            I_T, I_S = (inp["tgt_img"], inp["ref_imgs"][k]) if fwd else (inp["ref_imgs"][k], inp["tgt_img"])
            D_T, D_S = (inp["tgt_depth"], inp["ref_depths"][k]) if fwd else (inp["ref_depths"][k], inp["tgt_depth"])
            if sig:
                S_T, S_S = ((inp["tgt_sigma"], inp["ref_sigmas"][k]) if fwd
                            else (inp["ref_sigmas"][k], inp["tgt_sigma"]))
            else:
                S_T = S_S = None
            pose = inp["poses"][k] if fwd else inp["poses_inv"][k]
            p, g, st = pairwise(c, I_T, I_S, D_T, D_S, S_T, S_S, pose, inp["intrinsics"])
            photometric = photometric + p
            geometry = geometry + g
            st.update(ref=k, direction="forward" if fwd else "backward", photometric=float(p), geometry=float(g))
            terms.append(st)
    s_terms = [smoothness(inp["tgt_depth"], inp["tgt_img"], c["smooth_eps"])]
    for k in range(nref):
        s_terms.append(smoothness(inp["ref_depths"][k], inp["ref_imgs"][k], c["smooth_eps"]))
    smooth = s_terms[0]
    for s in s_terms[1:]:
        smooth = smooth + s
    total = c["w_photo"] * photometric + c["w_smooth"] * smooth + c["w_geo"] * geometry
    return {"photometric": photometric, "geometry": geometry, "smoothness": smooth, "total": total,
            "terms": terms, "smoothness_terms": [float(s) for s in s_terms]}


def pyramid_intrinsics(K):
    """K of the next coarser level (loss/pyramid.hpp): rows 0, 1: f/2, (c + 1/2)/2 - 1/2."""
    Kc = K.clone()
    Kc[:, :2, :2] = K[:, :2, :2] / 2
    Kc[:, :2, 2] = (K[:, :2, 2] + 0.5) / 2 - 0.5
    return Kc


def coarser_inputs(inp):
    down = lambda x: F.avg_pool2d(x, 2)  # 2x2 means, odd last row/column dropped
    H, W = inp["tgt_img"].shape[2:]
    if H // 2 < 2 or W // 2 < 2:
        raise ValueError("pyramid: a %dx%d image is too small for another level (need at least 4x4)" % (H, W))
    out = {"tgt_img": down(inp["tgt_img"]), "tgt_depth": down(inp["tgt_depth"]),
           "intrinsics": pyramid_intrinsics(inp["intrinsics"]),
           "ref_imgs": [down(x) for x in inp["ref_imgs"]], "ref_depths": [down(x) for x in inp["ref_depths"]],
           "poses": inp["poses"], "poses_inv": inp["poses_inv"]}
    if inp.get("tgt_sigma") is not None:
        out["tgt_sigma"] = down(inp["tgt_sigma"])
    if inp.get("ref_sigmas"):
        out["ref_sigmas"] = [down(x) for x in inp["ref_sigmas"]]
    return out


def objective(c, inp):
    """The whole objective (Objective::forward): a dict with photometric, geometry, smoothness,
    total (0-dim tensors: the means over the pyramid levels) and the finest level's terms."""
    v = objective_level(c, inp)
    S = c["scales"]
    if S == 1:
        return v
    cc = dict(c)
    cc["scales"] = S - 1
    coarse = objective(cc, coarser_inputs(inp))
    wf, wc = 1.0 / S, (S - 1.0) / S
    for key in ("photometric", "geometry", "smoothness", "total"):
        v[key] = wf * v[key] + wc * coarse[key]
    return v


# ---------------------------------------------------------------------------------------------
# Inputs


DIFFERENTIABLE = ("tgt_depth", "tgt_sigma", "ref_depth_", "ref_sigma_", "pose_", "pose_inv_")


def load_inputs(folder, dtype=torch.float64, requires_grad=True, with_sigma=True):
    """The .npy files of a parity inputs/ folder -> (inputs dict, {name: leaf tensor})."""
    def load(name):
        return torch.from_numpy(np.load(os.path.join(folder, name + ".npy"))).to(dtype).contiguous()

    def exists(name):
        return os.path.exists(os.path.join(folder, name + ".npy"))

    leaves = {}

    def leaf(name):
        t = load(name)
        if requires_grad:
            t.requires_grad_(True)
            leaves[name] = t
        return t

    inp = {"tgt_img": load("tgt_img"), "intrinsics": load("intrinsics"), "tgt_depth": leaf("tgt_depth"),
           "ref_imgs": [], "ref_depths": [], "ref_sigmas": [], "poses": [], "poses_inv": []}
    sig = with_sigma and exists("tgt_sigma")
    inp["tgt_sigma"] = leaf("tgt_sigma") if sig else None
    k = 0
    while exists("ref_img_%d" % k):
        inp["ref_imgs"].append(load("ref_img_%d" % k))
        inp["ref_depths"].append(leaf("ref_depth_%d" % k))
        if sig:
            inp["ref_sigmas"].append(leaf("ref_sigma_%d" % k))
        inp["poses"].append(leaf("pose_%d" % k))
        inp["poses_inv"].append(leaf("pose_inv_%d" % k))
        k += 1
    if k == 0:
        raise ValueError("%s: no ref_img_0.npy" % folder)
    return inp, leaves


M64 = 0xFFFFFFFFFFFFFFFF


class CoprouRng:
    """coprou::Rng (include/coprou/core/rng.hpp): SplitMix64 seeding a xoshiro256** stream."""

    def __init__(self, seed):
        s = seed & M64
        self.state = []
        for _ in range(4):
            s = (s + 0x9E3779B97F4A7C15) & M64
            z = s
            z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
            self.state.append(z ^ (z >> 31))

    def uniform(self, n):
        """n values of uniform() in [0, 1) (53 bits), in call order, as float64 numpy."""
        s0, s1, s2, s3 = self.state
        out = [0.0] * n
        scale = 1.0 / 9007199254740992.0
        for i in range(n):
            x = (s1 * 5) & M64
            r = ((((x << 7) | (x >> 57)) & M64) * 9) & M64
            t = (s1 << 17) & M64
            s2 ^= s0
            s3 ^= s1
            s1 ^= s2
            s0 ^= s3
            s2 ^= t
            s3 = ((s3 << 45) | (s3 >> 19)) & M64
            out[i] = (r >> 11) * scale
        self.state = [s0, s1, s2, s3]
        return np.array(out, dtype=np.float64)


def smooth_image(rng, B, H, W, shift, scale=1.0):
    """sin(0.11 (x/scale + shift) + c) cos(0.07 y/scale) + 0.1 U(-1, 1), [B,3,H,W] float32 (the
    benches'; the loss bench stretches the scene by scale = W/832, as coprou-bench loss does)."""
    u = rng.uniform(B * 3 * H * W).reshape(B, 3, H, W)
    x = np.arange(W, dtype=np.float64).reshape(1, 1, 1, W)
    y = np.arange(H, dtype=np.float64).reshape(1, 1, H, 1)
    ch = np.arange(3, dtype=np.float64).reshape(1, 3, 1, 1)
    return (np.sin(0.11 * (x / scale + shift) + ch) * np.cos(0.07 * (y / scale)) +
            0.1 * (-1.0 + 2.0 * u)).astype(np.float32)


def slanted_map(rng, B, H, W, lo, hi):
    """lo + (hi - lo) y/H + 0.05 U(0, 1), [B,1,H,W] float32."""
    u = rng.uniform(B * H * W).reshape(B, 1, H, W)
    y = np.arange(H, dtype=np.float64).reshape(1, 1, H, 1)
    return (lo + (hi - lo) * (y / H) + 0.05 * u).astype(np.float32)


def bench_intrinsics(B, H, W):
    K = np.zeros((B, 3, 3), dtype=np.float32)
    K[:, 0, 0] = K[:, 1, 1] = np.float32(0.58 * W)
    K[:, 0, 2] = np.float32(0.5 * W)
    K[:, 1, 2] = np.float32(0.5 * H)
    K[:, 2, 2] = 1
    return K


def synthetic_arrays(B, H, W):
    """The inputs of `coprou-bench loss` (Rng(4), same call order), as float32 numpy arrays
    named like a parity inputs/ folder."""
    rng = CoprouRng(4)
    scale = W / 832.0  # the same scene at every size
    a = {"tgt_img": smooth_image(rng, B, H, W, 0.0, scale), "tgt_depth": slanted_map(rng, B, H, W, 30, 3),
         "tgt_sigma": slanted_map(rng, B, H, W, 0.2, 0.6), "intrinsics": bench_intrinsics(B, H, W)}
    for k in range(2):
        a["ref_img_%d" % k] = smooth_image(rng, B, H, W, -2.0 if k == 0 else 2.0, scale)
        a["ref_depth_%d" % k] = slanted_map(rng, B, H, W, 30, 3)
        a["ref_sigma_%d" % k] = slanted_map(rng, B, H, W, 0.2, 0.6)
        p = np.zeros((B, 6), dtype=np.float32)
        q = np.zeros((B, 6), dtype=np.float32)
        p[:, 2] = 0.8 if k == 0 else -0.8   # pose_k: +0.8 for k = 0, -0.8 for k = 1
        q[:, 2] = -p[:, 2]                  # pose_inv_k: the opposite
        a["pose_%d" % k] = p
        a["pose_inv_%d" % k] = q
    return a


def inputs_from_arrays(arrays, dtype, with_sigma=True):
    t = lambda n: torch.from_numpy(np.ascontiguousarray(arrays[n])).to(dtype)
    leaves = {}

    def leaf(n):
        x = t(n).requires_grad_(True)
        leaves[n] = x
        return x

    K = sum(1 for n in arrays if n.startswith("ref_img_"))
    inp = {"tgt_img": t("tgt_img"), "intrinsics": t("intrinsics"), "tgt_depth": leaf("tgt_depth"),
           "tgt_sigma": leaf("tgt_sigma") if with_sigma else None,
           "ref_imgs": [t("ref_img_%d" % k) for k in range(K)],
           "ref_depths": [leaf("ref_depth_%d" % k) for k in range(K)],
           "ref_sigmas": [leaf("ref_sigma_%d" % k) for k in range(K)] if with_sigma else [],
           "poses": [leaf("pose_%d" % k) for k in range(K)],
           "poses_inv": [leaf("pose_inv_%d" % k) for k in range(K)]}
    return inp, leaves


# ---------------------------------------------------------------------------------------------
# CLI


def timed(fn, warmup, repeats):
    for _ in range(warmup):
        fn()
    ms = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ms.append((time.perf_counter() - t0) * 1000.0)
    return ms


def timing_report(name, B, W, H, threads, ms, extra=None):
    j = {"bench": name, "impl": "pytorch", "batch": B, "width": W, "height": H, "threads": threads,
         "repeats": len(ms), "median_ms": round(statistics.median(ms), 3), "min_ms": round(min(ms), 3),
         "max_ms": round(max(ms), 3)}
    if extra:
        j.update(extra)
    return json.dumps(j)


def run_check(a, cfg_from):
    folder = a.check
    with open(os.path.join(folder, "expected.json")) as f:
        expected = json.load(f)
    cfg = cfg_from(a.preset or expected.get("preset", "coprou-official"))
    inp, leaves = load_inputs(os.path.join(folder, "inputs"), torch.float64, True, uses_sigma(cfg))
    v = objective(cfg, inp)
    v["total"].backward()
    scal = {}
    for key in ("photometric", "geometry", "smoothness", "total"):
        e = float(expected[key])
        scal[key] = abs(float(v[key]) - e) / max(abs(e), 1e-300)
    grads = {}
    gdir = os.path.join(folder, "expected")
    for fn in sorted(os.listdir(gdir)):
        if not (fn.startswith("d_") and fn.endswith(".npy")):
            continue
        name = fn[2:-4]
        ref = np.load(os.path.join(gdir, fn))
        t = leaves.get(name)
        if t is None:
            grads[name] = float("inf")  # an expected gradient this preset does not produce
            continue
        g = t.grad.numpy() if t.grad is not None else np.zeros_like(ref)
        if g.shape != ref.shape:
            grads[name] = float("inf")
            continue
        den = float(np.abs(ref).max())
        grads[name] = float(np.abs(g - ref).max()) / (den if den > 0 else 1.0)
    counts_ok = None
    if cfg["scales"] == 1 and "terms" in expected:
        counts_ok = all(int(round(t["mask_count"])) == int(e["mask_count"]) and
                        int(round(t["valid_inbounds"])) == int(e["valid_inbounds"])
                        for t, e in zip(v["terms"], expected["terms"]))
    max_s = max(scal.values())
    max_g = max(grads.values()) if grads else 0.0
    ok = max_s <= a.tol and max_g <= a.tol and bool(grads)
    print(json.dumps({"check": folder, "preset": cfg["preset"], "impl": "pytorch", "torch": torch.__version__,
                      "scalar_rel_err": {k: float("%.3e" % x) for k, x in scal.items()},
                      "max_scalar_rel_err": float("%.3e" % max_s),
                      "grad_err_rel_to_max": {k: float("%.3e" % x) for k, x in grads.items()},
                      "max_grad_err_rel_to_max": float("%.3e" % max_g),
                      "mask_counts_match": counts_ok, "tol": a.tol, "pass": ok}))
    return 0 if ok else 1


def run_timing(a, cfg_from):
    cfg = cfg_from(a.preset or "coprou-official")
    dtype = {"float32": torch.float32, "float64": torch.float64}[a.dtype]
    sig = uses_sigma(cfg)
    if a.inputs:
        folder = a.inputs
        if not os.path.exists(os.path.join(folder, "tgt_img.npy")) and os.path.isdir(os.path.join(folder, "inputs")):
            folder = os.path.join(folder, "inputs")  # a parity folder itself
        inp, leaves = load_inputs(folder, dtype, True, sig)
    else:
        B, W, H = a.batch or 4, a.width or 416, a.height or 128  # coprou-bench loss's defaults
        inp, leaves = inputs_from_arrays(synthetic_arrays(B, H, W), dtype, sig)
    B, _, H, W = inp["tgt_img"].shape

    def step():
        for t in leaves.values():
            t.grad = None
        v = objective(cfg, inp)
        v["total"].backward()

    ms = timed(step, 1, a.repeats)
    name = "loss-" + cfg["preset"] + ("-s%d" % cfg["scales"] if cfg["scales"] > 1 else "")
    print(timing_report(name, B, W, H, a.threads, ms, {"dtype": a.dtype, "torch": torch.__version__}))
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", metavar="DIR")
    p.add_argument("--inputs", metavar="DIR")
    p.add_argument("--preset", choices=PRESET_NAMES)
    p.add_argument("--scales", type=int)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="override one switch of the preset (coprou's LossConfig keys)")
    p.add_argument("--batch", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--tol", type=float, default=1e-6)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)

    def cfg_from(name):
        c = preset_config(name)
        for item in a.set:
            for kv in item.split(","):
                if kv:
                    k, _, val = kv.partition("=")
                    set_option(c, k.strip(), val.strip())
        if a.scales is not None:
            set_option(c, "scales", str(a.scales))
        return c

    try:
        if a.check:
            return run_check(a, cfg_from)
        return run_timing(a, cfg_from)
    except (ValueError, OSError, KeyError) as e:
        print("objective_torch.py: error: %s" % e, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
