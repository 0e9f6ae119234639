// The full objective (SPEC §3.10–3.12): for every reference k both directions,
//   photometric = Σ_k (L_P(t←k, pose_k) + L_P(k←t, pose_inv_k)),  geometry likewise,
//   smoothness  = s(D_t, I_t) + Σ_k s(D_k, I_k),
//   total       = w_p·photometric + w_s·smoothness + w_g·geometry.
// Terms are summed in the released order: (k=0 fwd, k=0 bwd), (k=1 fwd, k=1 bwd), …
// With `scales` = S > 1 the same objective also runs on S − 1 coarser levels of an image pyramid
// (loss/pyramid.hpp) and every value is the mean over the levels; the terms and smoothness
// reported in LossValues are those of the finest level.
// Threads: the pairwise terms of a level run one per thread (each with serial inner loops), and
// in backward each term writes gradients of its own that are then added to the caller's term by
// term in a fixed order, so the values do not depend on the thread count.
//
//   coprou::Objective<double> objective(coprou::LossConfig::preset_config("coprou-official"));
//   coprou::LossValues v = objective.forward(inputs);   // inputs must outlive backward()
//   objective.backward(grads);                           // accumulates d total / d input
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/loss/config.hpp"
#include "coprou/loss/pairwise.hpp"
#include "coprou/loss/pyramid.hpp"
#include "coprou/loss/smoothness.hpp"

namespace coprou {

template <typename T>
struct ObjectiveInputs {
  const Tensor4<T>* tgt_img = nullptr;                              ///< [B,3,H,W]
  const Tensor3<T>* intrinsics = nullptr;                           ///< [B,3,3]
  const Tensor4<T>* tgt_depth = nullptr;                            ///< [B,1,H,W]
  const Tensor4<T>* tgt_sigma = nullptr;                            ///< [B,1,H,W]; may be null without uncertainty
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

/// Wall-clock milliseconds of the objective's phases, added to by every forward and backward of
/// an objective that was given this struct (`Objective::set_phase_times`; every pyramid level
/// adds into the same one, the 2×2 downsampling between levels is in no phase). For the roofline
/// table of bench/README.md: `coprou-bench loss --phases 1`.
struct ObjectivePhaseTimes {
  double terms_forward = 0;        ///< the pairwise terms' forward (one term per thread)
  double smoothness_forward = 0;   ///< the smoothness of every frame
  double terms_backward = 0;       ///< the terms' backward into their own zeroed gradients
  double terms_forward_backward = 0;  ///< forward_backward: the terms' forward and backward at once
  double gradient_sum = 0;         ///< those gradients added to the caller's, term by term
  double smoothness_backward = 0;  ///< the smoothness backward
};

/// A user term's value (summed over the pairs) and the weight it joined `total` with.
struct CustomTermValue {
  std::string name;
  double value = 0, weight = 0;
};

struct LossValues {
  double photometric = 0, geometry = 0, smoothness = 0, total = 0;
  std::vector<TermReport> terms;
  std::vector<double> smoothness_terms;  ///< target first, then each reference
  std::vector<CustomTermValue> custom;   ///< the terms added with Objective::add_term, in order
};

/// What a user term sees of one pair, after the objective's own forward of that pair: the pair's
/// inputs (images, depths, Σ, pose, K) and what the built-in term computed from them (`term->warp`
/// with its valid mask, `warped_img`, `warped_depth`, `sigma_eff`, the auto-mask `mask`, ...).
template <typename T>
struct PairView {
  size_t index = 0;     ///< 2k: reference k forward (t ← k); 2k + 1: reference k backward (k ← t)
  int ref = 0;          ///< k
  bool forward = true;  ///< index is even
  const PairwiseInputs<T>* inputs = nullptr;
  const PairwiseTerm<T>* term = nullptr;
  const LossConfig* config = nullptr;
};

/// A user's own loss term (docs/adding-a-loss-term.md), joined to an objective with
/// `Objective::add_term(term, weight)`. The objective calls it on every pair in pair order, one
/// pair at a time, at the full-resolution level (not on the coarser pyramid levels); its values
/// summed over the pairs join `total` with the weight.
template <typename T>
class ObjectiveTerm {
 public:
  virtual ~ObjectiveTerm() = default;
  virtual std::string name() const = 0;
  /// The term's value on one pair; keep what backward needs (per `pair.index`).
  virtual double forward(const PairView<T>& pair) = 0;
  /// Accumulates d_value · ∂value/∂(the pair's depths, Σ, pose) into `g` (null entries are not
  /// wanted). The pair's warp is still alive: `sample_backward` and `warp_backward` reach the
  /// depth and the pose from it.
  virtual void backward(const PairView<T>& pair, double d_value, const PairwiseGrads<T>& g) = 0;
};

template <typename T>
class Objective {
 public:
  explicit Objective(LossConfig config) : cfg_(std::move(config)) {
    check(cfg_.scales >= 1, "loss: scales must be at least 1");
  }
  const LossConfig& config() const { return cfg_; }
  /// Times each phase into `times` (null: off, the default) from the next forward on.
  void set_phase_times(ObjectivePhaseTimes* times) {
    times_ = times;
    if (coarser_) coarser_->set_phase_times(times);
  }

  LossValues forward(const ObjectiveInputs<T>& in) {
    LossValues v = forward_level(in);
    if (cfg_.scales == 1) {
      forward_custom(v);
      return v;
    }
    build_coarser_level(in);
    mean_over_levels(v, coarser_->forward(coarser_data_.inputs));
    forward_custom(v);
    return v;
  }

  /// Adds a user term: total += weight · Σ_pairs term(pair). Kept across forwards.
  void add_term(std::shared_ptr<ObjectiveTerm<T>> term, double weight = 1.0) {
    check(term != nullptr, "Objective::add_term: null term");
    custom_.push_back({std::move(term), weight});
  }

  /// Accumulates d_total · ∂total/∂input into `g` (the forward's inputs must still be alive).
  void backward(const ObjectiveGrads<T>& g, double d_total = 1.0) {
    const double S = cfg_.scales;
    for (const Custom& c : custom_)
      for (size_t i = 0; i < terms_.size(); ++i) c.term->backward(view(i), d_total * c.weight, pair_grads(g, i));
    backward_level(g, d_total / S);
    if (cfg_.scales == 1) return;
    const ObjectiveGrads<T> cg = coarser_grads(g);
    coarser_->backward(cg, d_total * (S - 1.0) / S);
    coarser_to_finer(cg, g);
  }

  /// forward(in), then backward(g, d_total): the same values, and the same gradients up to float
  /// rounding (the masked means' 1/count is applied after the sums, not before). The fused
  /// terms (loss/fused.hpp) run their forward and backward in one pass over the rows, each row's
  /// state computed once; with user terms (add_term) or `fused` off it is forward, then backward.
  /// What the trainer's step (train::TrainStep::run) calls.
  LossValues forward_backward(const ObjectiveInputs<T>& in, const ObjectiveGrads<T>& g, double d_total = 1.0) {
    if (!custom_.empty() || !cfg_.fused) {
      LossValues v = forward(in);
      backward(g, d_total);
      return v;
    }
    const double S = cfg_.scales;
    LossValues v = forward_level(in, &g, d_total / S);
    if (cfg_.scales == 1) return v;
    build_coarser_level(in);
    const ObjectiveGrads<T> cg = coarser_grads(g);
    const LossValues c = coarser_->forward_backward(coarser_data_.inputs, cg, d_total * (S - 1.0) / S);
    coarser_to_finer(cg, g);
    mean_over_levels(v, c);
    return v;
  }

 private:
  /// The next coarser level: its downsampled inputs and its gradients (owned, reused).
  struct CoarserLevel {
    Tensor4<T> tgt_img, tgt_depth, tgt_sigma, d_tgt_depth, d_tgt_sigma;
    Tensor3<T> K;
    std::vector<Tensor4<T>> ref_img, ref_depth, ref_sigma, d_ref_depth, d_ref_sigma;
    ObjectiveInputs<T> inputs;
  };

  /// v (this level's values) becomes the mean over all levels; c is already the mean over the
  /// S − 1 coarser ones.
  void mean_over_levels(LossValues& v, const LossValues& c) const {
    const double S = cfg_.scales, wf = 1.0 / S, wc = (S - 1.0) / S;
    v.photometric = wf * v.photometric + wc * c.photometric;
    v.geometry = wf * v.geometry + wc * c.geometry;
    v.smoothness = wf * v.smoothness + wc * c.smoothness;
    v.total = wf * v.total + wc * c.total;
  }

  /// The coarser level's gradients (zeroed, owned) for the maps of g that are wanted.
  ObjectiveGrads<T> coarser_grads(const ObjectiveGrads<T>& g) {
    CoarserLevel& c = coarser_data_;
    ObjectiveGrads<T> cg;
    auto zero_like = [](Tensor4<T>& d, const Tensor4<T>& like) { resize_zero(d, dims_of(like)); };
    const size_t K = in_.ref_imgs.size();
    if (g.tgt_depth) zero_like(c.d_tgt_depth, c.tgt_depth), cg.tgt_depth = &c.d_tgt_depth;
    if (g.tgt_sigma && cfg_.uses_sigma()) zero_like(c.d_tgt_sigma, c.tgt_sigma), cg.tgt_sigma = &c.d_tgt_sigma;
    c.d_ref_depth.resize(K);
    c.d_ref_sigma.resize(K);
    for (size_t k = 0; k < K; ++k) {
      Tensor4<T>* dd = at(g.ref_depths, k);
      Tensor4<T>* ds = cfg_.uses_sigma() ? at(g.ref_sigmas, k) : nullptr;
      if (dd) zero_like(c.d_ref_depth[k], c.ref_depth[k]);
      if (ds) zero_like(c.d_ref_sigma[k], c.ref_sigma[k]);
      cg.ref_depths.push_back(dd ? &c.d_ref_depth[k] : nullptr);
      cg.ref_sigmas.push_back(ds ? &c.d_ref_sigma[k] : nullptr);
      cg.poses.push_back(at(g.poses, k));  // poses are shared by every level
      cg.poses_inv.push_back(at(g.poses_inv, k));
    }
    return cg;
  }

  /// The coarser level's gradients w.r.t. its (downsampled) maps, back through the 2×2 means.
  void coarser_to_finer(const ObjectiveGrads<T>& cg, const ObjectiveGrads<T>& g) {
    const CoarserLevel& c = coarser_data_;
    if (cg.tgt_depth) area_downsample2_backward(c.d_tgt_depth, *g.tgt_depth);
    if (cg.tgt_sigma) area_downsample2_backward(c.d_tgt_sigma, *g.tgt_sigma);
    for (size_t k = 0; k < cg.ref_depths.size(); ++k) {
      if (cg.ref_depths[k]) area_downsample2_backward(c.d_ref_depth[k], *g.ref_depths[k]);
      if (cg.ref_sigmas[k]) area_downsample2_backward(c.d_ref_sigma[k], *g.ref_sigmas[k]);
    }
  }

  void build_coarser_level(const ObjectiveInputs<T>& in) {
    if (!coarser_) {
      LossConfig c = cfg_;
      c.scales = cfg_.scales - 1;
      coarser_.reset(new Objective<T>(c));
      coarser_->set_phase_times(times_);
    }
    CoarserLevel& c = coarser_data_;
    const size_t K = in.ref_imgs.size();
    area_downsample2_forward(*in.tgt_img, c.tgt_img);
    area_downsample2_forward(*in.tgt_depth, c.tgt_depth);
    pyramid_intrinsics(*in.intrinsics, c.K);
    c.ref_img.resize(K);
    c.ref_depth.resize(K);
    c.ref_sigma.resize(K);
    c.inputs = ObjectiveInputs<T>();
    c.inputs.tgt_img = &c.tgt_img;
    c.inputs.tgt_depth = &c.tgt_depth;
    c.inputs.intrinsics = &c.K;
    if (in.tgt_sigma) {
      area_downsample2_forward(*in.tgt_sigma, c.tgt_sigma);
      c.inputs.tgt_sigma = &c.tgt_sigma;
    }
    for (size_t k = 0; k < K; ++k) {
      area_downsample2_forward(*in.ref_imgs[k], c.ref_img[k]);
      area_downsample2_forward(*in.ref_depths[k], c.ref_depth[k]);
      c.inputs.ref_imgs.push_back(&c.ref_img[k]);
      c.inputs.ref_depths.push_back(&c.ref_depth[k]);
      if (k < in.ref_sigmas.size() && in.ref_sigmas[k]) {
        area_downsample2_forward(*in.ref_sigmas[k], c.ref_sigma[k]);
        c.inputs.ref_sigmas.push_back(&c.ref_sigma[k]);
      }
      c.inputs.poses.push_back(in.poses[k]);
      c.inputs.poses_inv.push_back(in.poses_inv[k]);
    }
  }

  /// This level's forward; with g, also its backward(g, d_level) (forward_backward: each fused
  /// term's forward and backward in one pass).
  LossValues forward_level(const ObjectiveInputs<T>& in, const ObjectiveGrads<T>* g = nullptr, double d_level = 0) {
    validate(in);
    in_ = in;
    const size_t K = in.ref_imgs.size();
    terms_.resize(2 * K);
    term_inputs_.resize(2 * K);
    smooth_.resize(K + 1);
    LossValues v;
    for (size_t k = 0; k < K; ++k)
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
      }
    // The terms are independent: one per thread (their inner loops then run serially, with the
    // same fixed-order sums, so the values do not depend on the thread count).
    std::vector<PairwiseStats> stats(2 * K);
    const bool fused = custom_.empty();  // user terms read the op-by-op term's maps
    Stopwatch clock(times_);
    if (g) {
      const std::vector<PairwiseGrads<T>> dest = destinations(*g);
      std::vector<double> scale(2 * K, 1.0);
      parallel_for(static_cast<int64_t>(2 * K), [&](int64_t i) {
        const size_t j = size_t(i);
        stats[j] = terms_[j].forward_backward(cfg_, term_inputs_[j], d_level * cfg_.w_photo, d_level * cfg_.w_geo,
                                              own_grads(j, dest[j], false), fused, scale[j]);
      });
      clock.lap(&ObjectivePhaseTimes::terms_forward_backward);
      add_term_grads(dest, scale);
      clock.lap(&ObjectivePhaseTimes::gradient_sum);
    } else {
      parallel_for(static_cast<int64_t>(2 * K), [&](int64_t i) {
        stats[size_t(i)] = terms_[size_t(i)].forward(cfg_, term_inputs_[size_t(i)], fused);
      });
      clock.lap(&ObjectivePhaseTimes::terms_forward);
    }
    for (size_t i = 0; i < 2 * K; ++i) {
      TermReport t;
      t.ref = static_cast<int>(i / 2);
      t.forward = i % 2 == 0;
      t.stats = stats[i];
      v.photometric += t.stats.photometric;
      v.geometry += t.stats.geometry;
      v.terms.push_back(t);
    }
    v.smoothness_terms.push_back(smoothness_forward(*in.tgt_depth, *in.tgt_img, smooth_[0], cfg_.smooth_eps));
    for (size_t k = 0; k < K; ++k)
      v.smoothness_terms.push_back(
          smoothness_forward(*in.ref_depths[k], *in.ref_imgs[k], smooth_[k + 1], cfg_.smooth_eps));
    clock.lap(&ObjectivePhaseTimes::smoothness_forward);
    for (double s : v.smoothness_terms) v.smoothness += s;
    v.total = cfg_.w_photo * v.photometric + cfg_.w_smooth * v.smoothness + cfg_.w_geo * v.geometry;
    if (g) smoothness_backward_all(*g, d_level);
    return v;
  }

  void backward_level(const ObjectiveGrads<T>& g, double d_total) {
    const size_t K = in_.ref_imgs.size();
    check(!terms_.empty() || K == 0, "Objective::backward called before forward");
    const std::vector<PairwiseGrads<T>> dest = destinations(g);
    Stopwatch clock(times_);
    parallel_for(static_cast<int64_t>(2 * K), [&](int64_t i) {
      const size_t j = size_t(i);
      terms_[j].backward(cfg_, term_inputs_[j], d_total * cfg_.w_photo, d_total * cfg_.w_geo, own_grads(j, dest[j]));
    });
    clock.lap(&ObjectivePhaseTimes::terms_backward);
    add_term_grads(dest, std::vector<double>(2 * K, 1.0));
    clock.lap(&ObjectivePhaseTimes::gradient_sum);
    smoothness_backward_all(g, d_total);
  }

  /// Where each term's gradients go in g (the Σ maps only where the preset has Σ). Each term
  /// first writes gradients of its own (one term per thread), then add_term_grads adds them to g
  /// term by term in a fixed order: the same sums whatever the thread count.
  std::vector<PairwiseGrads<T>> destinations(const ObjectiveGrads<T>& g) {
    const size_t n = terms_.size();
    std::vector<PairwiseGrads<T>> dest(n);
    term_grads_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      dest[i] = pair_grads(g, i);
      if (!cfg_.uses_sigma()) dest[i].tgt_sigma = dest[i].ref_sigma = nullptr;
    }
    return dest;
  }

  /// Term i's own gradients for the maps `to` wants, zeroed (the target maps only with
  /// `zero_targets`: PairwiseTerm::forward_backward overwrites them).
  PairwiseGrads<T> own_grads(size_t i, const PairwiseGrads<T>& to, bool zero_targets = true) {
    TermGrads& own = term_grads_[i];
    PairwiseGrads<T> pg;
    auto bind4 = [](Tensor4<T>* target, Tensor4<T>& mine, bool zero) -> Tensor4<T>* {
      if (!target) return nullptr;
      if (zero)
        resize_zero(mine, dims_of(*target));
      else
        ensure_shape(mine, dims_of(*target));
      return &mine;
    };
    pg.tgt_depth = bind4(to.tgt_depth, own.tgt_depth, zero_targets);
    pg.ref_depth = bind4(to.ref_depth, own.ref_depth, true);
    pg.tgt_sigma = bind4(to.tgt_sigma, own.tgt_sigma, zero_targets);
    pg.ref_sigma = bind4(to.ref_sigma, own.ref_sigma, true);
    if (to.pose) {
      resize_zero(own.pose, dims_of(*to.pose));
      pg.pose = &own.pose;
    }
    return pg;
  }

  /// dest[i] += scale[i] · term i's own gradients, for i in order (nothing where the scale is 0:
  /// a term whose means were not taken has no gradient, even where its own maps hold a NaN).
  void add_term_grads(const std::vector<PairwiseGrads<T>>& dest, const std::vector<double>& scale) {
    for (size_t i = 0; i < dest.size(); ++i) {
      if (scale[i] == 0.0) continue;
      const TermGrads& own = term_grads_[i];
      const T s = static_cast<T>(scale[i]);
      auto add = [s](const Tensor4<T>& from, Tensor4<T>* to) {
        if (!to) return;
        const T* a = from.data();
        T* b = to->data();
        parallel_range(to->size(), [&](int64_t lo, int64_t hi) {
          for (int64_t j = lo; j < hi; ++j) b[j] += s * a[j];
        });
      };
      add(own.tgt_depth, dest[i].tgt_depth);
      add(own.ref_depth, dest[i].ref_depth);
      add(own.tgt_sigma, dest[i].tgt_sigma);
      add(own.ref_sigma, dest[i].ref_sigma);
      if (dest[i].pose)
        for (Index j = 0; j < own.pose.size(); ++j) dest[i].pose->data()[j] += s * own.pose.data()[j];
    }
  }

  void smoothness_backward_all(const ObjectiveGrads<T>& g, double d_level) {
    Stopwatch clock(times_);
    const double ds = d_level * cfg_.w_smooth;
    const size_t K = in_.ref_imgs.size();
    if (g.tgt_depth) smoothness_backward(*in_.tgt_depth, smooth_[0], ds, *g.tgt_depth, cfg_.smooth_eps);
    for (size_t k = 0; k < K; ++k)
      if (Tensor4<T>* d = at(g.ref_depths, k))
        smoothness_backward(*in_.ref_depths[k], smooth_[k + 1], ds, *d, cfg_.smooth_eps);
    clock.lap(&ObjectivePhaseTimes::smoothness_backward);
  }

 public:
  const PairwiseTerm<T>& term(size_t i) const { return terms_.at(i); }

  /// Holds the stop-gradient weights of every term at their current values (call after a
  /// forward); later forwards reuse them. For finite-difference checks of whole presets.
  void freeze_constant_weights() {
    for (auto& t : terms_) t.freeze();
    if (coarser_) coarser_->freeze_constant_weights();
  }
  void unfreeze_constant_weights() {
    for (auto& t : terms_) t.unfreeze();
    if (coarser_) coarser_->unfreeze_constant_weights();
  }

 private:
  /// The gradient destinations of pair i (2k: t ← k, 2k + 1: k ← t) within the objective's.
  static PairwiseGrads<T> pair_grads(const ObjectiveGrads<T>& g, size_t i) {
    const size_t k = i / 2;
    const bool fwd = i % 2 == 0;
    PairwiseGrads<T> pg;
    pg.tgt_depth = fwd ? g.tgt_depth : at(g.ref_depths, k);
    pg.ref_depth = fwd ? at(g.ref_depths, k) : g.tgt_depth;
    pg.tgt_sigma = fwd ? g.tgt_sigma : at(g.ref_sigmas, k);
    pg.ref_sigma = fwd ? at(g.ref_sigmas, k) : g.tgt_sigma;
    pg.pose = fwd ? at(g.poses, k) : at(g.poses_inv, k);
    return pg;
  }
  PairView<T> view(size_t i) const {
    PairView<T> p;
    p.index = i;
    p.ref = static_cast<int>(i / 2);
    p.forward = i % 2 == 0;
    p.inputs = &term_inputs_[i];
    p.term = &terms_[i];
    p.config = &cfg_;
    return p;
  }
  void forward_custom(LossValues& v) {
    for (const Custom& c : custom_) {
      double sum = 0;
      for (size_t i = 0; i < terms_.size(); ++i) sum += c.term->forward(view(i));
      v.custom.push_back({c.term->name(), sum, c.weight});
      v.total += c.weight * sum;
    }
  }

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
      check(in.ref_imgs[k] && in.ref_depths[k] && in.poses[k] && in.poses_inv[k], "loss: reference ", k,
            " is incomplete");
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

  /// Adds the milliseconds since the last lap to a phase of `times` (nothing when it is null).
  class Stopwatch {
   public:
    explicit Stopwatch(ObjectivePhaseTimes* times) : times_(times) {
      if (times_) t0_ = std::chrono::steady_clock::now();
    }
    void lap(double ObjectivePhaseTimes::*phase) {
      if (!times_) return;
      const auto t1 = std::chrono::steady_clock::now();
      times_->*phase += std::chrono::duration<double, std::milli>(t1 - t0_).count();
      t0_ = t1;
    }

   private:
    ObjectivePhaseTimes* times_;
    std::chrono::steady_clock::time_point t0_;
  };

  /// A term's own gradients in backward (summed into the caller's in a fixed order).
  struct TermGrads {
    Tensor4<T> tgt_depth, ref_depth, tgt_sigma, ref_sigma;
    Tensor2<T> pose;
  };

  LossConfig cfg_;
  ObjectiveInputs<T> in_;
  std::vector<PairwiseTerm<T>> terms_;
  std::vector<PairwiseInputs<T>> term_inputs_;
  std::vector<TermGrads> term_grads_;
  std::vector<SmoothnessCache<T>> smooth_;
  std::unique_ptr<Objective<T>> coarser_;  ///< the pyramid's next level (scales > 1)
  struct Custom {
    std::shared_ptr<ObjectiveTerm<T>> term;
    double weight;
  };
  std::vector<Custom> custom_;  ///< user terms (full-resolution level only)
  CoarserLevel coarser_data_;
  ObjectivePhaseTimes* times_ = nullptr;
};

}  // namespace coprou
