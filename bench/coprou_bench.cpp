// coprou-bench — timings of the PoseNet (SPEC §9): each subcommand prints one JSON object with
// `median_ms` (and min/max, the sizes and the thread count) on stdout.
//   coprou-bench posenet-infer [--width 832 --height 256] [--repeats 10] [--threads 2]
//   coprou-bench posenet-train [--batch 4 --width 416 --height 128] [--repeats 5] [--threads 2]
// posenet-infer: one evaluation-mode forward of a [1,6,H,W] pair.
// posenet-train: one training step — zero the gradients, a training-mode forward of [B,6,H,W],
// the loss ½|pose|², the backward pass through every parameter, one AdamW update.
//   coprou-bench loss [--batch 4 --width 416 --height 128] [--preset coprou-official] [--scales 1]
//                     [--one-pass 1|0] [--repeats 5] [--threads 2]
// loss: one forward and one backward of the whole objective (two references, both directions,
// smoothness; float), gradients to every depth, uncertainty and pose: Objective::forward_backward
// as the trainer calls it, or with `--one-pass 0` forward, then backward. With `--inputs DIR` the
// inputs are the .npy files of DIR (the names of a parity `inputs/` folder, as `coprou loss` reads
// them), cast to float, so bench/objective_torch.py can time the same inputs. With `--phases 1`
// the JSON object also has "phases": each phase's median ms (Objective::set_phase_times) and,
// for the fused coprou-official objective, its bytes and flops (phase_table below).
//   coprou-bench machine [--mib 256] [--n 2048] [--repeats 9] [--threads 2]
// machine: the memory bandwidth (a triad and a read over arrays of that size) and Eigen's float
// GEMM rate, what the roofline table of bench/README.md compares with.
//   coprou-bench train-step [--batch 4 --width 104 --height 32] [--depth-width 0.25 --pose-width 0.25]
//                           [--preset coprou-paper] [--scales 3] [--repeats 5] [--threads 2]
// train-step: the trainer's whole step (train::TrainStep::run: DepthNet on the target and both
// references, PoseNet on the 4 pairs, the objective, backward) and one AdamW update. With
// `--phases 1` the JSON object also has "phases_ms": the medians of its four parts, timed one by
// one (forward: the networks and the objective; objective_backward; networks_backward; optimizer).
// With `--layers 1` it has "conv_layers": each Conv2d shape's forward and backward ms per step.
//   coprou-bench depthnet-train [--batch 12 --width 192 --height 64] [--depth-width 1] [--repeats 5]
// depthnet-train: zero the gradients, a training-mode DepthNet forward of [B,3,H,W], the loss
// ½|out₀|² over the finest output's two channels, backward, one AdamW update.
// bench/train_step_torch.py does both in PyTorch.
//   coprou-bench vit-forward [--batch 1 --width 826 --height 266] [--repeats 5] [--threads 2]
// vit-forward: one forward of the frozen ViT-S/14 backbone (nn::Vit, the configuration of
// nn::VitDepthNet) on [B,3,H,W] (H, W multiples of 14) to its four feature maps.
//   coprou-bench dpt-train [--batch 4 --width 826 --height 266] [--out-width 416 --out-height 128]
//                          [--repeats 5] [--threads 2]
// dpt-train: zero the gradients, the DPT head forward from four random feature maps
// [B,384,H/14,W/14] to [B,2,Ho,Wo] and its backward from a random output gradient (parameter
// gradients only: the backbone is frozen, so no feature gradients). The trainer runs 416×128
// training images through the backbone at 826×266 (or 364×112), hence the default output size.
// bench/vit_torch.py does both in PyTorch.
//   coprou-bench conv [--batch 4 --in 64 --out 64 --width 104 --height 32] [--reflect 0] [--repeats 5]
// conv: one 3×3 stride-1 pad-1 convolution, forward and backward (dx, dW, db).
// Every subcommand takes `--conv auto|im2col|winograd|winograd4|direct`: how the 3×3 stride-1
// convolutions run (nn::default_conv_algorithm; auto = nn::Conv2d's rule). The JSON object names
// it as "conv".
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include <nlohmann/json.hpp>

#include "bench_args.hpp"
#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/io/npy.hpp"
#include "coprou/loss/objective.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/depthnet_vit.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/train/step.hpp"

namespace {

using namespace coprou;

std::map<std::string, std::string> parse(int argc, char** argv, const std::vector<std::string>& keys) {
  return bench::parse_options(argc, argv, 2, keys, std::string("coprou-bench ") + argv[1]);
}
long get(const std::map<std::string, std::string>& m, const std::string& k, long fallback) {
  const double v = bench::number(m, k, double(fallback));
  if (v != std::floor(v)) fail("--", k, " expects a positive integer");
  return static_cast<long>(v);
}
double get_real(const std::map<std::string, std::string>& m, const std::string& k, double fallback) {
  return bench::number(m, k, fallback);
}
// A 0-or-1 switch: --fused 1 (default: the fused pairwise kernel) or 0 (the objective op by op);
// --concurrent 1 (default: DepthNet and PoseNet on a thread each) or 0 (one after the other, each
// with every thread)
bool get_switch(const std::map<std::string, std::string>& m, const std::string& key) {
  if (!m.count(key)) return true;
  const std::string& v = m.at(key);
  if (v != "0" && v != "1") fail("--", key, " expects 0 or 1, got '", v, "'");
  return v == "1";
}

// Smooth images in the normalised range, shifted per frame: realistic masks and sample positions.
// `scale` stretches the pattern (and the shift) by that factor: the loss bench passes W / 832, so
// that every size sees the same scene (the warp's motion in pixels grows with W, as K does) and
// keeps about the same share of pixels in the auto-mask; at 832 wide the images are unchanged.
void smooth_image(Tensor4<float>& t, Index B, Index H, Index W, double shift, Rng& rng, double scale = 1.0) {
  t.resize(B, 3, H, W);
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < 3; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x)
          t(b, c, y, x) = float(std::sin(0.11 * (x / scale + shift) + c) * std::cos(0.07 * (y / scale)) +
                                0.1 * rng.uniform(-1, 1));
}

template <typename Fn>
std::vector<double> time_runs(int warmup, int repeats, Fn&& fn) {
  for (int i = 0; i < warmup; ++i) fn();
  std::vector<double> ms;
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return ms;
}

double median_of(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n == 0 ? 0.0 : n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void report(const std::string& name, long batch, long width, long height, int threads, std::vector<double> ms,
            const nlohmann::ordered_json& extra = nlohmann::ordered_json::object()) {
  std::sort(ms.begin(), ms.end());
  const size_t n = ms.size();
  const double median = median_of(ms);
  nlohmann::ordered_json j;
  j["bench"] = name;
  j["impl"] = "coprou";
  j["batch"] = batch;
  j["width"] = width;
  j["height"] = height;
  j["threads"] = threads;
  j["repeats"] = n;
  j["median_ms"] = std::round(median * 1000) / 1000;
  j["min_ms"] = std::round(ms.front() * 1000) / 1000;
  j["max_ms"] = std::round(ms.back() * 1000) / 1000;
  for (const auto& e : extra.items()) j[e.key()] = e.value();
  const nn::ConvAlgorithm conv = nn::default_conv_algorithm();
  j["conv"] = conv == nn::ConvAlgorithm::im2col      ? "im2col"
              : conv == nn::ConvAlgorithm::winograd  ? "winograd"
              : conv == nn::ConvAlgorithm::winograd4 ? "winograd4"
              : conv == nn::ConvAlgorithm::direct    ? "direct"
                                                     : "auto";
#ifdef EIGEN_USE_BLAS
  j["blas"] = true;
#else
  j["blas"] = false;
#endif
  std::cout << j.dump() << std::endl;
}

int set_threads(long t) {
#ifdef _OPENMP
  omp_set_num_threads(static_cast<int>(t));
  return static_cast<int>(t);
#else
  (void)t;
  return 1;
#endif
}

int posenet_infer(int argc, char** argv) {
  const auto a = parse(argc, argv, {"width", "height", "repeats", "threads"});
  const long W = get(a, "width", 832), H = get(a, "height", 256);
  const int threads = set_threads(get(a, "threads", 2));
  nn::PoseNet<float> net;
  bench::init_weights(net, 1);
  net.set_training(false);
  Tensor4<float> x(1, 6, H, W);
  Rng rng(2);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-2, 2));
  nn::PoseNetCache<float> cache;
  const auto ms = time_runs(2, static_cast<int>(get(a, "repeats", 10)), [&] { net.forward(x, cache); });
  report("posenet-infer", 1, W, H, threads, ms);
  return 0;
}

int posenet_train(int argc, char** argv) {
  const auto a = parse(argc, argv, {"batch", "width", "height", "repeats", "threads"});
  const long B = get(a, "batch", 4), W = get(a, "width", 416), H = get(a, "height", 128);
  const int threads = set_threads(get(a, "threads", 2));
  nn::PoseNet<float> net;
  bench::init_weights(net, 1);
  net.set_training(true);
  Tensor4<float> x(B, 6, H, W);
  Rng rng(3);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-2, 2));
  nn::PoseNetCache<float> cache;
  nn::AdamW<float> opt = bench::adamw();
  Tensor2<float> d_pose;
  const auto ms = time_runs(1, static_cast<int>(get(a, "repeats", 5)), [&] {
    nn::zero_grad<float>(net);
    const Tensor2<float>& pose = net.forward(x, cache);
    d_pose = pose;  // d(½|pose|²)/d pose
    net.backward(x, d_pose, nullptr, cache);
    opt.step(net);
  });
  report("posenet-train", B, W, H, threads, ms);
  return 0;
}

// The objective's phases (ObjectivePhaseTimes) for `loss --phases 1`: each phase's median ms and,
// for the fused coprou-official objective at one scale (2 references, both directions: 4 pairwise
// terms, 3 smoothness frames), the bytes it must move at least and the arithmetic it does, per
// pixel of the batch (B·H·W), so that the JSON gives GB/s and GFLOP/s for the roofline table of
// bench/README.md.
//   bytes: every map the phase's interface reads or writes, once (4 B per float; a gradient it
//     adds into counts as a read and a write); the scratch inside a phase is not counted.
//   flops: additions, multiplications, divisions, square roots, logarithms and exponentials of the
//     source's per-pixel loops, each counted as 1 (compares and selects not counted); counted by
//     hand from loss/fused.hpp, loss/ssim.hpp and loss/smoothness.hpp, to about ±25 %.
// The last entry, `objective`, is the whole timed run; its bytes are the function's floor: the
// three images, depths and Σ read once and the six gradient maps written once.
nlohmann::ordered_json phase_table(const LossConfig& cfg, const std::vector<ObjectivePhaseTimes>& runs,
                                   double pixels, double total_ms) {
  struct Phase {
    const char* name;
    double ObjectivePhaseTimes::*field;
    double bytes_per_px, flops_per_px;
  };
  // per term: forward reads 10 maps (both images, both depths, both Σ) and writes 10 (ix, iy,
  // valid, Z, the warped image, depth and Σ, the mask); ~343 flops (warp and 5 bilinear samples
  // 117, SSIM windows and index of 3 channels 165, residuals, mask, geometry, σ_eff 36, NLL and
  // sums 25). Backward reads 19 maps and writes its 4 own gradients; ~716 flops (the row state
  // again 201, its adjoint with the SSIM moments 190, the windows' adjoints 51, 5 position
  // gradients 84, 2 scatters 16, the warp backward 170). Forward and backward in one pass
  // (Objective::forward_backward) read the 10 maps, write the 10 and the 4 gradients and read back
  // the 2 the scatters add into; forward's flops and backward's without the row state: ~858.
  // Smoothness per frame: forward 7 maps,
  // ~24 flops; backward reads 4 maps and adds into one, ~15 flops. The sum: 4 terms × 4 maps,
  // each read and added into the caller's.
  const Phase table[] = {
      {"terms_forward", &ObjectivePhaseTimes::terms_forward, 4 * 20 * 4.0, 4 * 343.0},
      {"smoothness_forward", &ObjectivePhaseTimes::smoothness_forward, 3 * 7 * 4.0, 3 * 24.0},
      {"terms_backward", &ObjectivePhaseTimes::terms_backward, 4 * 23 * 4.0, 4 * 716.0},
      {"terms_forward_backward", &ObjectivePhaseTimes::terms_forward_backward, 4 * 26 * 4.0, 4 * 858.0},
      {"gradient_sum", &ObjectivePhaseTimes::gradient_sum, 4 * 4 * 12.0, 16.0},
      {"smoothness_backward", &ObjectivePhaseTimes::smoothness_backward, 3 * 6 * 4.0, 3 * 15.0},
  };
  const bool modelled = cfg.preset == "coprou-official" && cfg.fused && cfg.scales == 1;
  nlohmann::ordered_json out = nlohmann::ordered_json::object();
  auto entry = [&](double ms, double bytes, double flops) {
    nlohmann::ordered_json e{{"median_ms", std::round(ms * 1000) / 1000}};
    if (modelled) {
      e["mbytes"] = std::round(bytes / 1e4) / 100;
      e["gbytes_per_s"] = std::round(bytes / (ms * 1e6) * 100) / 100;
      e["gflop"] = std::round(flops / 1e7) / 100;
      e["gflops_per_s"] = std::round(flops / (ms * 1e6) * 100) / 100;
    }
    return e;
  };
  double flops = 0;
  for (const Phase& p : table) {
    std::vector<double> v;
    for (const ObjectivePhaseTimes& r : runs) v.push_back(r.*(p.field));
    if (*std::max_element(v.begin(), v.end()) == 0.0) continue;  // not a phase of this way (one pass or two)
    out[p.name] = entry(median_of(v), p.bytes_per_px * pixels, p.flops_per_px * pixels);
    flops += p.flops_per_px * pixels;
  }
  out["objective"] = entry(total_ms, (9 + 6 + 6) * 4.0 * pixels, flops);
  if (!modelled) out["model"] = "none: bytes and flops are modelled for the fused coprou-official objective at 1 scale";
  return out;
}

// machine: what the roofline table compares with — a STREAM-style triad a = b + s·c over float
// arrays far larger than the caches (GB/s counting 12 bytes an element, the STREAM convention:
// no write-allocate traffic), a read-only sum, and Eigen's float GEMM C = A·B (n×n, GFLOP/s =
// 2n³/t), each the median of the repeats, with the given threads.
int machine(int argc, char** argv) {
  const auto a = parse(argc, argv, {"mib", "n", "repeats", "threads"});
  const int threads = set_threads(get(a, "threads", 2));
  const long mib = get(a, "mib", 256), n = get(a, "n", 2048);
  const int repeats = static_cast<int>(get(a, "repeats", 9));
  if (mib < 1 || n < 16 || repeats < 1) fail("machine: --mib ≥ 1, --n ≥ 16, --repeats ≥ 1");
  const int64_t N = mib * (int64_t(1) << 20) / 4;
  std::vector<float> x(static_cast<size_t>(N)), y(static_cast<size_t>(N)), z(static_cast<size_t>(N));
  float* A = x.data();
  const float *Bp = y.data(), *Cp = z.data();
  parallel_range(N, [&](int64_t lo, int64_t hi) {  // first touch by the threads that use them
    for (int64_t i = lo; i < hi; ++i) x[size_t(i)] = 0, y[size_t(i)] = 1, z[size_t(i)] = 2;
  });
  const auto triad = time_runs(1, repeats, [&] {
    parallel_range(N, [&](int64_t lo, int64_t hi) {
      for (int64_t i = lo; i < hi; ++i) A[i] = Bp[i] + 0.5f * Cp[i];
    });
  });
  double sink = 0;
  const auto read = time_runs(1, repeats, [&] {
    std::vector<double> part(64, 0.0);
    parallel_for(64, [&](int64_t t) {
      const int64_t lo = N * t / 64, hi = N * (t + 1) / 64;
      float acc[16] = {};
      int64_t i = lo;
      for (; i + 16 <= hi; i += 16)
        for (int j = 0; j < 16; ++j) acc[j] += Bp[i + j];
      for (; i < hi; ++i) acc[0] += Bp[i];
      double s = 0;
      for (float v : acc) s += v;
      part[size_t(t)] = s;
    });
    for (double v : part) sink += v;
  });
  Eigen::MatrixXf ga = Eigen::MatrixXf::Random(n, n), gb = Eigen::MatrixXf::Random(n, n), gc(n, n);
  const auto gemm = time_runs(1, repeats, [&] { gc.noalias() = ga * gb; });
  const double t_triad = median_of(triad), t_read = median_of(read), t_gemm = median_of(gemm);
  nlohmann::ordered_json j;
  j["bench"] = "machine";
  j["threads"] = threads;
  j["array_mib"] = mib;
  j["triad_gbytes_per_s"] = std::round(12.0 * double(N) / (t_triad * 1e6) * 10) / 10;
  j["read_gbytes_per_s"] = std::round(4.0 * double(N) / (t_read * 1e6) * 10) / 10;
  j["gemm_n"] = n;
  j["gemm_gflops_per_s"] = std::round(2.0 * double(n) * double(n) * double(n) / (t_gemm * 1e6) * 10) / 10;
  j["check"] = std::isfinite(sink + double(A[N - 1]) + double(gc(0, 0)));
  std::cout << j.dump() << std::endl;
  return 0;
}

int loss(int argc, char** argv) {
  const auto a =
      parse(argc, argv, {"batch", "width", "height", "preset", "scales", "repeats", "threads", "inputs", "fused",
                             "phases", "one-pass"});
  long B = get(a, "batch", 4), W = get(a, "width", 416), H = get(a, "height", 128);
  const int threads = set_threads(get(a, "threads", 2));
  LossConfig cfg = LossConfig::preset_config(a.count("preset") ? a.at("preset") : "coprou-official");
  cfg.scales = static_cast<int>(get(a, "scales", 1));
  cfg.fused = get_switch(a, "fused");
  Tensor4<float> tgt, depth, sigma, d_depth, d_sigma;
  std::vector<Tensor4<float>> ref(2), ref_depth(2), ref_sigma(2), d_ref_depth(2), d_ref_sigma(2);
  std::vector<Tensor2<float>> pose(2), pose_inv(2), d_pose(2), d_pose_inv(2);
  Tensor3<float> K;
  if (a.count("inputs")) {
    const std::string dir = a.at("inputs") + "/";
    auto load4 = [&](Tensor4<float>& t, const std::string& name) { t = read_npy_tensor<float, 4>(dir + name); };
    auto load2 = [&](Tensor2<float>& t, const std::string& name) { t = read_npy_tensor<float, 2>(dir + name); };
    load4(tgt, "tgt_img.npy");
    load4(depth, "tgt_depth.npy");
    load4(sigma, "tgt_sigma.npy");
    K = read_npy_tensor<float, 3>(dir + "intrinsics.npy");
    for (int k = 0; k < 2; ++k) {
      const std::string s = std::to_string(k);
      load4(ref[k], "ref_img_" + s + ".npy");
      load4(ref_depth[k], "ref_depth_" + s + ".npy");
      load4(ref_sigma[k], "ref_sigma_" + s + ".npy");
      load2(pose[k], "pose_" + s + ".npy");
      load2(pose_inv[k], "pose_inv_" + s + ".npy");
    }
    B = tgt.dimension(0), H = tgt.dimension(2), W = tgt.dimension(3);
  } else {
    // Smooth images, slanted depths, a forward motion: realistic masks and sample positions.
    Rng rng(4);
    auto map = [&](Tensor4<float>& t, double lo, double hi) {
      t.resize(B, 1, H, W);
      for (Index b = 0; b < B; ++b)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) t(b, 0, y, x) = float(lo + (hi - lo) * (double(y) / H) + 0.05 * rng.uniform());
    };
    const double scale = double(W) / 832.0;  // the same scene at every size
    smooth_image(tgt, B, H, W, 0, rng, scale);
    map(depth, 30, 3);
    map(sigma, 0.2, 0.6);
    bench::intrinsics(K, B, H, W);
    for (int k = 0; k < 2; ++k) {
      smooth_image(ref[k], B, H, W, k == 0 ? -2.0 : 2.0, rng, scale);
      map(ref_depth[k], 30, 3);
      map(ref_sigma[k], 0.2, 0.6);
      for (Tensor2<float>* p : {&pose[k], &pose_inv[k]}) {
        p->resize(B, 6);
        p->setZero();
        for (Index b = 0; b < B; ++b) (*p)(b, 2) = float((k == 0) == (p == &pose[k]) ? 0.8 : -0.8);
      }
    }
  }
  ObjectiveInputs<float> in;
  ObjectiveGrads<float> g;
  in.tgt_img = &tgt;
  in.tgt_depth = &depth;
  in.tgt_sigma = &sigma;
  in.intrinsics = &K;
  g.tgt_depth = &d_depth;
  g.tgt_sigma = &d_sigma;
  for (int k = 0; k < 2; ++k) {
    in.ref_imgs.push_back(&ref[k]);
    in.ref_depths.push_back(&ref_depth[k]);
    in.ref_sigmas.push_back(&ref_sigma[k]);
    in.poses.push_back(&pose[k]);
    in.poses_inv.push_back(&pose_inv[k]);
    g.ref_depths.push_back(&d_ref_depth[k]);
    g.ref_sigmas.push_back(&d_ref_sigma[k]);
    g.poses.push_back(&d_pose[k]);
    g.poses_inv.push_back(&d_pose_inv[k]);
  }
  Objective<float> objective(cfg);
  const bool phases = a.count("phases") && get_switch(a, "phases");
  const bool one_pass = !a.count("one-pass") || get_switch(a, "one-pass");
  ObjectivePhaseTimes times;
  const int repeats = static_cast<int>(get(a, "repeats", 5));
  std::vector<ObjectivePhaseTimes> per_run;
  per_run.reserve(static_cast<size_t>(repeats) + 1);  // no growth inside the timed runs
  if (phases) objective.set_phase_times(&times);
  const auto ms = time_runs(1, repeats, [&] {
    times = ObjectivePhaseTimes{};
    resize_zero(d_depth, dims_of(depth));
    resize_zero(d_sigma, dims_of(sigma));
    for (int k = 0; k < 2; ++k) {
      resize_zero(d_ref_depth[k], dims_of(ref_depth[k]));
      resize_zero(d_ref_sigma[k], dims_of(ref_sigma[k]));
      resize_zero(d_pose[k], dims_of(pose[k]));
      resize_zero(d_pose_inv[k], dims_of(pose_inv[k]));
    }
    if (one_pass) {
      objective.forward_backward(in, g);
    } else {
      objective.forward(in);
      objective.backward(g);
    }
    per_run.push_back(times);
  });
  // FNV-1a over the bytes of every gradient of the last run: a change meant to keep the
  // arithmetic (a reordered loop, a fused pass) must keep this; hex, so that JSON keeps all bits
  uint64_t h = 0xCBF29CE484222325ull;
  auto hash = [&h](const float* p, Index n) {
    const unsigned char* c = reinterpret_cast<const unsigned char*>(p);
    for (Index i = 0; i < n * Index(sizeof(float)); ++i) h = (h ^ c[i]) * 0x100000001B3ull;
  };
  hash(d_depth.data(), d_depth.size());
  hash(d_sigma.data(), d_sigma.size());
  for (int k = 0; k < 2; ++k)
    for (const Tensor4<float>* t : {&d_ref_depth[k], &d_ref_sigma[k]}) hash(t->data(), t->size());
  for (int k = 0; k < 2; ++k)
    for (const Tensor2<float>* t : {&d_pose[k], &d_pose_inv[k]}) hash(t->data(), t->size());
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(h));
  nlohmann::ordered_json extra{{"fused", cfg.fused}, {"one_pass", one_pass}, {"grad_fnv1a", hex}};
  if (phases) {
    per_run.erase(per_run.begin());  // the warm-up run
    extra["phases"] = phase_table(cfg, per_run, static_cast<double>(B * H * W), median_of(ms));
  }
  report("loss-" + cfg.preset + (cfg.scales > 1 ? "-s" + std::to_string(cfg.scales) : ""), B, W, H, threads, ms,
         extra);
  return 0;
}

// `--layers 1`: every Conv2d call timed by shape and path (nn::ConvTimes), the warm-up run left
// out; report() adds "conv_layers" (per timed run, the slowest first) and "conv_ms" (their sum:
// thread time, so with two network threads up to twice the wall time).
class LayerTimes {
 public:
  explicit LayerTimes(const std::map<std::string, std::string>& a) : on_(a.count("layers") && get_switch(a, "layers")) {
    if (on_) nn::conv_times() = &times_;
  }
  ~LayerTimes() {
    if (on_) nn::conv_times() = nullptr;
  }
  /// At the start of each run: the first timed run (after the warm-up) starts from zero.
  void next_run() {
    if (on_ && run_++ == 1) times_.clear();
  }
  void report(nlohmann::ordered_json& extra, int repeats) const {
    if (!on_) return;
    std::vector<std::pair<const nn::ConvTimes::Key*, const nn::ConvTimes::Row*>> rows;
    for (const auto& r : times_.rows) rows.emplace_back(&r.first, &r.second);
    auto total = [](const nn::ConvTimes::Row* r) { return r->forward_ms + r->backward_ms; };
    std::sort(rows.begin(), rows.end(),
              [&](const auto& x, const auto& y) { return total(x.second) > total(y.second); });
    nlohmann::ordered_json list = nlohmann::ordered_json::array();
    double sum = 0;
    for (const auto& [k, r] : rows) {
      const double n = repeats;
      list.push_back({{"path", k->path}, {"in", k->in}, {"out", k->out}, {"kernel", k->kernel}, {"stride", k->stride},
                      {"batch", k->batch}, {"height", k->height}, {"width", k->width},
                      {"forward_ms", std::round(r->forward_ms / n * 100) / 100},
                      {"backward_ms", std::round(r->backward_ms / n * 100) / 100},
                      {"forward_calls", r->forward_calls / n}, {"backward_calls", r->backward_calls / n}});
      sum += total(r) / n;
    }
    extra["conv_ms"] = std::round(sum * 10) / 10;
    extra["conv_layers"] = list;
  }

 private:
  bool on_;
  int run_ = 0;
  nn::ConvTimes times_;
};

int train_step(int argc, char** argv) {
  const auto a = parse(argc, argv, {"batch", "width", "height", "depth-width", "pose-width", "preset", "scales",
                                    "repeats", "threads", "fused", "concurrent", "phases", "layers", "skip-zero",
                                    "split-min-pixels"});
  const long B = get(a, "batch", 4), W = get(a, "width", 104), H = get(a, "height", 32);
  const double dw = get_real(a, "depth-width", 0.25), pw = get_real(a, "pose-width", 0.25);
  const int threads = set_threads(get(a, "threads", 2));
  LossConfig cfg = LossConfig::preset_config(a.count("preset") ? a.at("preset") : "coprou-paper");
  cfg.scales = static_cast<int>(get(a, "scales", 3));
  cfg.fused = get_switch(a, "fused");
  train::VoModel<float> model(dw, pw);
  bench::init_weights(model, 5);
  Rng rng(5);  // the images of bench/train_step_torch.py (its port of coprou::Rng)
  Tensor4<float> tgt;
  std::vector<Tensor4<float>> refs(2);
  smooth_image(tgt, B, H, W, 0, rng);
  smooth_image(refs[0], B, H, W, -2, rng);
  smooth_image(refs[1], B, H, W, 2, rng);
  Tensor3<float> K;
  bench::intrinsics(K, B, H, W);
  train::StepInputs<float> in;
  in.tgt = &tgt;
  in.refs = {&refs[0], &refs[1]};
  in.intrinsics = &K;
  train::TrainStep<float> step(cfg);
  step.concurrent_networks = get_switch(a, "concurrent");
  step.skip_zero_gradient_calls = get_switch(a, "skip-zero");
  if (a.count("split-min-pixels")) step.split_min_pixels = get(a, "split-min-pixels", 0);
  nn::AdamW<float> opt = bench::adamw();
  const bool phases = a.count("phases") && get_switch(a, "phases");
  // --phases 1: the step's four parts timed one by one (TrainStep::run is the first three)
  const int repeats = static_cast<int>(get(a, "repeats", 5));
  std::array<std::vector<double>, 4> part_ms;
  for (auto& v : part_ms) v.reserve(static_cast<size_t>(repeats) + 1);
  LayerTimes layers(a);
  const auto ms = time_runs(1, repeats, [&] {
    layers.next_run();
    if (!phases) {
      step.run(model, in);
      opt.step(model);
      return;
    }
    auto t = std::chrono::steady_clock::now();
    auto lap = [&](size_t part) {
      const auto now = std::chrono::steady_clock::now();
      part_ms[part].push_back(std::chrono::duration<double, std::milli>(now - t).count());
      t = now;
    };
    step.forward(model, in);
    lap(0);
    step.objective_backward();
    lap(1);
    step.networks_backward(model);
    lap(2);
    opt.step(model);
    lap(3);
  });
  nlohmann::ordered_json extra;
  extra["depth_width"] = dw;
  extra["pose_width"] = pw;
  extra["preset"] = cfg.preset;
  extra["scales"] = cfg.scales;
  extra["fused"] = cfg.fused;
  extra["concurrent"] = step.concurrent_networks;
  extra["split_min_pixels"] = step.split_min_pixels;
  extra["skipped_backward_calls"] = step.skipped_calls();  // of the last run: calls no gradient reached
  extra["late_backward_calls"] = step.late_calls();  // of the last run: calls after the two threads
  if (phases) {
    const char* names[4] = {"forward", "objective_backward", "networks_backward", "optimizer"};
    nlohmann::ordered_json p;
    for (size_t i = 0; i < 4; ++i) {
      part_ms[i].erase(part_ms[i].begin());  // the warm-up run
      p[names[i]] = median_of(part_ms[i]);
    }
    extra["phases_ms"] = p;
  }
  layers.report(extra, repeats);
  report("train-step", B, W, H, threads, ms, extra);
  return 0;
}

int depthnet_train(int argc, char** argv) {
  const auto a = parse(argc, argv, {"batch", "width", "height", "depth-width", "repeats", "threads"});
  const long B = get(a, "batch", 12), W = get(a, "width", 192), H = get(a, "height", 64);
  const double dw = get_real(a, "depth-width", 1.0);
  const int threads = set_threads(get(a, "threads", 2));
  nn::DepthNet<float> net(dw);
  bench::init_weights(net, 7);
  net.set_training(true);
  Rng rng(5);  // as bench/train_step_torch.py
  Tensor4<float> x;
  smooth_image(x, B, H, W, 0, rng);
  nn::DepthNetCache<float> cache;
  nn::AdamW<float> opt = bench::adamw();
  Tensor4<float> d_out;
  const auto ms = time_runs(1, static_cast<int>(get(a, "repeats", 5)), [&] {
    nn::zero_grad<float>(net);
    net.forward(x, cache);
    d_out = cache.output(0);  // d(½|out₀|²)/d out₀
    net.backward(x, {&d_out, nullptr, nullptr, nullptr}, nullptr, cache);
    opt.step(net);
  });
  nlohmann::ordered_json extra;
  extra["depth_width"] = dw;
  report("depthnet-train", B, W, H, threads, ms, extra);
  return 0;
}

// Weights of the ViT benchmarks (bench/vit_torch.py draws the same distributions): matrices and
// kernels U(-1,1)·sqrt(3/fan_in), LayerNorm gains 1 + U(-0.1,0.1), LayerScale 0.15 + U(-0.05,0.05),
// biases U(-0.02,0.02), class token and position embeddings U(-1,1).
template <typename Module>
void init_vit_weights(Module& net, uint64_t seed) {
  Rng rng(seed);
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind == nn::ParamKind::counter) return;
    const std::string& n = r.name;
    auto ends_with = [&n](const std::string& suffix) {
      return n.size() >= suffix.size() && n.compare(n.size() - suffix.size(), suffix.size(), suffix) == 0;
    };
    double center = 0, scale = 1;
    if (r.shape.size() >= 2 && ends_with("weight")) {
      double fan = 1;
      for (size_t k = 1; k < r.shape.size(); ++k) fan *= double(r.shape[k]);
      scale = std::sqrt(3.0 / fan);
    } else if (ends_with("gamma")) {
      center = 0.15, scale = 0.05;
    } else if (ends_with("weight")) {
      center = 1, scale = 0.1;
    } else if (ends_with("bias")) {
      scale = 0.02;
    }
    for (int64_t i = 0; i < r.size; ++i) r.value[i] = float(center + scale * rng.uniform(-1, 1));
  }));
}

void fill_uniform(Tensor4<float>& t, double lo, double hi, Rng& rng) {
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(rng.uniform(lo, hi));
}

long multiple_of_14(const std::map<std::string, std::string>& a, const std::string& key, long fallback) {
  const long v = get(a, key, fallback);
  if (v % 14) fail("--", key, " ", v, " is not a multiple of the patch size 14");
  return v;
}

int vit_forward(int argc, char** argv) {
  const auto a = parse(argc, argv, {"batch", "width", "height", "repeats", "threads"});
  const long B = get(a, "batch", 1), W = multiple_of_14(a, "width", 826), H = multiple_of_14(a, "height", 266);
  const int threads = set_threads(get(a, "threads", 2));
  nn::Vit<float> vit(384, 12, 6);  // ViT-S/14 as nn::VitDepthNet constructs it: dim 384, 12 blocks, 6 heads
  init_vit_weights(vit, 11);
  Rng rng(12);
  Tensor4<float> x(B, 3, H, W);
  fill_uniform(x, -2, 2, rng);
  nn::VitFeatures<float> feats;
  const auto ms = time_runs(1, static_cast<int>(get(a, "repeats", 5)), [&] { vit.forward(x, feats); });
  nlohmann::ordered_json extra;
  extra["tokens"] = 1 + (H / 14) * (W / 14);
  report("vit-forward", B, W, H, threads, ms, extra);
  return 0;
}

int dpt_train(int argc, char** argv) {
  const auto a =
      parse(argc, argv, {"batch", "width", "height", "out-width", "out-height", "repeats", "threads"});
  const long B = get(a, "batch", 4), W = multiple_of_14(a, "width", 826), H = multiple_of_14(a, "height", 266);
  const long Wo = get(a, "out-width", 416), Ho = get(a, "out-height", 128);
  const int threads = set_threads(get(a, "threads", 2));
  nn::DptHead<float> head(384, 64, {{48, 96, 192, 384}});  // the `vits` head of nn::VitDepthNet
  init_vit_weights(head, 13);
  Rng rng(14);
  std::array<Tensor4<float>, 4> feats;
  for (auto& f : feats) {
    f.resize(B, head.in_dim, H / 14, W / 14);
    fill_uniform(f, -1.7, 1.7, rng);  // about unit variance, as the final-normed features
  }
  Tensor4<float> d_out(B, 2, Ho, Wo);
  fill_uniform(d_out, -1, 1, rng);
  nn::DptCache<float> cache;
  const auto ms = time_runs(1, static_cast<int>(get(a, "repeats", 5)), [&] {
    nn::zero_grad<float>(head);
    head.forward(feats, Ho, Wo, cache);
    head.backward(feats, d_out, {{nullptr, nullptr, nullptr, nullptr}}, cache);
  });
  nlohmann::ordered_json extra;
  extra["out_width"] = Wo;
  extra["out_height"] = Ho;
  report("dpt-train", B, W, H, threads, ms, extra);
  return 0;
}

int conv(int argc, char** argv) {
  const auto a = parse(argc, argv, {"batch", "in", "out", "width", "height", "reflect", "repeats", "threads"});
  const long B = get(a, "batch", 4), Ci = get(a, "in", 64), Co = get(a, "out", 64);
  const long W = get(a, "width", 104), H = get(a, "height", 32);
  const bool reflect = a.count("reflect") && a.at("reflect") != "0";
  const int threads = set_threads(get(a, "threads", 2));
  nn::Conv2d<float> layer(Ci, Co, 3, 1, 1, true, reflect ? nn::Padding::reflect : nn::Padding::zeros);
  Rng rng(4);
  for (Index i = 0; i < layer.weight.value.size(); ++i) layer.weight.value.data()[i] = float(rng.uniform(-0.1, 0.1));
  Tensor4<float> x(B, Ci, H, W), y, dy(B, Co, H, W), dx(B, Ci, H, W);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-1, 1));
  for (Index i = 0; i < dy.size(); ++i) dy.data()[i] = float(rng.uniform(-1, 1));
  nn::ConvScratch<float> scratch;
  const auto ms = time_runs(1, static_cast<int>(get(a, "repeats", 5)), [&] {
    layer.forward(x, y, scratch);
    dx.setZero();
    layer.backward(x, dy, &dx, scratch);
  });
  nlohmann::ordered_json extra;
  extra["in"] = Ci;
  extra["out"] = Co;
  extra["reflect"] = reflect;
  extra["winograd"] = layer.uses_winograd(B, H, W);
  extra["winograd_tile"] = layer.winograd_tile(B, H, W);
  report("conv", B, W, H, threads, ms, extra);
  return 0;
}

// Takes `--conv NAME` out of argv (any position after the subcommand) and applies it.
void apply_conv_option(int& argc, char** argv) {
  for (int i = 2; i < argc; ++i) {
    if (std::string(argv[i]) != "--conv") continue;
    if (i + 1 >= argc) fail("--conv expects auto, im2col, winograd, winograd4 or direct");
    const std::string v = argv[i + 1];
    if (v == "auto") nn::default_conv_algorithm() = nn::ConvAlgorithm::automatic;
    else if (v == "im2col") nn::default_conv_algorithm() = nn::ConvAlgorithm::im2col;
    else if (v == "winograd") nn::default_conv_algorithm() = nn::ConvAlgorithm::winograd;
    else if (v == "winograd4") nn::default_conv_algorithm() = nn::ConvAlgorithm::winograd4;
    else if (v == "direct") nn::default_conv_algorithm() = nn::ConvAlgorithm::direct;
    else fail("--conv expects auto, im2col, winograd, winograd4 or direct, not '", v, "'");
    for (int k = i; k + 2 < argc; ++k) argv[k] = argv[k + 2];
    argc -= 2;
    return;
  }
}

}  // namespace

int main(int argc, char** argv) {
  const std::string usage =
      "usage: coprou-bench posenet-infer [--width 832 --height 256] [--repeats 10] [--threads 2]\n"
      "       coprou-bench posenet-train [--batch 4 --width 416 --height 128] [--repeats 5] [--threads 2]\n"
      "       coprou-bench loss [--batch 4 --width 416 --height 128] [--preset coprou-official] [--scales 1]\n"
      "                         [--fused 1|0] [--one-pass 1|0] [--phases 0|1]\n"
      "                         [--inputs DIR] [--repeats 5] [--threads 2]\n"
      "       coprou-bench train-step [--batch 4 --width 104 --height 32] [--depth-width 0.25 --pose-width 0.25]\n"
      "                               [--preset coprou-paper] [--scales 3] [--fused 1|0] [--concurrent 1|0]\n"
      "                               [--skip-zero 1|0] [--split-min-pixels N] [--phases 0|1] [--layers 0|1]\n"
      "                               [--repeats 5] [--threads 2]\n"
      "       coprou-bench depthnet-train [--batch 12 --width 192 --height 64] [--depth-width 1] [--repeats 5]\n"
      "                                   [--threads 2]\n"
      "       coprou-bench vit-forward [--batch 1 --width 826 --height 266] [--repeats 5] [--threads 2]\n"
      "       coprou-bench dpt-train [--batch 4 --width 826 --height 266] [--out-width 416 --out-height 128]\n"
      "                              [--repeats 5] [--threads 2]\n"
      "       coprou-bench conv [--batch 4 --in 64 --out 64 --width 104 --height 32] [--reflect 0] [--repeats 5]\n"
      "                         [--threads 2]\n"
      "       coprou-bench machine [--mib 256] [--n 2048] [--repeats 9] [--threads 2]\n"
      "every subcommand: [--conv auto|im2col|winograd|winograd4|direct]   (how the 3x3 stride-1 convolutions run)\n";
  if (argc < 2 || std::string(argv[1]) == "--help") {
    std::cout << usage;
    return argc < 2 ? 1 : 0;
  }
  try {
    const std::string cmd = argv[1];
    apply_conv_option(argc, argv);
    if (cmd == "conv") return conv(argc, argv);
    if (cmd == "posenet-infer") return posenet_infer(argc, argv);
    if (cmd == "posenet-train") return posenet_train(argc, argv);
    if (cmd == "loss") return loss(argc, argv);
    if (cmd == "machine") return machine(argc, argv);
    if (cmd == "train-step") return train_step(argc, argv);
    if (cmd == "depthnet-train") return depthnet_train(argc, argv);
    if (cmd == "vit-forward") return vit_forward(argc, argv);
    if (cmd == "dpt-train") return dpt_train(argc, argv);
    fail("unknown subcommand '", cmd, "'");
  } catch (const std::exception& e) {
    std::cerr << "coprou-bench: error: " << e.what() << "\n";
  }
  return 1;
}
