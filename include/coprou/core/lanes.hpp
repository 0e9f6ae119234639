// Sums in double over eight interleaved partial sums: value i goes to sum i mod 8 (of its call),
// and the eight are added up in a fixed tree. A fixed order, so results do not depend on the
// thread count, and one that vectorises: a single double sum is one dependent add per value,
// bound by the add's latency (BatchNorm's statistics were ~6 % of a PoseNet step so, and the
// objective's masked sums and smoothness means likewise).
#pragma once

#include "coprou/core/tensor.hpp"

namespace coprou {
namespace detail {

struct Lanes {
  double a[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  double total() const { return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7])); }
};

/// lanes.a[i mod 8] += f(i) for i in [0, n).
template <typename F>
inline void lane_sums(Index n, Lanes& lanes, F&& f) {
  double* a = lanes.a;
  Index i = 0;
  for (; i + 8 <= n; i += 8)
    for (int k = 0; k < 8; ++k) a[k] += f(i + k);
  for (int k = 0; i < n; ++i, ++k) a[k] += f(i);
}

}  // namespace detail
}  // namespace coprou
