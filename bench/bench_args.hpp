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
