#!/usr/bin/env python3
"""Moves network weights between coprou and the authors' PyTorch code (docs/scaling.md).

  convert_checkpoint.py to-coprou CKPT --out DIR [--net posenet|depthnet]
      CKPT: a state_dict `.pth`, a `.pth.tar` holding {'state_dict': ...} (SC-Depth / CoProU
      style), or a Lightning `.ckpt` whose state_dict has `pose_net.` / `disp_net.` prefixes.
      Writes DIR/posenet.safetensors and/or DIR/depthnet.safetensors (float32, the released names,
      which are coprou's names). A file without prefixes needs --net.
  convert_checkpoint.py to-torch DIR_OR_FILE --out FILE [--format pth-tar|state-dict|lightning]
      DIR: a folder with posenet.safetensors and/or depthnet.safetensors (e.g. a run's final/);
      FILE: one safetensors file (then --net names it for the lightning format). Writes
      pth-tar ({'state_dict': sd}, what the release's test scripts load; default), a bare
      state_dict, or one Lightning-style {'state_dict': {'pose_net.*', 'disp_net.*'}}.
  convert_checkpoint.py check-posenet POSE.pth --sequence SEQ --poses COPROU_POSES.txt
      [--width W --height H] [--tolerance 1e-5]
      Runs our PyTorch definition of the PoseNet (torchvision's resnet18 with a 6-channel stem at
      full width) with the converted weights on SEQ/image_2/*.png, chains the trajectory as
      `coprou vo` does and compares it with coprou's (KITTI format): exit 1 beyond the tolerance.

Only NumPy and PyTorch (Debian's python3-torch) are needed; safetensors is read and written here.
"""
import argparse
import json
import os
import struct
import sys

import numpy as np

DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64, "I32": np.int32}
NAMES = {np.dtype(v).str: k for k, v in DTYPES.items()}


def fail(msg):
    print("convert_checkpoint: error: " + msg, file=sys.stderr)
    sys.exit(1)


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        fail("%s: too short for a safetensors file" % path)
    n = struct.unpack("<Q", data[:8])[0]
    if n > len(data) - 8:
        fail("%s: header length %d beyond the file (%d bytes)" % (path, n, len(data)))
    try:
        header = json.loads(data[8:8 + n])
    except ValueError as e:
        fail("%s: the header is not JSON (%s)" % (path, e))
    out = {}
    base = 8 + n
    for name, info in header.items():
        if name == "__metadata__":
            continue
        dt = info.get("dtype")
        if dt not in DTYPES:
            fail("%s: tensor %s has unsupported dtype %s" % (path, name, dt))
        lo, hi = info["data_offsets"]
        if not (0 <= lo <= hi <= len(data) - base):
            fail("%s: tensor %s: data offsets [%d, %d) beyond the file" % (path, name, lo, hi))
        a = np.frombuffer(data[base + lo:base + hi], dtype=np.dtype(DTYPES[dt]).newbyteorder("<"))
        shape = info["shape"]
        if a.size != int(np.prod(shape)):
            fail("%s: tensor %s: %d values for shape %s" % (path, name, a.size, shape))
        out[name] = a.reshape(shape).astype(DTYPES[dt])
    return out


def write_safetensors(path, tensors):
    """Tensors in the given order, float32 (int64 kept), written to a temporary file and renamed."""
    header, blobs, offset = {}, [], 0
    for name, a in tensors.items():
        a = np.asarray(a, order="C")  # (ascontiguousarray would make a 0-d counter 1-d)
        if a.dtype != np.int64:
            a = a.astype("<f4")
        else:
            a = a.astype("<i8")
        raw = a.tobytes()
        header[name] = {"dtype": "F32" if a.dtype.kind == "f" else "I64", "shape": list(a.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    tmp = path + ".tmp%d" % os.getpid()
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def torch_load(path):
    import torch
    try:
        return torch.load(path, map_location="cpu")
    except ModuleNotFoundError as e:
        fail("%s: the checkpoint pickles objects of a module that is not installed (%s); save its "
             "state_dict alone with the authors' code" % (path, e))
    except Exception as e:  # noqa: BLE001 - any unreadable file is one clear line
        fail("%s: cannot read it with torch.load (%s)" % (path, e))


def split_networks(sd, net):
    """{name: array} → {'posenet': {...}, 'depthnet': {...}} by the Lightning prefixes or --net."""
    prefixes = {"pose_net.": "posenet", "disp_net.": "depthnet"}
    nets = {}
    for k, v in sd.items():
        for p, n in prefixes.items():
            if k.startswith(p):
                nets.setdefault(n, {})[k[len(p):]] = v
                break
        else:
            if net is None:
                fail("tensor '%s' has neither a pose_net. nor a disp_net. prefix: say which network "
                     "the file holds with --net posenet|depthnet" % k)
            nets.setdefault(net, {})[k] = v
    return nets


def cmd_to_coprou(a):
    obj = torch_load(a.checkpoint)
    sd = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(sd, dict):
        fail("%s: expected a state_dict or a dict with 'state_dict'" % a.checkpoint)
    arrays = {}
    for k, v in sd.items():
        if not hasattr(v, "detach"):
            fail("%s: entry '%s' is not a tensor" % (a.checkpoint, k))
        t = v.detach().cpu()
        arrays[k] = t.numpy().astype(np.int64 if t.dtype.is_floating_point is False else np.float32)
    nets = split_networks(arrays, a.net)
    os.makedirs(a.out, exist_ok=True)
    for n, tensors in nets.items():
        path = os.path.join(a.out, n + ".safetensors")
        write_safetensors(path, tensors)
        print("%s: %d tensors" % (path, len(tensors)))


def cmd_to_torch(a):
    import torch
    from collections import OrderedDict
    if os.path.isdir(a.source):
        nets = {}
        for n in ("posenet", "depthnet"):
            p = os.path.join(a.source, n + ".safetensors")
            if os.path.exists(p):
                nets[n] = read_safetensors(p)
        if not nets:
            fail("%s: no posenet.safetensors or depthnet.safetensors" % a.source)
    else:
        if not os.path.exists(a.source):
            fail("%s: no such file or folder" % a.source)
        nets = {a.net or "posenet": read_safetensors(a.source)}

    def state_dict(tensors):
        return OrderedDict((k, torch.from_numpy(np.array(v))) for k, v in tensors.items())

    if a.format == "lightning":
        sd = OrderedDict()
        for n, tensors in nets.items():
            prefix = "pose_net." if n == "posenet" else "disp_net."
            for k, v in state_dict(tensors).items():
                sd[prefix + k] = v
        obj = {"state_dict": sd}
    else:
        if len(nets) != 1:
            fail("%s holds %d networks: the %s format takes one (use --format lightning, or convert "
                 "each .safetensors file)" % (a.source, len(nets), a.format))
        sd = state_dict(next(iter(nets.values())))
        obj = sd if a.format == "state-dict" else {"state_dict": sd}
    tmp = a.out + ".tmp%d" % os.getpid()
    torch.save(obj, tmp)
    os.replace(tmp, a.out)
    print("%s: %s" % (a.out, ", ".join("%s (%d tensors)" % (n, len(t)) for n, t in nets.items())))


# ---------------------------------------------------------------------------------------------
# check-posenet: our PyTorch PoseNet and coprou's conventions (SPEC §2, §4, §6)


def torch_posenet(sd):
    """torchvision's resnet18 with a 6-channel stem under encoder.encoder.*, and the released pose
    decoder (decoder.net.0-3). Full width only (the released network)."""
    import torch
    import torch.nn as nn
    import torchvision

    class Encoder(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = torchvision.models.resnet18(weights=None)
            self.encoder.conv1 = nn.Conv2d(6, 64, 7, 2, 3, bias=False)

        def forward(self, x):
            e = self.encoder
            x = e.maxpool(e.relu(e.bn1(e.conv1(x))))
            return e.layer4(e.layer3(e.layer2(e.layer1(x))))

    class Decoder(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = nn.ModuleList([nn.Conv2d(512, 256, 1), nn.Conv2d(256, 256, 3, 1, 1),
                                      nn.Conv2d(256, 256, 3, 1, 1), nn.Conv2d(256, 6, 1)])

        def forward(self, f4):
            x = f4
            for i, conv in enumerate(self.net):
                x = conv(x)
                if i < 3:
                    x = torch.relu(x)
            return 0.01 * x.mean(3).mean(2).view(-1, 6)

    class PoseNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = Encoder()
            self.decoder = Decoder()

        def forward(self, x):
            return self.decoder(self.encoder(x))

    net = PoseNet()
    missing, unexpected = net.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not k.startswith("encoder.encoder.fc.")]  # the unused classifier
    if missing or unexpected:
        fail("the weights do not fit a full-width PoseNet (missing %s, unexpected %s)" % (missing[:5], unexpected[:5]))
    return net.eval()


def euler_pose_matrix(p):
    """[tx ty tz rx ry rz] → 4×4 [R | t], R = Rx(rx)·Ry(ry)·Rz(rz) (SPEC §2)."""
    tx, ty, tz, rx, ry, rz = (float(v) for v in p)
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Ry @ Rz
    T[:3, 3] = [tx, ty, tz]
    return T


def cmd_check_posenet(a):
    import torch
    from PIL import Image
    obj = torch_load(a.weights)
    sd = obj.get("state_dict", obj)
    net = torch_posenet(sd)
    folder = os.path.join(a.sequence, "image_2")
    frames = sorted(f for f in os.listdir(folder) if f.lower().endswith(".png"))
    if len(frames) < 2:
        fail("%s: needs at least two PNG frames" % folder)
    lut = ((np.arange(256, dtype=np.float32) / np.float32(255) - np.float32(0.45)) / np.float32(0.225)).astype(np.float32)

    def load(name):
        img = Image.open(os.path.join(folder, name)).convert("RGB")
        if a.width and (img.width != a.width or img.height != a.height):
            fail("%s: %dx%d, but the check runs at %dx%d without resizing" % (name, img.width, img.height, a.width, a.height))
        return lut[np.asarray(img)].transpose(2, 0, 1)

    G = [np.eye(4)]
    with torch.no_grad():
        prev = load(frames[0])
        for name in frames[1:]:
            cur = load(name)
            x = torch.from_numpy(np.concatenate([prev, cur])[None])
            p = net(x)[0].double().numpy()
            G.append(G[-1] @ np.linalg.inv(euler_pose_matrix(p)))
            prev = cur
    ours = np.loadtxt(a.poses, ndmin=2)
    if ours.shape != (len(G), 12):
        fail("%s: %s values, expected %d rows of 12" % (a.poses, ours.shape, len(G)))
    theirs = np.stack([g[:3].reshape(-1) for g in G])
    err = float(np.abs(ours - theirs).max())
    print(json.dumps({"frames": len(G), "max_abs_diff": err, "tolerance": a.tolerance}))
    if not err <= a.tolerance:
        fail("PyTorch and coprou trajectories differ by %.3g (tolerance %.3g)" % (err, a.tolerance))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("to-coprou")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True)
    p.add_argument("--net", choices=["posenet", "depthnet"])
    p.set_defaults(fn=cmd_to_coprou)
    p = sub.add_parser("to-torch")
    p.add_argument("source")
    p.add_argument("--out", required=True)
    p.add_argument("--format", choices=["pth-tar", "state-dict", "lightning"], default="pth-tar")
    p.add_argument("--net", choices=["posenet", "depthnet"])
    p.set_defaults(fn=cmd_to_torch)
    p = sub.add_parser("check-posenet")
    p.add_argument("weights")
    p.add_argument("--sequence", required=True)
    p.add_argument("--poses", required=True)
    p.add_argument("--width", type=int, default=0)
    p.add_argument("--height", type=int, default=0)
    p.add_argument("--tolerance", type=float, default=1e-5)
    p.set_defaults(fn=cmd_check_posenet)
    a = ap.parse_args(argv)
    a.fn(a)


if __name__ == "__main__":
    main()
