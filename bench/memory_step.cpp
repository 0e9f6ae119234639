// coprou-memory-step — peak memory of one training step of the CNN networks (not a test: no
// thresholds). Prints one JSON object on stdout.
//   coprou-memory-step [--width 416 --height 128] [--batch 4] [--threads 2] [--steps 2]
//                      [--objective 1|0] [--width-mult 1]
// The step, in float with full-width networks in training mode (as a trainer runs it, SPEC §3.10):
//   DepthNet forward on 3 frames (target, t−1, t+1), each call its own cache;
//   PoseNet forward on the 4 pairs (t, t−1), (t−1, t), (t, t+1), (t+1, t), each its own cache;
//   the coprou-official objective forward and backward (--objective 0: fixed random gradients
//   of the depth outputs and poses instead);
//   PoseNet backward of the 4 pairs, DepthNet backward of the 3 frames.
// Run `--steps` times (2: the second step shows the steady state). Reported:
//   peak_rss_mib           VmHWM of /proc/self/status at the end (the process's peak resident set)
//   rss_before_mib         VmRSS once the networks, inputs and caches' owners exist, before step 1
//   rss_after_step_mib     VmRSS after each step
//   nn_allocations         malloc/calloc/realloc calls inside the network forwards and backwards
//                          of each step (glibc only; null elsewhere)
//   nn_bytes_kept          of those, the bytes still allocated when the windows end: 0 from the
//                          second step on means nothing the networks keep is allocated any more
//                          (what is left in nn_allocations then is transient, e.g. the packing
//                          panels Eigen's GEMM allocates and frees inside each large product)
// bench/memory_torch.py does the same step in PyTorch.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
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
#include "coprou/loss/objective.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/testing/count_allocations.hpp"  // this executable's malloc family


namespace {

using namespace coprou;

std::map<std::string, std::string> parse(int argc, char** argv, const std::vector<std::string>& keys) {
  return bench::parse_options(argc, argv, 1, keys, "coprou-memory-step");
}
double get(const std::map<std::string, std::string>& m, const std::string& k, double fallback, bool zero_ok = false) {
  return bench::number(m, k, fallback, zero_ok);
}

/// A field of /proc/self/status in MiB (VmHWM, VmRSS), or −1 where there is none.
double status_mib(const std::string& key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key + ":", 0) == 0) return std::stod(line.substr(key.size() + 1)) / 1024.0;  // kB
  return -1;
}
double round1(double v) { return std::round(v * 10) / 10; }

int run(int argc, char** argv) {
  const auto a = parse(argc, argv, {"width", "height", "batch", "threads", "steps", "objective", "width-mult"});
  const Index W = Index(get(a, "width", 416)), H = Index(get(a, "height", 128)), B = Index(get(a, "batch", 4));
  const int steps = int(get(a, "steps", 2));
  const bool with_objective = get(a, "objective", 1, true) != 0;
  const double width_mult = get(a, "width-mult", 1.0);
  int threads = int(get(a, "threads", 2));
#ifdef _OPENMP
  omp_set_num_threads(threads);
#else
  threads = 1;
#endif

  nn::DepthNet<float> depth_net(width_mult);
  nn::PoseNet<float> pose_net(width_mult);
  bench::init_weights(depth_net, 1);
  bench::init_weights(pose_net, 2);
  depth_net.set_training(true);
  pose_net.set_training(true);

  // Frames 0 = target, 1 = t−1, 2 = t+1: smooth images shifted sideways (normalised range).
  Rng rng(3);
  std::array<Tensor4<float>, 3> frame;
  for (int f = 0; f < 3; ++f) {
    const double shift = f == 0 ? 0.0 : (f == 1 ? -2.0 : 2.0);
    frame[f].resize(B, 3, H, W);
    for (Index b = 0; b < B; ++b)
      for (Index c = 0; c < 3; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x)
            frame[f](b, c, y, x) =
                float(1.5 * std::sin(0.11 * (x + shift) + c) * std::cos(0.07 * y) + 0.1 * rng.uniform(-1, 1));
  }
  // Pairs j = 0 … 3: (t, t−1), (t−1, t), (t, t+1), (t+1, t) — pose_k and pose_inv_k.
  const int pair_frames[4][2] = {{0, 1}, {1, 0}, {0, 2}, {2, 0}};
  std::array<Tensor4<float>, 4> pair;
  for (int j = 0; j < 4; ++j) {
    pair[j].resize(B, 6, H, W);
    const Index n = 3 * H * W;
    for (Index b = 0; b < B; ++b) {
      std::copy(frame[pair_frames[j][0]].data() + b * n, frame[pair_frames[j][0]].data() + (b + 1) * n,
                pair[j].data() + b * 2 * n);
      std::copy(frame[pair_frames[j][1]].data() + b * n, frame[pair_frames[j][1]].data() + (b + 1) * n,
                pair[j].data() + b * 2 * n + n);
    }
  }
  Tensor3<float> K;
  bench::intrinsics(K, B, H, W);

  std::array<nn::DepthNetCache<float>, 3> depth_cache;
  std::array<nn::PoseNetCache<float>, 4> pose_cache;
  std::array<Tensor4<float>, 3> depth, sigma, d_depth, d_sigma, d_out;
  std::array<Tensor2<float>, 4> d_pose;
  Objective<float> objective(LossConfig::preset_config("coprou-official"));
  ObjectiveInputs<float> in;
  ObjectiveGrads<float> g;
  in.tgt_img = &frame[0];
  in.intrinsics = &K;
  in.tgt_depth = &depth[0];
  in.tgt_sigma = &sigma[0];
  g.tgt_depth = &d_depth[0];
  g.tgt_sigma = &d_sigma[0];
  for (int k = 0; k < 2; ++k) {
    in.ref_imgs.push_back(&frame[k + 1]);
    in.ref_depths.push_back(&depth[k + 1]);
    in.ref_sigmas.push_back(&sigma[k + 1]);
    in.poses.push_back(&pose_cache[2 * k].pose);
    in.poses_inv.push_back(&pose_cache[2 * k + 1].pose);
    g.ref_depths.push_back(&d_depth[k + 1]);
    g.ref_sigmas.push_back(&d_sigma[k + 1]);
    g.poses.push_back(&d_pose[2 * k]);
    g.poses_inv.push_back(&d_pose[2 * k + 1]);
  }
  Rng grad_rng(4);  // --objective 0: fixed random output gradients
  auto random_fill = [&](auto& t, double scale) {
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(scale * grad_rng.uniform(-1, 1));
  };

  const double rss_before = status_mib("VmRSS");
  std::vector<double> rss_after, step_ms;
  std::vector<long> nn_allocations;
  std::vector<long> nn_kept;
  double total = 0;
  for (int step = 0; step < steps; ++step) {
    const auto t0 = std::chrono::steady_clock::now();
    long allocs = 0, kept = 0;
    auto counted = [&](auto&& fn) {
      const testing::AllocationCount c = testing::count_allocations(fn);
      allocs += c.allocations;
      kept += c.bytes_kept;
    };
    nn::zero_grad<float>(depth_net);
    nn::zero_grad<float>(pose_net);
    counted([&] {
      for (int f = 0; f < 3; ++f) depth_net.forward(frame[f], depth_cache[f]);
      for (int j = 0; j < 4; ++j) pose_net.forward(pair[j], pose_cache[j]);
    });
    for (int f = 0; f < 3; ++f) resize_zero(d_out[f], dims_of(depth_cache[f].output(0)));
    if (with_objective) {
      for (int f = 0; f < 3; ++f) {
        nn::split_depth_sigma_forward(depth_cache[f].output(0), depth[f], sigma[f]);
        resize_zero(d_depth[f], dims_of(depth[f]));
        resize_zero(d_sigma[f], dims_of(sigma[f]));
      }
      for (int j = 0; j < 4; ++j) resize_zero(d_pose[j], {B, 6});
      total = objective.forward(in).total;
      objective.backward(g);
      for (int f = 0; f < 3; ++f) nn::split_depth_sigma_backward(depth[f], &d_depth[f], &d_sigma[f], d_out[f]);
    } else {
      grad_rng = Rng(4);  // the same gradients every step
      for (int f = 0; f < 3; ++f) random_fill(d_out[f], 1e-3);
      for (int j = 0; j < 4; ++j) {
        resize_zero(d_pose[j], {B, 6});
        random_fill(d_pose[j], 1.0);
      }
    }
    counted([&] {
      for (int j = 3; j >= 0; --j) pose_net.backward(pair[j], d_pose[j], nullptr, pose_cache[j]);
      for (int f = 2; f >= 0; --f)
        depth_net.backward(frame[f], {&d_out[f], nullptr, nullptr, nullptr}, nullptr, depth_cache[f]);
    });
    step_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    rss_after.push_back(round1(status_mib("VmRSS")));
    nn_allocations.push_back(allocs);
    nn_kept.push_back(kept);
  }

  nlohmann::ordered_json j;
  j["bench"] = "memory-step";
  j["impl"] = "coprou";
  j["batch"] = B;
  j["width"] = W;
  j["height"] = H;
  j["width_mult"] = width_mult;
  j["threads"] = threads;
  j["steps"] = steps;
  j["objective"] = with_objective ? "coprou-official" : "random-gradients";
  j["peak_rss_mib"] = round1(status_mib("VmHWM"));
  j["rss_before_mib"] = round1(rss_before);
  j["rss_after_step_mib"] = rss_after;
#ifdef COPROU_COUNT_ALLOCATIONS
  j["nn_allocations"] = nn_allocations;
  j["nn_bytes_kept"] = nn_kept;
#else
  j["nn_allocations"] = nullptr;
  j["nn_bytes_kept"] = nullptr;
#endif
  for (double& v : step_ms) v = std::round(v);
  j["step_ms"] = step_ms;
  if (with_objective) j["total"] = total;
  std::cout << j.dump() << std::endl;
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc > 1 && std::string(argv[1]) == "--help") {
    std::cout << "usage: coprou-memory-step [--width 416 --height 128] [--batch 4] [--threads 2] [--steps 2]\n"
                 "                          [--objective 1|0] [--width-mult 1]\n";
    return 0;
  }
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "coprou-memory-step: error: " << e.what() << "\n";
  }
  return 1;
}
