// The photometric part of one pairwise term (SPEC §3.4–3.6):
//   residual   r = (1−α)·|I_t − Ĩ| + α·ssim_loss          per channel, [B,3,H,W] (α = 0.85)
//   σ_eff      combined sqrt(Σ_t² + Σ̃²) | single Σ_t | none   [B,1,H,W]
//   Laplace    r/σ_eff + log σ_eff (σ broadcast over channels); with `none`: r
// and the clamp of the warped reference uncertainty to [0, 1].
#pragma once

#include <cmath>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

enum class UncertaintyMode { combined, single, none };

inline UncertaintyMode parse_uncertainty(const std::string& s) {
  if (s == "combined") return UncertaintyMode::combined;
  if (s == "single") return UncertaintyMode::single;
  if (s == "none") return UncertaintyMode::none;
  fail("unknown uncertainty mode '", s, "' (expected combined, single or none)");
}

namespace detail {
/// PyTorch's clamp passes the gradient on the closed interval [lo, hi].
template <typename T>
inline bool clamp_passes(T v, T lo, T hi) {
  return v >= lo && v <= hi;
}
}  // namespace detail

/// L1 = |I_t − Ĩ| (clamped to [0, 1] if `clamp_l1`, the SC-Depth preset), r = (1−α)L1 + α·ssim.
/// `ssim_loss` may be null (with_ssim off: r = L1). Outputs l1 and r, [B,C,H,W].
template <typename T>
void residual_forward(const Tensor4<T>& tgt, const Tensor4<T>& warped, const Tensor4<T>* ssim_loss, T alpha,
                      bool clamp_l1, Tensor4<T>& l1, Tensor4<T>& r) {
  const auto dims = dims_of(tgt);
  check_shape<T, 4>(warped, dims, "residual: warped image");
  ensure_shape(l1, dims);
  ensure_shape(r, dims);
  parallel_range(tgt.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) {
      T d = std::abs(tgt.data()[i] - warped.data()[i]);
      if (clamp_l1 && d > T(1)) d = T(1);
      l1.data()[i] = d;
      r.data()[i] = ssim_loss ? (T(1) - alpha) * d + alpha * ssim_loss->data()[i] : d;
    }
  });
}

/// Accumulates ∂L/∂Ĩ into d_warped and ∂L/∂ssim_loss into d_ssim (may be null).
template <typename T>
void residual_backward(const Tensor4<T>& tgt, const Tensor4<T>& warped, bool has_ssim, T alpha, bool clamp_l1,
                       const Tensor4<T>& d_r, Tensor4<T>& d_warped, Tensor4<T>* d_ssim) {
  const T w_l1 = has_ssim ? T(1) - alpha : T(1);
  parallel_range(tgt.size(), [&](Index i0, Index i1) {
    for (Index i = i0; i < i1; ++i) {
      const T g = d_r.data()[i];
      const T diff = tgt.data()[i] - warped.data()[i];
      // forward: L1 = |I_t − Ĩ| → ∂L1/∂Ĩ = −sign(I_t − Ĩ); the clamp at 1 stops it above 1
      if (!(clamp_l1 && std::abs(diff) > T(1))) {
        const T s = diff > T(0) ? T(1) : (diff < T(0) ? T(-1) : T(0));
        d_warped.data()[i] -= w_l1 * g * s;
      }
      if (d_ssim && has_ssim) d_ssim->data()[i] += alpha * g;
    }
  });
}

/// out = clamp(in, lo, hi) elementwise (the warped uncertainty is clamped to [0, 1]).
template <typename T, int Rank>
void clamp_forward(const Tensor<T, Rank>& in, T lo, T hi, Tensor<T, Rank>& out) {
  ensure_shape(out, dims_of(in));
  for (Index i = 0; i < in.size(); ++i) out.data()[i] = std::min(hi, std::max(lo, in.data()[i]));
}

template <typename T, int Rank>
void clamp_backward(const Tensor<T, Rank>& in, T lo, T hi, const Tensor<T, Rank>& d_out, Tensor<T, Rank>& d_in) {
  for (Index i = 0; i < in.size(); ++i)
    if (detail::clamp_passes(in.data()[i], lo, hi)) d_in.data()[i] += d_out.data()[i];
}

/// σ_eff [B,1,H,W] from the term's target uncertainty Σ_t and the warped, clamped reference
/// uncertainty Σ̃ (only read in `combined`). Not defined for `none`. `floor` > 0 (the
/// `sigma_eff_min` option; 0 in every preset) gives σ_eff = max(σ_eff, floor), which bounds the
/// Laplace term r/σ + log σ from below where residuals vanish (textureless road, sky).
template <typename T>
void sigma_eff_forward(UncertaintyMode mode, const Tensor4<T>& tgt_sigma, const Tensor4<T>* warped_sigma,
                       Tensor4<T>& sigma_eff, T floor = T(0)) {
  check(mode != UncertaintyMode::none, "sigma_eff: uncertainty mode 'none' has no sigma");
  ensure_shape(sigma_eff, dims_of(tgt_sigma));
  const bool combined = mode == UncertaintyMode::combined;
  if (combined) {
    check(warped_sigma != nullptr, "sigma_eff: combined mode needs the warped reference sigma");
    check_shape<T, 4>(*warped_sigma, dims_of(tgt_sigma), "warped reference sigma");
  }
  for (Index i = 0; i < tgt_sigma.size(); ++i) {
    const T a = tgt_sigma.data()[i], b = combined ? warped_sigma->data()[i] : T(0);
    const T raw = combined ? std::sqrt(a * a + b * b) : a;
    sigma_eff.data()[i] = raw < floor ? floor : raw;
  }
}

/// Accumulates into d_tgt_sigma and (combined) d_warped_sigma; no gradient where the floor holds.
template <typename T>
void sigma_eff_backward(UncertaintyMode mode, const Tensor4<T>& tgt_sigma, const Tensor4<T>* warped_sigma,
                        const Tensor4<T>& sigma_eff, const Tensor4<T>& d_sigma_eff, Tensor4<T>* d_tgt_sigma,
                        Tensor4<T>* d_warped_sigma, T floor = T(0)) {
  for (Index i = 0; i < tgt_sigma.size(); ++i) {
    const T g = d_sigma_eff.data()[i];
    if (mode == UncertaintyMode::single) {
      if (d_tgt_sigma && !(tgt_sigma.data()[i] < floor)) d_tgt_sigma->data()[i] += g;
      continue;
    }
    // forward: σ = sqrt(Σ_t² + Σ̃²) → ∂σ/∂Σ_t = Σ_t/σ, ∂σ/∂Σ̃ = Σ̃/σ
    const T a = tgt_sigma.data()[i], b = warped_sigma->data()[i];
    const T s = std::sqrt(a * a + b * b);
    if (s < floor) continue;  // forward: σ = floor, a constant
    if (d_tgt_sigma) d_tgt_sigma->data()[i] += g * a / s;
    if (d_warped_sigma) d_warped_sigma->data()[i] += g * b / s;
  }
}

/// Laplace negative log-likelihood per channel: out = r/σ + log σ, σ [B,1,H,W] broadcast over C.
template <typename T>
void laplace_nll_forward(const Tensor4<T>& r, const Tensor4<T>& sigma, Tensor4<T>& out) {
  const Index B = r.dimension(0), C = r.dimension(1), H = r.dimension(2), W = r.dimension(3);
  check_shape<T, 4>(sigma, {B, 1, H, W}, "laplace_nll: sigma");
  ensure_shape(out, dims_of(r));
  const Index plane = H * W;
  parallel_for(B * C, [&](int64_t bc) {
    const Index b = bc / C, c = bc % C;
    const T* rp = &r(b, c, 0, 0);
    const T* sp = &sigma(b, 0, 0, 0);
    T* op = &out(b, c, 0, 0);
    for (Index i = 0; i < plane; ++i) op[i] = rp[i] / sp[i] + std::log(sp[i]);
  });
}

/// Accumulates ∂L/∂r and ∂L/∂σ (σ's gradient summed over the channels it was broadcast to).
template <typename T>
void laplace_nll_backward(const Tensor4<T>& r, const Tensor4<T>& sigma, const Tensor4<T>& d_out, Tensor4<T>* d_r,
                          Tensor4<T>* d_sigma) {
  const Index B = r.dimension(0), C = r.dimension(1), plane = r.dimension(2) * r.dimension(3);
  // Chunks of one image's pixels, channels inside: σ's gradient sums over channels without races.
  for (Index b = 0; b < B; ++b)
    parallel_range(plane, [&](Index i0, Index i1) {
      for (Index c = 0; c < C; ++c) {
        const T* rp = &r(b, c, 0, 0);
        const T* sp = &sigma(b, 0, 0, 0);
        const T* gp = &d_out(b, c, 0, 0);
        T* dr = d_r ? &(*d_r)(b, c, 0, 0) : nullptr;
        T* ds = d_sigma ? &(*d_sigma)(b, 0, 0, 0) : nullptr;
        for (Index i = i0; i < i1; ++i) {
          // forward: r/σ + log σ → ∂/∂r = 1/σ, ∂/∂σ = 1/σ − r/σ²
          if (dr) dr[i] += gp[i] / sp[i];
          if (ds) ds[i] += gp[i] * (T(1) / sp[i] - rp[i] / (sp[i] * sp[i]));
        }
      }
    });
}

}  // namespace coprou
