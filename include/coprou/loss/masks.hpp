// Masks and masked means (SPEC §3.8–3.9).
//   auto-mask  M = [mean_c |I_t − Ĩ| < mean_c |I_t − I_{t'}|] · valid      (Monodepth2; strict)
//   masked mean over M expanded over the map's channels: Σ(V·M) / Σ M_expanded, under a rule:
//     fraction  (CoProU)   taken if n/(B·H·W) > threshold (0.05), n = Σ of the 1-channel mask
//     count     (SC-Depth) taken if the expanded count > threshold (10000)
//     plain                taken whenever the mask is non-empty
//   A mean that is not taken is the constant 0, with no gradient (as in the releases).
#pragma once

#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

enum class MaskedMeanRule { fraction, count, plain };

inline MaskedMeanRule parse_masked_mean_rule(const std::string& s) {
  if (s == "fraction") return MaskedMeanRule::fraction;
  if (s == "count") return MaskedMeanRule::count;
  if (s == "plain") return MaskedMeanRule::plain;
  fail("unknown masked-mean rule '", s, "' (expected fraction, count or plain)");
}

struct MaskedMeanOptions {
  MaskedMeanRule rule = MaskedMeanRule::fraction;
  double fraction_threshold = 0.05;
  double count_threshold = 10000;
};

struct MaskedMean {
  double value = 0;           ///< the mean, or 0 when the rule fails
  bool taken = false;         ///< whether the rule let the mean through (it then has a gradient)
  double mask_count = 0;      ///< n, the 1-channel mask count
  double expanded_count = 0;  ///< n × channels, the divisor
};

/// M [B,1,H,W] from the (possibly clamped) L1 map of the warped image [B,C,H,W], the target and
/// the unwarped reference images, and the warp's valid mask [B,H,W]. Without auto-masking, M = valid.
template <typename T>
void auto_mask_forward(bool enabled, const Tensor4<T>& tgt, const Tensor4<T>& ref, const Tensor4<T>& warped_l1,
                       const Tensor3<T>& valid, Tensor4<T>& mask) {
  const Index B = tgt.dimension(0), C = tgt.dimension(1), H = tgt.dimension(2), W = tgt.dimension(3);
  ensure_shape(mask, std::array<Index, 4>{B, 1, H, W});
  parallel_for(B * H, [&](int64_t row) {
    const Index b = row / H, y = row % H;
    for (Index x = 0; x < W; ++x) {
      T m = valid(b, y, x);
      if (enabled && m != T(0)) {
        T warped = 0, identity = 0;
        for (Index c = 0; c < C; ++c) {
          warped += warped_l1(b, c, y, x);
          identity += std::abs(tgt(b, c, y, x) - ref(b, c, y, x));
        }
        m = (warped / T(C) < identity / T(C)) ? T(1) : T(0);
      }
      mask(b, 0, y, x) = m;
    }
  });
}

/// The masked mean from its parts: sum = Σ(V·M), mask_count = Σ M (1 channel), C channels of V,
/// `pixels` = B·H·W, under the rule of `opts`.
inline MaskedMean masked_mean_of(double sum, double mask_count, Index C, Index pixels, const MaskedMeanOptions& opts) {
  MaskedMean r;
  r.mask_count = mask_count;
  r.expanded_count = r.mask_count * static_cast<double>(C);
  switch (opts.rule) {
    case MaskedMeanRule::fraction:
      r.taken = r.mask_count / static_cast<double>(pixels) > opts.fraction_threshold;
      break;
    case MaskedMeanRule::count:
      r.taken = r.expanded_count > opts.count_threshold;
      break;
    case MaskedMeanRule::plain:
      r.taken = r.mask_count > 0;
      break;
  }
  r.value = r.taken ? sum / r.expanded_count : 0.0;
  return r;
}

/// Σ(V·M)/Σ M_expanded for V [B,C,H,W], M [B,1,H,W]; sums in double, in a fixed order.
template <typename T>
MaskedMean masked_mean_forward(const Tensor4<T>& V, const Tensor4<T>& M, const MaskedMeanOptions& opts) {
  const Index B = V.dimension(0), C = V.dimension(1), H = V.dimension(2), W = V.dimension(3);
  check_shape<T, 4>(M, {B, 1, H, W}, "masked mean: mask");
  double mask_count = 0, sum = 0;
  const Index plane = H * W;
  for (Index b = 0; b < B; ++b) {
    const T* mp = &M(b, 0, 0, 0);
    for (Index i = 0; i < plane; ++i) mask_count += static_cast<double>(mp[i]);
    for (Index c = 0; c < C; ++c) {
      const T* vp = &V(b, c, 0, 0);
      for (Index i = 0; i < plane; ++i)
        if (mp[i] != T(0)) sum += static_cast<double>(vp[i]) * static_cast<double>(mp[i]);
    }
  }
  return masked_mean_of(sum, mask_count, C, B * H * W, opts);
}

/// Accumulates d_V += d_mean · M / count (nothing when the rule failed).
template <typename T>
void masked_mean_backward(const Tensor4<T>& M, const MaskedMean& mean, double d_mean, Tensor4<T>& d_V) {
  if (!mean.taken || d_mean == 0.0) return;
  const Index B = d_V.dimension(0), C = d_V.dimension(1), plane = d_V.dimension(2) * d_V.dimension(3);
  const T scale = static_cast<T>(d_mean / mean.expanded_count);
  parallel_for(B * C, [&](int64_t bc) {
    const T* mp = &M(bc / C, 0, 0, 0);
    T* gp = &d_V(bc / C, bc % C, 0, 0);
    for (Index i = 0; i < plane; ++i) gp[i] += scale * mp[i];
  });
}

}  // namespace coprou
