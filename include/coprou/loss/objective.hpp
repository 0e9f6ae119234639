// The full objective (SPEC §3.10–3.12): for every reference k both directions,
//   photometric = Σ_k (L_P(t←k, pose_k) + L_P(k←t, pose_inv_k)),  geometry likewise,
//   smoothness  = s(D_t, I_t) + Σ_k s(D_k, I_k),
//   total       = w_p·photometric + w_s·smoothness + w_g·geometry.
// Terms are summed in the released order: (k=0 fwd, k=0 bwd), (k=1 fwd, k=1 bwd), …
//
//   coprou::Objective<double> objective(coprou::LossConfig::preset_config("coprou-official"));
//   coprou::LossValues v = objective.forward(inputs);   // inputs must outlive backward()
//   objective.backward(grads);                           // accumulates d total / d input
#pragma once

#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/loss/config.hpp"
#include "coprou/loss/pairwise.hpp"
#include "coprou/loss/smoothness.hpp"

namespace coprou {

template <typename T>
struct ObjectiveInputs {
  const Tensor4<T>* tgt_img = nullptr;     ///< [B,3,H,W]
  const Tensor3<T>* intrinsics = nullptr;  ///< [B,3,3]
  const Tensor4<T>* tgt_depth = nullptr;   ///< [B,1,H,W]
  const Tensor4<T>* tgt_sigma = nullptr;   ///< [B,1,H,W]; may be null without uncertainty
  std::vector<const Tensor4<T>*> ref_imgs, ref_depths, ref_sigmas;  ///< one per reference k
  std::vector<const Tensor2<T>*> poses, poses_inv;                  ///< [B,6] t→k and k→t
};

/// Where backward accumulates d total / d input; null entries (or empty vectors) are skipped.
template <typename T>
struct ObjectiveGrads {
  Tensor4<T>* tgt_depth = nullptr;
  Tensor4<T>* tgt_sigma = nullptr;
  std::vector<Tensor4<T>*> ref_depths, ref_sigmas;
  std::vector<Tensor2<T>*> poses, poses_inv;
};

struct TermReport {
  int ref = 0;
  bool forward = true;  ///< t ← k (true) or k ← t
  PairwiseStats stats;
};

struct LossValues {
  double photometric = 0, geometry = 0, smoothness = 0, total = 0;
  std::vector<TermReport> terms;
  std::vector<double> smoothness_terms;  ///< target first, then each reference
};

template <typename T>
class Objective {
 public:
  explicit Objective(LossConfig config) : cfg_(std::move(config)) {}
  const LossConfig& config() const { return cfg_; }

  LossValues forward(const ObjectiveInputs<T>& in) {
    validate(in);
    in_ = in;
    const size_t K = in.ref_imgs.size();
    terms_.resize(2 * K);
    term_inputs_.resize(2 * K);
    smooth_.resize(K + 1);
    LossValues v;
    for (size_t k = 0; k < K; ++k) {
      for (int dir = 0; dir < 2; ++dir) {
        PairwiseInputs<T>& p = term_inputs_[2 * k + dir];
        const bool fwd = dir == 0;
        p.tgt_img = fwd ? in.tgt_img : in.ref_imgs[k];
        p.ref_img = fwd ? in.ref_imgs[k] : in.tgt_img;
        p.tgt_depth = fwd ? in.tgt_depth : in.ref_depths[k];
        p.ref_depth = fwd ? in.ref_depths[k] : in.tgt_depth;
        p.tgt_sigma = fwd ? in.tgt_sigma : sigma_at(in, k);
        p.ref_sigma = fwd ? sigma_at(in, k) : in.tgt_sigma;
        p.pose = fwd ? in.poses[k] : in.poses_inv[k];
        p.intrinsics = in.intrinsics;
        TermReport t;
        t.ref = static_cast<int>(k);
        t.forward = fwd;
        t.stats = terms_[2 * k + dir].forward(cfg_, p);
        v.photometric += t.stats.photometric;
        v.geometry += t.stats.geometry;
        v.terms.push_back(t);
      }
    }
    v.smoothness_terms.push_back(smoothness_forward(*in.tgt_depth, *in.tgt_img, smooth_[0], cfg_.smooth_eps));
    for (size_t k = 0; k < K; ++k)
      v.smoothness_terms.push_back(smoothness_forward(*in.ref_depths[k], *in.ref_imgs[k], smooth_[k + 1], cfg_.smooth_eps));
    for (double s : v.smoothness_terms) v.smoothness += s;
    v.total = cfg_.w_photo * v.photometric + cfg_.w_smooth * v.smoothness + cfg_.w_geo * v.geometry;
    return v;
  }

  /// Accumulates d_total · ∂total/∂input into `g` (the forward's inputs must still be alive).
  void backward(const ObjectiveGrads<T>& g, double d_total = 1.0) {
    const size_t K = in_.ref_imgs.size();
    check(!terms_.empty() || K == 0, "Objective::backward called before forward");
    for (size_t k = 0; k < K; ++k)
      for (int dir = 0; dir < 2; ++dir) {
        const bool fwd = dir == 0;
        PairwiseGrads<T> pg;
        pg.tgt_depth = fwd ? g.tgt_depth : at(g.ref_depths, k);
        pg.ref_depth = fwd ? at(g.ref_depths, k) : g.tgt_depth;
        pg.tgt_sigma = fwd ? g.tgt_sigma : at(g.ref_sigmas, k);
        pg.ref_sigma = fwd ? at(g.ref_sigmas, k) : g.tgt_sigma;
        pg.pose = fwd ? at(g.poses, k) : at(g.poses_inv, k);
        if (!cfg_.uses_sigma()) pg.tgt_sigma = pg.ref_sigma = nullptr;
        terms_[2 * k + dir].backward(cfg_, term_inputs_[2 * k + dir], d_total * cfg_.w_photo, d_total * cfg_.w_geo, pg);
      }
    const double ds = d_total * cfg_.w_smooth;
    if (g.tgt_depth) smoothness_backward(*in_.tgt_depth, smooth_[0], ds, *g.tgt_depth, cfg_.smooth_eps);
    for (size_t k = 0; k < K; ++k)
      if (Tensor4<T>* d = at(g.ref_depths, k)) smoothness_backward(*in_.ref_depths[k], smooth_[k + 1], ds, *d, cfg_.smooth_eps);
  }

  const PairwiseTerm<T>& term(size_t i) const { return terms_.at(i); }

  /// Holds the stop-gradient weights of every term at their current values (call after a
  /// forward); later forwards reuse them. For finite-difference checks of whole presets.
  void freeze_constant_weights() {
    for (auto& t : terms_) t.freeze();
  }
  void unfreeze_constant_weights() {
    for (auto& t : terms_) t.unfreeze();
  }

 private:
  template <typename P>
  static P* at(const std::vector<P*>& v, size_t k) {
    return k < v.size() ? v[k] : nullptr;
  }
  static const Tensor4<T>* sigma_at(const ObjectiveInputs<T>& in, size_t k) {
    return k < in.ref_sigmas.size() ? in.ref_sigmas[k] : nullptr;
  }

  void validate(const ObjectiveInputs<T>& in) const {
    check(in.tgt_img && in.tgt_depth && in.intrinsics, "loss: tgt_img, tgt_depth and intrinsics are required");
    const Index B = in.tgt_img->dimension(0), H = in.tgt_img->dimension(2), W = in.tgt_img->dimension(3);
    check_shape<T, 4>(*in.tgt_img, {B, 3, H, W}, "tgt_img");
    check_shape<T, 4>(*in.tgt_depth, {B, 1, H, W}, "tgt_depth");
    check_shape<T, 3>(*in.intrinsics, {B, 3, 3}, "intrinsics");
    const size_t K = in.ref_imgs.size();
    check(K > 0, "loss: at least one reference image (ref_img_0) is needed");
    check(in.ref_depths.size() == K && in.poses.size() == K && in.poses_inv.size() == K,
          "loss: every reference k needs ref_img_k, ref_depth_k, pose_k and pose_inv_k");
    for (size_t k = 0; k < K; ++k) {
      const std::string s = std::to_string(k);
      check(in.ref_imgs[k] && in.ref_depths[k] && in.poses[k] && in.poses_inv[k], "loss: reference ", k, " is incomplete");
      check_shape<T, 4>(*in.ref_imgs[k], {B, 3, H, W}, "ref_img_" + s);
      check_shape<T, 4>(*in.ref_depths[k], {B, 1, H, W}, "ref_depth_" + s);
      check_shape<T, 2>(*in.poses[k], {B, 6}, "pose_" + s);
      check_shape<T, 2>(*in.poses_inv[k], {B, 6}, "pose_inv_" + s);
    }
    if (cfg_.uses_sigma()) {
      check(in.tgt_sigma != nullptr, "loss: preset '", cfg_.preset, "' needs tgt_sigma");
      check_shape<T, 4>(*in.tgt_sigma, {B, 1, H, W}, "tgt_sigma");
      check(in.ref_sigmas.size() == K, "loss: preset '", cfg_.preset, "' needs ref_sigma_k for every reference");
      for (size_t k = 0; k < K; ++k) {
        check(in.ref_sigmas[k] != nullptr, "loss: ref_sigma_", k, " is missing");
        check_shape<T, 4>(*in.ref_sigmas[k], {B, 1, H, W}, "ref_sigma_" + std::to_string(k));
      }
    }
  }

  LossConfig cfg_;
  ObjectiveInputs<T> in_;
  std::vector<PairwiseTerm<T>> terms_;
  std::vector<PairwiseInputs<T>> term_inputs_;
  std::vector<SmoothnessCache<T>> smooth_;
};

}  // namespace coprou
