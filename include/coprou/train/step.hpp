// One training step of CoProU-VO, in the release's call order (parity/train-step-s7 §5):
//   1. zero the gradients
//   2. DepthNet on the target, then on each reference (separate calls: separate BatchNorm
//      statistics); D = 1/(10·s + 0.01), Σ = the second sigmoid, head 0 only
//   3. for k: pose_k = PoseNet([I_t ; I_k]), pose_inv_k = PoseNet([I_k ; I_t])
//   4. the objective (any preset) on (I_t, I_k, K, D, Σ, poses)
//   5. backward: objective → d D, d Σ, d pose → both networks (gradients accumulate over calls)
//   6. the optimiser step (the caller's; `TrainStep::run` does 1–5)
// With the paper's DepthNet (Model = VitVoModel) step 2 runs the DPT head on the frozen backbone's
// features of each frame, which the caller gives (`StepInputs::features`: computed, or from the
// feature cache of train/vit_features.hpp); backward stops at the head.
// Every buffer is owned here and reused, so after the first step a step allocates nothing that
// scales with the image (the objective's small per-term vectors aside).
// Threads: with two or more OpenMP threads and `concurrent_networks` on, the DepthNet calls
// (2, and the DepthNet half of 5) run on one thread while the PoseNet calls run on another: the
// networks share no state, and each runs its calls in the serial order with serial inner loops,
// so the result does not depend on the thread count (1 thread runs the same code one network
// after the other). The objective between them uses every thread. At the demo's sizes this is
// what makes a second core pay off: the layers are too small to split.
#pragma once

#include <array>
#include <exception>
#include <type_traits>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/loss/objective.hpp"
#include "coprou/nn/upsample.hpp"
#include "coprou/train/model.hpp"

namespace coprou {
namespace train {

/// The images of one step: normalised [B,3,H,W] target and references, K [B,3,3].
template <typename T>
struct StepInputs {
  const Tensor4<T>* tgt = nullptr;
  std::vector<const Tensor4<T>*> refs;
  const Tensor3<T>* intrinsics = nullptr;
  /// VitVoModel only: the backbone's features ([B,384,h,w] × 4) of the target, then of each
  /// reference, in the order of `refs`.
  std::vector<const std::array<Tensor4<T>, 4>*> features;
};

template <typename T, typename Model = VoModel<T>>
class TrainStep {
  static constexpr bool kVit = std::is_same<Model, VitVoModel<T>>::value;
  using DepthCache = std::conditional_t<kVit, nn::DptCache<T>, nn::DepthNetCache<T>>;

 public:
  explicit TrainStep(const LossConfig& cfg) : objective_(cfg) {}
  /// Scales the gradient that Σ sends back into the DepthNet (1: the exact gradient). Σ's own
  /// output weights learn at the same speed under Adam whatever the scale (Adam is invariant to
  /// it per element); what shrinks is Σ's pull on the features it shares with the disparity.
  double sigma_grad_scale = 1.0;
  /// Runs the DepthNet and the PoseNet on two threads at once (see the header; no effect with
  /// one thread).
  bool concurrent_networks = true;
  Objective<T>& objective() { return objective_; }

  /// Steps 1–5: forward, the objective, backward into the model's parameter gradients. The same
  /// as `forward`, `objective_backward` and `networks_backward` in turn; between the last two a
  /// caller may read or change the gradients of the networks' outputs (`depth_grad`, `pose_grad`).
  LossValues run(Model& model, const StepInputs<T>& in) {
    const LossValues v = forward(model, in);
    objective_backward();
    networks_backward(model);
    return v;
  }

  /// Zeroes the parameter gradients, runs the networks in training mode and the objective.
  LossValues forward(Model& model, const StepInputs<T>& in) {
    check(in.tgt && in.intrinsics && !in.refs.empty(), "TrainStep: target, references and intrinsics are required");
    if (kVit) check(in.features.size() == in.refs.size() + 1, "TrainStep: the ViT DepthNet needs the features of ",
                    in.refs.size() + 1, " frames, got ", in.features.size());
    const size_t K = in.refs.size();
    const size_t F = K + 1;  // frames: target, then references
    nn::zero_grad<T>(model);
    model.set_training(true);
    frames_.resize(F);
    pairs_.resize(2 * K);
    auto depth_forward = [&] {
      for (size_t f = 0; f < F; ++f) {
        Frame& fr = frames_[f];
        fr.img = f == 0 ? in.tgt : in.refs[f - 1];
        if constexpr (kVit) {
          fr.features = in.features[f];
          check(fr.features != nullptr, "TrainStep: no features for frame ", f);
          model.depth.depth_head.forward(*fr.features, fr.img->dimension(2), fr.img->dimension(3), fr.cache);
        } else {
          model.depth.forward(*fr.img, fr.cache);
        }
        nn::split_depth_sigma_forward(output(fr.cache), fr.depth, fr.sigma);
      }
    };
    auto pose_forward = [&] {
      for (size_t k = 0; k < K; ++k)
        for (int dir = 0; dir < 2; ++dir) {
          Pair& p = pairs_[2 * k + dir];
          const Tensor4<T>& a = dir == 0 ? *in.tgt : *in.refs[k];
          const Tensor4<T>& b = dir == 0 ? *in.refs[k] : *in.tgt;
          nn::concat_channels_forward(a, b, p.input);
          model.pose.forward(p.input, p.cache);
        }
    };
    both(depth_forward, pose_forward);
    ObjectiveInputs<T> oi;
    oi.tgt_img = in.tgt;
    oi.intrinsics = in.intrinsics;
    oi.tgt_depth = &frames_[0].depth;
    oi.tgt_sigma = &frames_[0].sigma;
    for (size_t k = 0; k < K; ++k) {
      oi.ref_imgs.push_back(in.refs[k]);
      oi.ref_depths.push_back(&frames_[k + 1].depth);
      oi.ref_sigmas.push_back(&frames_[k + 1].sigma);
      oi.poses.push_back(&pairs_[2 * k].cache.pose);
      oi.poses_inv.push_back(&pairs_[2 * k + 1].cache.pose);
    }
    return objective_.forward(oi);
  }

  /// After `forward`: d total / d (D, Σ, poses) into the output gradients (set, not accumulated).
  void objective_backward() {
    const size_t F = frames_.size(), K = pairs_.size() / 2;
    ObjectiveGrads<T> og;
    for (size_t f = 0; f < F; ++f) {
      resize_zero(frames_[f].d_depth, dims_of(frames_[f].depth));
      resize_zero(frames_[f].d_sigma, dims_of(frames_[f].sigma));
    }
    for (auto& p : pairs_) resize_zero(p.d_pose, dims_of(p.cache.pose));
    og.tgt_depth = &frames_[0].d_depth;
    og.tgt_sigma = &frames_[0].d_sigma;
    for (size_t k = 0; k < K; ++k) {
      og.ref_depths.push_back(&frames_[k + 1].d_depth);
      og.ref_sigmas.push_back(&frames_[k + 1].d_sigma);
      og.poses.push_back(&pairs_[2 * k].d_pose);
      og.poses_inv.push_back(&pairs_[2 * k + 1].d_pose);
    }
    objective_.backward(og);
  }

  /// After `objective_backward`: the output gradients through both networks into the model's
  /// parameter gradients (accumulated over the DepthNet's frames and the PoseNet's pairs).
  void networks_backward(Model& model) {
    const bool with_sigma = objective_.config().uses_sigma();
    auto depth_backward = [&] {
      for (Frame& fr : frames_) {
        resize_zero(d_out_, dims_of(output(fr.cache)));
        if (with_sigma && sigma_grad_scale != 1.0) {
          T* ds = fr.d_sigma.data();
          for (Index i = 0; i < fr.d_sigma.size(); ++i) ds[i] *= T(sigma_grad_scale);
        }
        nn::split_depth_sigma_backward(fr.depth, &fr.d_depth, with_sigma ? &fr.d_sigma : nullptr, d_out_);
        if constexpr (kVit)
          model.depth.depth_head.backward(*fr.features, d_out_, {{nullptr, nullptr, nullptr, nullptr}}, fr.cache);
        else
          model.depth.backward(*fr.img, {&d_out_, nullptr, nullptr, nullptr}, nullptr, fr.cache);
      }
    };
    auto pose_backward = [&] {
      for (auto& p : pairs_) model.pose.backward(p.input, p.d_pose, nullptr, p.cache);
    };
    both(depth_backward, pose_backward);
  }

  /// After `run`: D and Σ of frame f (0 the target, k + 1 reference k), [B,1,H,W].
  const Tensor4<T>& depth(size_t f) const { return frames_.at(f).depth; }
  const Tensor4<T>& sigma(size_t f) const { return frames_.at(f).sigma; }
  /// pose_k (inverse = false) or pose_inv_k, [B,6].
  const Tensor2<T>& pose(size_t k, bool inverse) const { return pairs_.at(2 * k + (inverse ? 1 : 0)).cache.pose; }
  /// After `objective_backward`: d total / d D, d Σ of frame f and d total / d pose_k (or pose_inv_k).
  Tensor4<T>& depth_grad(size_t f) { return frames_.at(f).d_depth; }
  Tensor4<T>& sigma_grad(size_t f) { return frames_.at(f).d_sigma; }
  Tensor2<T>& pose_grad(size_t k, bool inverse) { return pairs_.at(2 * k + (inverse ? 1 : 0)).d_pose; }
  /// After `forward`: the networks' caches of frame f and of pair (k, inverse). Backward reads
  /// them, so a change made before `networks_backward` changes what it computes (diagnostics).
  DepthCache& depth_cache(size_t f) { return frames_.at(f).cache; }
  nn::PoseNetCache<T>& pose_cache(size_t k, bool inverse) { return pairs_.at(2 * k + (inverse ? 1 : 0)).cache; }

 private:
  // a() and b() at once on two threads when there are two and concurrency is on, else in turn.
  // Inside either, the parallel loops and Eigen's GEMM see a running parallel region and stay serial.
  template <typename A, typename B>
  void both(A&& a, B&& b) {
#ifdef _OPENMP
    if (concurrent_networks && omp_get_max_threads() >= 2 && !omp_in_parallel()) {
      std::exception_ptr error[2];  // an exception may not leave the parallel region
#pragma omp parallel num_threads(2)
      {
        const int i = omp_get_thread_num();
        try {
          if (i == 0) {
            a();
            if (omp_get_num_threads() < 2) b();  // the runtime gave one thread
          } else if (i == 1) {
            b();
          }
        } catch (...) {
          error[i] = std::current_exception();
        }
      }
      for (auto& e : error)
        if (e) std::rethrow_exception(e);
      return;
    }
#endif
    a();
    b();
  }

  static const Tensor4<T>& output(const nn::DepthNetCache<T>& c) { return c.output(0); }
  static const Tensor4<T>& output(const nn::DptCache<T>& c) { return c.out; }

  struct Frame {
    const Tensor4<T>* img = nullptr;
    const std::array<Tensor4<T>, 4>* features = nullptr;  // VitVoModel
    DepthCache cache;
    Tensor4<T> depth, sigma, d_depth, d_sigma;  // [B,1,H,W]
  };
  struct Pair {
    Tensor4<T> input;  // [B,6,H,W]
    nn::PoseNetCache<T> cache;
    Tensor2<T> d_pose;  // [B,6]
  };
  Objective<T> objective_;
  std::vector<Frame> frames_;
  std::vector<Pair> pairs_;
  Tensor4<T> d_out_;  // [B,2,H,W], d of the DepthNet's head 0
};

}  // namespace train
}  // namespace coprou
