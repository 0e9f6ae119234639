// Geometry consistency (SPEC §3.7): diff = clamp(|Z − D̃| / (Z + D̃), 0, 1) with Z the computed
// depth of the warp and D̃ the sampled reference depth. [B,1,H,W] (Z, D̃ given as [B,H,W] and
// [B,1,H,W]; the layout in memory is the same).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

namespace detail {
/// v where keep, else +0, by masking the bits: unlike a select, GCC cannot sink the arithmetic
/// behind v into a branch, so loops calling this still vectorise.
template <typename T>
COPROU_INLINE T keep_if(bool keep, T v) {
  using U = std::conditional_t<sizeof(T) == 8, uint64_t, uint32_t>;
  U bits;
  std::memcpy(&bits, &v, sizeof(T));
  bits &= keep ? ~U(0) : U(0);
  std::memcpy(&v, &bits, sizeof(T));
  return v;
}

template <typename T>
COPROU_INLINE T geometry_diff(T Z, T Dw) {
  const T q = std::abs(Z - Dw) / (Z + Dw);
  return q < T(0) ? T(0) : (q > T(1) ? T(1) : q);
}
/// dZ, dDw += g · ∂diff/∂(Z, D̃); nothing where the clamp holds (or the ratio is NaN).
template <typename T>
COPROU_INLINE void geometry_diff_grad(T Z, T Dw, T g, T& dZ, T& dDw) {
  const T s = Z + Dw, e = Z - Dw;
  const T q = std::abs(e) / s;
  const bool inside = (q >= T(0)) & (q <= T(1));  // &, not &&: branch-free, so the fused kernel vectorises
  // forward: q = |Z − D̃|/(Z + D̃) → ∂q/∂Z = (sign(e)·s − |e|)/s², ∂q/∂D̃ = (−sign(e)·s − |e|)/s²
  const T sign = e > T(0) ? T(1) : (e < T(0) ? T(-1) : T(0));
  const T s2 = s * s;
  const T gz = g * (sign * s - std::abs(e)) / s2, gd = g * (-sign * s - std::abs(e)) / s2;
  dZ += keep_if(inside, gz);
  dDw += keep_if(inside, gd);
}
}  // namespace detail

template <typename T>
void geometry_diff_forward(const Tensor3<T>& computed_depth, const Tensor4<T>& warped_depth, Tensor4<T>& diff) {
  const Index B = computed_depth.dimension(0), H = computed_depth.dimension(1), W = computed_depth.dimension(2);
  check_shape<T, 4>(warped_depth, {B, 1, H, W}, "geometry: warped depth");
  ensure_shape(diff, std::array<Index, 4>{B, 1, H, W});
  parallel_range(diff.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) {
      diff.data()[i] = detail::geometry_diff(computed_depth.data()[i], warped_depth.data()[i]);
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
      T dZ = 0, dDw = 0;
      detail::geometry_diff_grad(computed_depth.data()[i], warped_depth.data()[i], g, dZ, dDw);
      if (d_computed_depth) d_computed_depth->data()[i] += dZ;
      if (d_warped_depth) d_warped_depth->data()[i] += dDw;
    }
  });
}

/// The weight of the geometry map (SPEC §3.7): w = 1 − σ_eff with σ_eff detached (the `sigma`
/// weighting of CoProU) when `sigma_eff` is given, else w = 1. A stop-gradient by definition: it
/// has no backward, and no gradient reaches σ_eff through it. [B,1,H,W] like `diff`.
template <typename T>
void geometry_weight_forward(const Tensor4<T>* sigma_eff, const Tensor4<T>& diff, Tensor4<T>& weight) {
  ensure_shape(weight, dims_of(diff));
  if (sigma_eff) check_shape<T, 4>(*sigma_eff, dims_of(diff), "geometry weight: sigma_eff");
  T* w = weight.data();
  parallel_range(weight.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) w[i] = sigma_eff ? T(1) - sigma_eff->data()[i] : T(1);
  });
}

/// The weighted geometry map g = diff · w, w held constant.
template <typename T>
void weighted_geometry_forward(const Tensor4<T>& diff, const Tensor4<T>& weight, Tensor4<T>& geo_map) {
  check_shape<T, 4>(weight, dims_of(diff), "weighted geometry: weight");
  ensure_shape(geo_map, dims_of(diff));
  parallel_range(diff.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) geo_map.data()[i] = diff.data()[i] * weight.data()[i];
  });
}

/// forward: g = diff · w (w constant)  →  d_diff += d_g · w.
template <typename T>
void weighted_geometry_backward(const Tensor4<T>& weight, const Tensor4<T>& d_geo_map, Tensor4<T>& d_diff) {
  parallel_range(d_diff.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) d_diff.data()[i] += d_geo_map.data()[i] * weight.data()[i];
  });
}

}  // namespace coprou
