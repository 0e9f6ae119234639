// Geometry consistency (SPEC §3.7): diff = clamp(|Z − D̃| / (Z + D̃), 0, 1) with Z the computed
// depth of the warp and D̃ the sampled reference depth. [B,1,H,W] (Z, D̃ given as [B,H,W] and
// [B,1,H,W]; the layout in memory is the same).
#pragma once

#include <cmath>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

template <typename T>
void geometry_diff_forward(const Tensor3<T>& computed_depth, const Tensor4<T>& warped_depth, Tensor4<T>& diff) {
  const Index B = computed_depth.dimension(0), H = computed_depth.dimension(1), W = computed_depth.dimension(2);
  check_shape<T, 4>(warped_depth, {B, 1, H, W}, "geometry: warped depth");
  ensure_shape(diff, std::array<Index, 4>{B, 1, H, W});
  parallel_range(diff.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) {
      const T Z = computed_depth.data()[i], Dw = warped_depth.data()[i];
      const T q = std::abs(Z - Dw) / (Z + Dw);
      diff.data()[i] = q < T(0) ? T(0) : (q > T(1) ? T(1) : q);
    }
  });
}

/// Accumulates into d_computed_depth ([B,H,W]) and d_warped_depth ([B,1,H,W]); either may be null.
template <typename T>
void geometry_diff_backward(const Tensor3<T>& computed_depth, const Tensor4<T>& warped_depth, const Tensor4<T>& d_diff,
                            Tensor3<T>* d_computed_depth, Tensor4<T>* d_warped_depth) {
  parallel_range(d_diff.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) {
      const T g = d_diff.data()[i];
      if (g == T(0)) continue;
      const T Z = computed_depth.data()[i], Dw = warped_depth.data()[i];
      const T s = Z + Dw, e = Z - Dw;
      const T q = std::abs(e) / s;
      if (!(q >= T(0) && q <= T(1))) continue;
      // forward: q = |Z − D̃|/(Z + D̃) → ∂q/∂Z = (sign(e)·s − |e|)/s², ∂q/∂D̃ = (−sign(e)·s − |e|)/s²
      const T sign = e > T(0) ? T(1) : (e < T(0) ? T(-1) : T(0));
      const T s2 = s * s;
      if (d_computed_depth) d_computed_depth->data()[i] += g * (sign * s - std::abs(e)) / s2;
      if (d_warped_depth) d_warped_depth->data()[i] += g * (-sign * s - std::abs(e)) / s2;
    }
  });
}

}  // namespace coprou
