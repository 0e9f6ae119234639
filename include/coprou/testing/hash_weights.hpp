// The counter-based weight rule of the parity folders (parity/depthnet-vits-s5/weights_rule.md,
// used unchanged by parity/train-step-s7): no weight file is shipped, every tensor element is
//   h = fnv1a64(name),  u = splitmix64(h XOR i·0x9E3779B97F4A7C15),  k = u >> 40,
//   v = (k − 2²³)/2²³ ∈ [−1, 1),   value = float32(center + scale·v)   (exact in float64)
// `state_dict.txt` lists every tensor with its resolved center and scale, so a module whose
// visitor names match the hash names can be filled from that file alone.
#pragma once

#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include "coprou/core/error.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace testing {

inline uint64_t fnv1a64(const std::string& s) {
  uint64_t h = 0xCBF29CE484222325ull;
  for (unsigned char c : s) {
    h ^= c;
    h *= 0x100000001B3ull;
  }
  return h;
}

inline uint64_t splitmix64_value(uint64_t z) {
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

/// Element i of the tensor whose name hashes to h.
inline float hash_weight(uint64_t h, uint64_t i, double center, double scale) {
  const uint64_t u = splitmix64_value(h ^ (i * 0x9E3779B97F4A7C15ull));
  const uint64_t k = u >> 40;
  const double v = double(int64_t(k) - 8388608) / 8388608.0;
  return static_cast<float>(center + scale * v);
}

struct HashRule {
  double center = 0, scale = 0;
  bool is_int = false;
};

/// The rules of a `state_dict.txt` (columns: hash_name dtype shape rule center scale sha256).
inline std::map<std::string, HashRule> read_hash_rules(const std::string& path) {
  std::ifstream in(path);
  if (!in) fail(path, ": cannot open for reading");
  std::map<std::string, HashRule> rules;
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    std::string name, dtype, shape, rule, center, scale;
    if (!(ss >> name >> dtype >> shape >> rule >> center >> scale)) fail(path, ":", n, ": expected 7 columns");
    HashRule r;
    r.is_int = dtype == "int64";
    if (!r.is_int) {
      char* end = nullptr;
      r.center = std::strtod(center.c_str(), &end);
      if (*end) fail(path, ":", n, ": bad center '", center, "'");
      r.scale = std::strtod(scale.c_str(), &end);
      if (*end) fail(path, ":", n, ": bad scale '", scale, "'");
    }
    rules[name] = r;
  }
  return rules;
}

/// Fills every tensor of `module` (visited with `prefix`) from the rules; counters become 0.
/// Every tensor must have a rule. Returns the number of tensors filled.
template <typename T, typename Module>
int fill_hash_weights(Module& module, const std::map<std::string, HashRule>& rules, const std::string& prefix = "") {
  int filled = 0;
  module.visit(prefix, nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    auto it = rules.find(r.name);
    if (it == rules.end()) fail("hash weights: no rule for tensor '", r.name, "'");
    ++filled;
    if (r.kind == nn::ParamKind::counter) {
      *r.count = 0;
      return;
    }
    const uint64_t h = fnv1a64(r.name);
    for (int64_t i = 0; i < r.size; ++i)
      r.value[i] = T(hash_weight(h, uint64_t(i), it->second.center, it->second.scale));
  }));
  return filled;
}

}  // namespace testing
}  // namespace coprou
