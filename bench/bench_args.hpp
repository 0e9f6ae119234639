// Shared by the benchmarks: the option parser (`--key value` pairs from argv[first] on, each key
// from a fixed list; anything else is a one-line error naming the program) and the weight init.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/nn/param.hpp"

namespace bench {

inline std::map<std::string, std::string> parse_options(int argc, char** argv, int first, const std::vector<std::string>& keys,
                                                        const std::string& program) {
  std::map<std::string, std::string> out;
  for (int i = first; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.rfind("--", 0) != 0 || std::find(keys.begin(), keys.end(), a.substr(2)) == keys.end())
      coprou::fail(program, ": unknown argument '", a, "'");
    if (i + 1 >= argc) coprou::fail(program, ": option ", a, " needs a value");
    out[a.substr(2)] = argv[++i];
  }
  return out;
}

/// The value of option `key` as a number (fallback when absent); anything but a number > 0
/// (≥ 0 with zero_ok) is a one-line error naming the option.
inline double number(const std::map<std::string, std::string>& options, const std::string& key, double fallback,
                     bool zero_ok = false) {
  auto it = options.find(key);
  if (it == options.end()) return fallback;
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(it->second, &used);
  } catch (...) {
    used = 0;
  }
  if (used != it->second.size() || !(v >= 0) || (v == 0 && !zero_ok))
    coprou::fail("--", key, " expects a positive number");
  return v;
}

/// K [B,3,3] of the benchmarks: fx = fy = 0.58·W, the principal point at the centre.
inline void intrinsics(coprou::Tensor3<float>& K, coprou::Index B, coprou::Index H, coprou::Index W) {
  K.resize(B, 3, 3);
  K.setZero();
  for (coprou::Index b = 0; b < B; ++b) {
    K(b, 0, 0) = K(b, 1, 1) = float(0.58 * W);
    K(b, 0, 2) = float(0.5 * W);
    K(b, 1, 2) = float(0.5 * H);
    K(b, 2, 2) = 1;
  }
}

/// The optimiser of the training benchmarks: AdamW as the release configures it (lr 1e-4).
inline coprou::nn::AdamW<float> adamw() {
  coprou::nn::AdamWOptions o;
  o.lr = 1e-4;
  return coprou::nn::AdamW<float>(o);
}

/// Kaiming-uniform-like weights, BatchNorm near identity: realistic activation sizes.
template <typename Module>
void init_weights(Module& net, uint64_t seed) {
  coprou::Rng rng(seed);
  net.visit("", coprou::nn::ParamVisitor<float>([&](coprou::nn::ParamRef<float>& r) {
    if (r.kind == coprou::nn::ParamKind::counter) return;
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

}  // namespace bench
