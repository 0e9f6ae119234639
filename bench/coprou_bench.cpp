// coprou-bench — timings of the PoseNet (SPEC §9): each subcommand prints one JSON object with
// `median_ms` (and min/max, the sizes and the thread count) on stdout.
//   coprou-bench posenet-infer [--width 832 --height 256] [--repeats 10] [--threads 2]
//   coprou-bench posenet-train [--batch 4 --width 416 --height 128] [--repeats 5] [--threads 2]
// posenet-infer: one evaluation-mode forward of a [1,6,H,W] pair.
// posenet-train: one training step — zero the gradients, a training-mode forward of [B,6,H,W],
// the loss ½|pose|², the backward pass through every parameter, one AdamW update.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/nn/posenet.hpp"

namespace {

using namespace coprou;

std::map<std::string, std::string> parse(int argc, char** argv, const std::vector<std::string>& keys) {
  std::map<std::string, std::string> out;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.rfind("--", 0) != 0 || std::find(keys.begin(), keys.end(), a.substr(2)) == keys.end())
      fail("coprou-bench ", argv[1], ": unknown argument '", a, "'");
    if (i + 1 >= argc) fail("coprou-bench: option ", a, " needs a value");
    out[a.substr(2)] = argv[++i];
  }
  return out;
}
long get(const std::map<std::string, std::string>& m, const std::string& k, long fallback) {
  auto it = m.find(k);
  if (it == m.end()) return fallback;
  size_t used = 0;
  long v = 0;
  try {
    v = std::stol(it->second, &used);
  } catch (...) {
    used = 0;
  }
  if (used != it->second.size() || v <= 0) fail("coprou-bench: --", k, " expects a positive integer");
  return v;
}

// Kaiming-uniform-like weights, BatchNorm near identity: realistic activation sizes.
void init(nn::PoseNet<float>& net) {
  Rng rng(1);
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind == nn::ParamKind::counter) return;
    if (r.shape.size() == 4) {
      const double fan = double(r.shape[1] * r.shape[2] * r.shape[3]);
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = float(rng.uniform(-1, 1) * std::sqrt(6.0 / fan));
    } else if (r.name.find("bias") != std::string::npos || r.name.find("running_mean") != std::string::npos) {
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = float(rng.uniform(-0.1, 0.1));
    } else {
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = float(rng.uniform(0.8, 1.2));
    }
  }));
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

void report(const std::string& name, long batch, long width, long height, int threads, std::vector<double> ms) {
  std::sort(ms.begin(), ms.end());
  const size_t n = ms.size();
  const double median = n % 2 ? ms[n / 2] : 0.5 * (ms[n / 2 - 1] + ms[n / 2]);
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
  init(net);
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
  init(net);
  net.set_training(true);
  Tensor4<float> x(B, 6, H, W);
  Rng rng(3);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-2, 2));
  nn::PoseNetCache<float> cache;
  nn::AdamWOptions o;
  o.lr = 1e-4;
  nn::AdamW<float> opt(o);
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

}  // namespace

int main(int argc, char** argv) {
  const std::string usage =
      "usage: coprou-bench posenet-infer [--width 832 --height 256] [--repeats 10] [--threads 2]\n"
      "       coprou-bench posenet-train [--batch 4 --width 416 --height 128] [--repeats 5] [--threads 2]\n";
  if (argc < 2 || std::string(argv[1]) == "--help") {
    std::cout << usage;
    return argc < 2 ? 1 : 0;
  }
  try {
    const std::string cmd = argv[1];
    if (cmd == "posenet-infer") return posenet_infer(argc, argv);
    if (cmd == "posenet-train") return posenet_train(argc, argv);
    fail("unknown subcommand '", cmd, "'");
  } catch (const std::exception& e) {
    std::cerr << "coprou-bench: error: " << e.what() << "\n";
  }
  return 1;
}
