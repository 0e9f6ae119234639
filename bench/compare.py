#!/usr/bin/env python3
"""Times coprou and PyTorch doing the same work, interleaved over several rounds, and prints the
ratio PyTorch/coprou per round and its median (> 1: coprou is faster).

  bench/compare.py BUILD_DIR [--threads 2] [--rounds 4] [--only NAME[,NAME...]] [--json FILE]
                   [--baseline-conv im2col]

Each round runs every benchmark once with coprou-bench and once with the PyTorch script, one
after the other, so both see the same machine load; the load average is printed with each round.
Every run is its own process (warm-up inside it, then the median of its repeats).
--baseline-conv im2col also runs coprou-bench with `--conv im2col` in every round (the
convolutions as they were before Winograd) and prints coprou's speed-up over it.
"""
import argparse
import json
import shlex
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def full_width_step(preset):
    """The training step at B=4, 416x128 with full-width networks: the same options on both sides."""
    opts = ["--batch", "4", "--width", "416", "--height", "128", "--depth-width", "1", "--pose-width", "1",
            "--preset", preset, "--scales", "1", "--repeats", "3"]
    return ["train-step"] + opts, ["train_step_torch.py", "train-step"] + opts


# name -> (coprou-bench arguments, PyTorch command after the interpreter)
BENCHES = {
    "train-step-demo": (["train-step", "--batch", "4", "--width", "104", "--height", "32", "--depth-width", "0.25",
                         "--pose-width", "0.25", "--preset", "coprou-paper", "--scales", "3", "--repeats", "10"],
                        ["train_step_torch.py", "train-step", "--batch", "4", "--width", "104", "--height", "32",
                         "--depth-width", "0.25", "--pose-width", "0.25", "--preset", "coprou-paper", "--scales", "3",
                         "--repeats", "10"]),
    "train-step-416": full_width_step("coprou-official"),
    # The same step where the loss reaches every call: coprou-official's 5 % masked-mean rule fails
    # on this scene from random weights, so neither side runs the PoseNet's backward above
    # (skipped_backward_calls 4); coprou-paper's plain means give every call a gradient.
    "train-step-416-paper": full_width_step("coprou-paper"),
    "depthnet-train": (["depthnet-train", "--batch", "12", "--width", "192", "--height", "64", "--repeats", "5"],
                       ["train_step_torch.py", "depthnet-train", "--batch", "12", "--width", "192", "--height", "64",
                        "--repeats", "5"]),
    "posenet-infer-832": (["posenet-infer", "--width", "832", "--height", "256", "--repeats", "10"],
                          ["posenet_torch.py", "posenet-infer", "--width", "832", "--height", "256", "--repeats", "10"]),
    "posenet-train-416": (["posenet-train", "--batch", "4", "--width", "416", "--height", "128", "--repeats", "5"],
                          ["posenet_torch.py", "posenet-train", "--batch", "4", "--width", "416", "--height", "128",
                           "--repeats", "5"]),
    # The paper's DepthNet (bench/vit_torch.py): the frozen ViT-S/14 at the trainer's backbone sizes
    # (826x266 = 416x128 images by the released resize, 364x112 = net size 112), one image; the DPT
    # head's training step on the features of a batch of 4, output 416x128 (the training images).
    "vit-forward-826": (["vit-forward", "--batch", "1", "--width", "826", "--height", "266", "--repeats", "5"],
                        ["vit_torch.py", "vit-forward", "--batch", "1", "--width", "826", "--height", "266",
                         "--repeats", "5"]),
    "vit-forward-364": (["vit-forward", "--batch", "1", "--width", "364", "--height", "112", "--repeats", "5"],
                        ["vit_torch.py", "vit-forward", "--batch", "1", "--width", "364", "--height", "112",
                         "--repeats", "5"]),
    "dpt-train-826": (["dpt-train", "--batch", "4", "--width", "826", "--height", "266", "--out-width", "416",
                       "--out-height", "128", "--repeats", "5"],
                      ["vit_torch.py", "dpt-train", "--batch", "4", "--width", "826", "--height", "266",
                       "--out-width", "416", "--out-height", "128", "--repeats", "5"]),
    "dpt-train-364": (["dpt-train", "--batch", "4", "--width", "364", "--height", "112", "--out-width", "416",
                       "--out-height", "128", "--repeats", "5"],
                      ["vit_torch.py", "dpt-train", "--batch", "4", "--width", "364", "--height", "112",
                       "--out-width", "416", "--out-height", "128", "--repeats", "5"]),
    # single 3x3 stride-1 convolutions, forward + backward, at the shapes of a 416x128 training step
    # (B = 4): the encoder's stages and the DepthNet decoder's reflection-padded layers
    **{"conv-%d-%d-%dx%d%s" % (ci, co, w, h, "r" if r else ""): (
        ["conv", "--batch", "4", "--in", str(ci), "--out", str(co), "--width", str(w), "--height", str(h),
         "--reflect", str(r), "--repeats", "5"],
        ["conv_torch.py", "--batch", "4", "--in", str(ci), "--out", str(co), "--width", str(w), "--height", str(h),
         "--reflect", str(r), "--repeats", "5"])
       for ci, co, w, h, r in [(64, 64, 104, 32, 0), (128, 128, 52, 16, 0), (256, 256, 26, 8, 0),
                               (512, 512, 13, 4, 0), (16, 16, 416, 128, 1), (96, 32, 208, 64, 1)]},
    "loss-832": (["loss", "--batch", "4", "--width", "832", "--height", "256", "--preset", "coprou-official",
                  "--repeats", "5"],
                 ["objective_torch.py", "--batch", "4", "--width", "832", "--height", "256", "--preset",
                  "coprou-official", "--repeats", "5"]),
}


def torch_python():
    for py in [os.environ.get("PYTHON", "python3"), "/usr/bin/python3"]:
        if subprocess.run([py, "-c", "import torch, torchvision"], capture_output=True).returncode == 0:
            return py
    return None


def run_json(cmd):
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit("compare.py: %s failed:\n%s" % (" ".join(cmd), out.stderr.strip()))
    lines = [l for l in out.stdout.splitlines() if l.strip().startswith("{")]
    return json.loads(lines[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("build")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--only", default="", help="comma-separated benchmark names: " + ", ".join(BENCHES))
    ap.add_argument("--json", default="", help="also write every measurement to this file")
    ap.add_argument("--baseline-conv", default="", help="also time coprou-bench --conv THIS (e.g. im2col)")
    ap.add_argument("--baseline", default="", help="also time coprou-bench with these extra arguments "
                    "(e.g. '--fused 0': the objective op by op; loss and train-step benchmarks)")
    a = ap.parse_args()
    names = [n for n in a.only.split(",") if n] or list(BENCHES)
    for n in names:
        if n not in BENCHES:
            sys.exit("compare.py: unknown benchmark '%s' (known: %s)" % (n, ", ".join(BENCHES)))
    bench = os.path.join(a.build, "bin", "coprou-bench")
    if not os.access(bench, os.X_OK):
        sys.exit("compare.py: %s not found (configure with -DCOPROU_BUILD_BENCHMARKS=ON)" % bench)
    py = torch_python()
    if py is None:
        sys.exit("compare.py: no python3 with torch and torchvision (Debian: python3-torch python3-torchvision)")
    threads = ["--threads", str(a.threads)]
    baseline = shlex.split(a.baseline) + (["--conv", a.baseline_conv] if a.baseline_conv else [])
    records, ratios, speedups = [], {n: [] for n in names}, {n: [] for n in names}
    for r in range(a.rounds):
        for n in names:
            ours_args, torch_args = BENCHES[n]
            load = os.getloadavg()[0]
            ours = run_json([bench] + ours_args + threads)
            theirs = run_json([py, os.path.join(HERE, torch_args[0])] + torch_args[1:] + threads)
            ratio = theirs["median_ms"] / ours["median_ms"]
            ratios[n].append(ratio)
            extra = ""
            record = {"round": r + 1, "bench": n, "load": load, "coprou": ours, "pytorch": theirs}
            if baseline:
                base = run_json([bench] + ours_args + threads + baseline)
                speedups[n].append(base["median_ms"] / ours["median_ms"])
                extra = "  coprou %s %9.1f ms (%.2fx)" % (" ".join(baseline), base["median_ms"], speedups[n][-1])
                record["coprou_baseline"] = base
            print("round %d  %-20s coprou %9.1f ms  pytorch %9.1f ms  pytorch/coprou %5.2f  load %.2f%s"
                  % (r + 1, n, ours["median_ms"], theirs["median_ms"], ratio, load, extra), flush=True)
            records.append(record)
    print("median over %d rounds, %d threads:" % (a.rounds, a.threads))
    for n in names:
        print("  %-20s pytorch/coprou %5.2f  (rounds: %s)" % (n, statistics.median(ratios[n]),
                                                            " ".join("%.2f" % x for x in ratios[n])))
        if baseline:
            print("  %-20s speed-up over %s %5.2f  (rounds: %s)" % (
                n, " ".join(baseline), statistics.median(speedups[n]), " ".join("%.2f" % x for x in speedups[n])))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(records, f, indent=1)


if __name__ == "__main__":
    main()
