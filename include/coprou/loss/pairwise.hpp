// One pairwise term L(T ← S) (SPEC §3.1–3.9): the reference S warped into the target T with
// the target depth and the pose T→S, its photometric and geometry masked means.
//
//   Ĩ, D̃, Σ̃ = sample(I_S, D_S, Σ_S) at the warp;  Σ̃ ← clamp(Σ̃, 0, 1)
//   L1 = |I_T − Ĩ| (clamped in sc-depth);  r = 0.15·L1 + 0.85·ssim_loss(I_T, Ĩ)
//   diff = clamp(|Z − D̃|/(Z + D̃), 0, 1);  r ← r·(1 − diff) with the self-discovered mask
//   photometric map = r/σ_eff + log σ_eff  (r without uncertainty)
//   geometry map    = diff·(1 − σ_eff)[constant]  or  diff
//   M = auto-mask · valid;  photometric = masked_mean(photo map, M), geometry likewise.
// The caches live in the object, so one PairwiseTerm per term keeps each term's activations.
#pragma once

#include "coprou/geometry/warp.hpp"
#include "coprou/loss/config.hpp"
#include "coprou/loss/fused.hpp"
#include "coprou/loss/geometry.hpp"
#include "coprou/loss/masks.hpp"
#include "coprou/loss/photometric.hpp"
#include "coprou/loss/ssim.hpp"

namespace coprou {

template <typename T>
class PairwiseTerm {
 public:
  WarpCache<T> warp;
  Tensor4<T> warped_img, warped_depth, warped_sigma_raw, warped_sigma;  // Ĩ, D̃, Σ̃ before/after clamp
  Tensor4<T> l1, ssim_loss, r, r_weighted, sigma_eff, photo_map, diff, geo_weight, geo_map,
      mask;  // photo_map: with σ only
  SsimCache<T> ssim_cache;

  /// Gradient checks of a preset with a stop-gradient (SPEC §3): `freeze()` records the current
  /// constant weights — (1 − σ_eff) of the `sigma` geometry weighting and (1 − diff) of the
  /// `constant` self-discovered mask — and later forwards reuse them instead of recomputing, so
  /// a finite difference sees exactly the function whose gradient backward computes.
  /// After a fused forward, the op-by-op forward reruns first on the same inputs (their config
  /// and tensors must still be alive) so that the weights exist.
  void freeze() {
    if (fused_ && last_cfg_) forward(*last_cfg_, last_in_, false);
    frozen_geo_weight_ = geo_weight;
    frozen_self_weight_ = self_weight_;
    frozen_ = true;
  }
  void unfreeze() { frozen_ = false; }

  /// With `allow_fused` and `cfg.fused` (and not frozen) the term runs as the fused kernel of
  /// loss/fused.hpp: the same values and gradients, but of the maps above only `warp` (ix, iy,
  /// valid, computed_depth), `warped_img`, `warped_depth`, `warped_sigma_raw` and `mask` are
  /// filled. The objective allows it unless a user term needs the other maps.
  PairwiseStats forward(const LossConfig& cfg, const PairwiseInputs<T>& in, bool allow_fused = false) {
    fused_ = allow_fused && cfg.fused && !frozen_;
    last_cfg_ = &cfg;
    last_in_ = in;
    if (fused_) {
      stats_ = fused_kernel_.forward(cfg, in, fused_maps());
      return stats_;
    }
    const Tensor4<T>& I_T = *in.tgt_img;
    const Tensor4<T>& I_S = *in.ref_img;
    warp_forward(*in.tgt_depth, *in.pose, *in.intrinsics, cfg.warp, warp);
    sample_forward(I_S, warp, warped_img);
    sample_forward(*in.ref_depth, warp, warped_depth);
    const bool combined = cfg.uncertainty == UncertaintyMode::combined;
    if (combined) {
      sample_forward(*in.ref_sigma, warp, warped_sigma_raw);
      clamp_forward(warped_sigma_raw, static_cast<T>(cfg.sigma_min), static_cast<T>(cfg.sigma_max), warped_sigma);
    }
    if (cfg.with_ssim) ssim_forward(I_T, warped_img, cfg.ssim, ssim_cache, ssim_loss);
    residual_forward(I_T, warped_img, cfg.with_ssim ? &ssim_loss : nullptr, static_cast<T>(cfg.alpha), cfg.clamp_l1, l1,
                     r);
    auto_mask_forward(cfg.auto_mask, I_T, I_S, l1, warp.valid, mask);
    geometry_diff_forward(warp.computed_depth, warped_depth, diff);

    const Index B = I_T.dimension(0), C = I_T.dimension(1), plane = I_T.dimension(2) * I_T.dimension(3);
    ensure_shape(self_weight_, dims_of(diff));
    for (Index i = 0; i < diff.size(); ++i) self_weight_.data()[i] = T(1) - diff.data()[i];
    const bool freeze_self = frozen_ && cfg.self_mask == SelfMask::constant;
    self_weight_frozen_ = freeze_self;
    const Tensor4<T>& self_w = self_used_weight();
    ensure_shape(r_weighted, dims_of(r));
    parallel_for(B * C, [&](int64_t bc) {
      const Index b = bc / C, c = bc % C;
      const T* rp = &r(b, c, 0, 0);
      const T* wp = &self_w(b, 0, 0, 0);
      T* op = &r_weighted(b, c, 0, 0);
      for (Index i = 0; i < plane; ++i) op[i] = cfg.self_mask == SelfMask::off ? rp[i] : rp[i] * wp[i];
    });
    if (cfg.uses_sigma()) {
      sigma_eff_forward(cfg.uncertainty, *in.tgt_sigma, combined ? &warped_sigma : nullptr, sigma_eff,
                        static_cast<T>(cfg.sigma_eff_min));
      laplace_nll_forward(r_weighted, sigma_eff, photo_map);
    }
    const Tensor4<T>& photo = cfg.uses_sigma() ? photo_map : r_weighted;  // without σ the map is r itself
    const bool sigma_weight = cfg.geometry_weighting == GeometryWeighting::sigma && cfg.uses_sigma();
    if (frozen_ && sigma_weight)
      geo_weight = frozen_geo_weight_;
    else
      geometry_weight_forward(sigma_weight ? &sigma_eff : nullptr, diff, geo_weight);
    weighted_geometry_forward(diff, geo_weight, geo_map);

    PairwiseStats s;
    s.photo_mean = masked_mean_forward(photo, mask, cfg.masked_mean);
    s.geo_mean = masked_mean_forward(geo_map, mask, cfg.masked_mean);
    s.photometric = s.photo_mean.value;
    s.geometry = s.geo_mean.value;
    for (Index i = 0; i < warp.valid.size(); ++i) s.valid_inbounds += static_cast<double>(warp.valid.data()[i]);
    stats_ = s;
    return s;
  }

  /// forward and backward(d_photo, d_geo) in one call, into `g`: `scale` times what g then
  /// holds is what backward adds. g's reference maps and pose must be zero on entry; its target
  /// maps are overwritten. The fused kernel does both in one pass (FusedPairwise::
  /// forward_backward); the op-by-op path zeroes the target maps, runs forward, then backward.
  PairwiseStats forward_backward(const LossConfig& cfg, const PairwiseInputs<T>& in, double d_photo, double d_geo,
                                 const PairwiseGrads<T>& g, bool allow_fused, double& scale) {
    fused_ = allow_fused && cfg.fused && !frozen_;
    if (!fused_) {
      for (Tensor4<T>* t : {g.tgt_depth, g.tgt_sigma})
        if (t) t->setZero();
      forward(cfg, in, false);
      backward(cfg, in, d_photo, d_geo, g);
      scale = 1.0;
      return stats_;
    }
    last_cfg_ = &cfg;
    last_in_ = in;
    stats_ = fused_kernel_.forward_backward(cfg, in, fused_maps(), d_photo, d_geo, g, scale);
    return stats_;
  }

  /// Accumulates the gradients of d_photo·photometric + d_geo·geometry into `g`.
  void backward(const LossConfig& cfg, const PairwiseInputs<T>& in, double d_photo, double d_geo,
                const PairwiseGrads<T>& g) {
    if (fused_) {
      fused_kernel_.backward(cfg, in, fused_maps(), stats_, d_photo, d_geo, g);
      return;
    }
    const Tensor4<T>& I_T = *in.tgt_img;
    const auto img_dims = dims_of(I_T);
    const auto map_dims = dims_of(diff);
    const Index B = img_dims[0], C = img_dims[1], plane = img_dims[2] * img_dims[3];
    resize_zero(d_photo_map_, img_dims);
    resize_zero(d_geo_map_, map_dims);
    masked_mean_backward(mask, stats_.photo_mean, d_photo, d_photo_map_);
    masked_mean_backward(mask, stats_.geo_mean, d_geo, d_geo_map_);

    // photometric map → r_weighted (and σ_eff)
    if (cfg.uses_sigma()) {
      resize_zero(d_r_weighted_, img_dims);
      resize_zero(d_sigma_eff_, map_dims);
      laplace_nll_backward(r_weighted, sigma_eff, d_photo_map_, &d_r_weighted_, &d_sigma_eff_);
    }
    const Tensor4<T>& d_rw = cfg.uses_sigma() ? d_r_weighted_ : d_photo_map_;

    // r_weighted = r·(1 − diff) → r, and diff when the mask keeps its gradient
    resize_zero(d_diff_, map_dims);
    resize_zero(d_r_, img_dims);
    // Chunks of one image's pixels with the channels inside, so d_diff sums without races.
    for (Index b = 0; b < B; ++b)
      parallel_range(plane, [&](Index i0, Index i1) {
        for (Index c = 0; c < C; ++c) {
          const T* gp = &d_rw(b, c, 0, 0);
          const T* rp = &r(b, c, 0, 0);
          const T* wp = &self_used_weight()(b, 0, 0, 0);
          T* dr = &d_r_(b, c, 0, 0);
          T* dd = &d_diff_(b, 0, 0, 0);
          for (Index i = i0; i < i1; ++i) {
            if (cfg.self_mask == SelfMask::off) {
              dr[i] += gp[i];
            } else {
              dr[i] += gp[i] * wp[i];
              if (cfg.self_mask == SelfMask::with_gradient) dd[i] -= gp[i] * rp[i];
            }
          }
        }
      });
    weighted_geometry_backward(geo_weight, d_geo_map_, d_diff_);  // geometry map = diff · w, w constant

    const std::array<Index, 3> d3{warp.B, warp.H, warp.W};
    resize_zero(d_Z_, d3);
    resize_zero(d_ix_, d3);
    resize_zero(d_iy_, d3);
    resize_zero(d_warped_depth_, map_dims);
    geometry_diff_backward(warp.computed_depth, warped_depth, d_diff_, &d_Z_, &d_warped_depth_);

    const bool combined = cfg.uncertainty == UncertaintyMode::combined;
    if (cfg.uses_sigma()) {
      resize_zero(d_warped_sigma_, map_dims);
      sigma_eff_backward(cfg.uncertainty, *in.tgt_sigma, combined ? &warped_sigma : nullptr, sigma_eff, d_sigma_eff_,
                         g.tgt_sigma, combined ? &d_warped_sigma_ : nullptr, static_cast<T>(cfg.sigma_eff_min));
    }

    resize_zero(d_warped_img_, img_dims);
    if (cfg.with_ssim) resize_zero(d_ssim_, img_dims);
    residual_backward(I_T, warped_img, cfg.with_ssim, static_cast<T>(cfg.alpha), cfg.clamp_l1, d_r_, d_warped_img_,
                      cfg.with_ssim ? &d_ssim_ : nullptr);
    if (cfg.with_ssim)
      ssim_backward(I_T, warped_img, ssim_cache, d_ssim_, static_cast<Tensor4<T>*>(nullptr), &d_warped_img_);

    sample_backward(*in.ref_img, warp, d_warped_img_, static_cast<Tensor4<T>*>(nullptr), &d_ix_, &d_iy_);
    sample_backward(*in.ref_depth, warp, d_warped_depth_, g.ref_depth, &d_ix_, &d_iy_);
    if (combined) {
      resize_zero(d_warped_sigma_raw_, map_dims);
      clamp_backward(warped_sigma_raw, static_cast<T>(cfg.sigma_min), static_cast<T>(cfg.sigma_max), d_warped_sigma_,
                     d_warped_sigma_raw_);
      sample_backward(*in.ref_sigma, warp, d_warped_sigma_raw_, g.ref_sigma, &d_ix_, &d_iy_);
    }
    warp_backward(*in.tgt_depth, warp, &d_ix_, &d_iy_, &d_Z_, g.tgt_depth, g.pose);
  }

  const PairwiseStats& stats() const { return stats_; }
  /// Whether the last forward ran the fused kernel.
  bool fused() const { return fused_; }

 private:
  FusedMaps<T> fused_maps() { return {&warp, &warped_img, &warped_depth, &warped_sigma_raw, &mask}; }

  const Tensor4<T>& self_used_weight() const { return self_weight_frozen_ ? frozen_self_weight_ : self_weight_; }

  PairwiseStats stats_;
  bool frozen_ = false, self_weight_frozen_ = false, fused_ = false;
  FusedPairwise<T> fused_kernel_;
  const LossConfig* last_cfg_ = nullptr;
  PairwiseInputs<T> last_in_;
  Tensor4<T> self_weight_, frozen_geo_weight_, frozen_self_weight_;
  Tensor4<T> d_photo_map_, d_geo_map_, d_r_weighted_, d_sigma_eff_, d_diff_, d_r_, d_warped_depth_, d_warped_sigma_,
      d_warped_sigma_raw_, d_warped_img_, d_ssim_;
  Tensor3<T> d_Z_, d_ix_, d_iy_;
};

}  // namespace coprou
