// One training step of CoProU-VO, in the release's call order (parity/train-step-s7 §5):
//   1. zero the gradients
//   2. DepthNet on the target, then on each reference (separate calls: separate BatchNorm
//      statistics); D = 1/(10·s + 0.01), Σ = the second sigmoid, head 0 only
//   3. for k: pose_k = PoseNet([I_t ; I_k]), pose_inv_k = PoseNet([I_k ; I_t])
//   4. the objective (any preset) on (I_t, I_k, K, D, Σ, poses)
//   5. backward: objective → d D, d Σ, d pose → both networks (gradients accumulate over calls;
//      a call whose output gradient is zero everywhere is skipped: skip_zero_gradient_calls)
//   6. the optimiser step (the caller's; `TrainStep::run` does 1–5)
// With the paper's DepthNet (Model = VitVoModel) step 2 runs the DPT head on the frozen backbone's
// features of each frame, which the caller gives (`StepInputs::features`: computed, or from the
// feature cache of train/vit_features.hpp); backward stops at the head.
// Every buffer is owned here and reused, so after the first step a step allocates nothing that
// scales with the image (the objective's small per-term vectors aside).
// Threads: with `concurrent_networks` on (the default) the network calls of 2, 3 and 5 are shared
// between two threads by a fixed rule:
//   thread A: the DepthNet on frames 0 … F−2, and a copy of the PoseNet on the last pair;
//   thread B: a copy of the DepthNet on the last frame, and the PoseNet on the other pairs.
// The copies (train/replica.hpp) take the networks' weights at the start of the step and keep
// their own gradients, scratch and BatchNorm statistics; after the forward calls their
// statistics are folded into the networks' (as if their calls had run there last), after the
// backward calls their gradients are added. Every network object runs its calls in a fixed order
// with serial inner loops, so the result does not depend on the thread count (1 thread runs the
// same calls one after the other). A DepthNet call costs about two PoseNet calls at the same
// width, so with 3 frames and 4 pairs each thread gets about half (before the copies, one thread
// ran every DepthNet call and waited for nothing while the other idled a third of the step at
// 416×128). With the copies, when the calls that run leave one thread a DepthNet call or more
// ahead of the other (a DepthNet call counts 2, a PoseNet call 1), as in a backward whose PoseNet
// calls are all skipped, that thread's last calls move, until the gap is under 2, to after the two
// threads: each runs there on the same network object and in the same order, with every thread
// in its inner loops, whose CNN results do not depend on the thread count (the DPT head's calls
// never move), so the bits are those of the calls unmoved (before, at 416×128 such a backward
// had thread B wait a whole DepthNet call). The objective between them uses every thread.
// Off: the DepthNet calls and then the PoseNet calls, each call with every thread in its inner
// loops (the DPT head's Eigen GEMMs may then round differently with another thread count).
// Small steps keep the older rule, one thread for all DepthNet calls and one for all PoseNet
// calls, without copies: below `split_min_pixels` (B·H·W of the target) the copies' per-step
// cost (preparing them, adding the gradients) outweighs what balancing gains
// (bench/README.md, 2026-12-20 (late): at the demo's 4×104×32 the split step was 4 % slower, at
// 4×208×64 5–12 % and at 4×416×128 ~10 % faster; measured again with borrowing copies,
// 2026-12-21 (seventh): 1 % slower at 4×104×32 and 4 % slower at 4×208×64 with widths 0.25,
// 28 % faster at 4×416×128 with full widths: the rule counts pixels, not widths). The copies
// cost memory: gradients and per-layer workspaces a second time (they borrow the networks'
// weights, and `share_scratch` puts each thread's two networks on one scratch: peak RSS of a
// full-width 4×832×256 coprou-official step 5.4 GiB, below PyTorch's 5.5, bench/README.md); set
// `split_min_pixels` above the batch's pixels to go without, `release_copies()` frees them.
#pragma once

#include <algorithm>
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
#include "coprou/train/replica.hpp"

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
  using DepthNetwork = std::conditional_t<kVit, nn::DptHead<T>, nn::DepthNet<T>>;  // what the step trains

 public:
  explicit TrainStep(const LossConfig& cfg) : objective_(cfg) {}
  /// Scales the gradient that Σ sends back into the DepthNet (1: the exact gradient). Σ's own
  /// output weights learn at the same speed under Adam whatever the scale (Adam is invariant to
  /// it per element); what shrinks is Σ's pull on the features it shares with the disparity.
  double sigma_grad_scale = 1.0;
  /// Shares the network calls between two threads with copies of the networks (see the header;
  /// with one thread the same calls run in turn).
  bool concurrent_networks = true;
  /// Steps whose target has fewer than this many pixels over the batch (B·H·W) run without the
  /// copies: the DepthNet calls on one thread, the PoseNet calls on the other (see the header).
  Index split_min_pixels = Index(1) << 15;
  /// Skips the backward of a network call whose output gradient is exactly zero everywhere (a
  /// pair whose pose the objective did not reach: with the masked-mean rule failing, as on the
  /// first steps from random weights, the photometric and geometry terms are dropped). Such a call
  /// would add exact zeros to the parameter gradients (activations finite), so the gradients are
  /// the same bits; it is what PyTorch's autograd does, which never runs the part of the graph
  /// the loss does not reach. Off: every call runs backward.
  bool skip_zero_gradient_calls = true;
  /// The networks whose calls run on one thread share their scratch (nn::SharedNetScratch; the
  /// CNN DepthNet only): with the copies the DepthNet and the PoseNet copy (thread A), the
  /// DepthNet copy and the PoseNet (thread B); with `concurrent_networks` off the DepthNet and
  /// the PoseNet. The same bits (tested), less memory: the copies cost a second set of scratch
  /// otherwise (bench/README.md). The links hold only inside `forward` and `networks_backward`.
  bool share_scratch = true;
  Objective<T>& objective() { return objective_; }
  /// The scratch that thread A's (0) and thread B's (1) networks share (share_scratch).
  const nn::SharedNetScratch<T>& shared_scratch(int thread) const { return shared_[thread]; }
  /// After `networks_backward`: how many network calls it skipped (skip_zero_gradient_calls).
  size_t skipped_calls() const { return skipped_calls_; }
  /// After `forward` or `networks_backward`: how many of its network calls ran after the two
  /// threads, with every thread in their inner loops (see the header).
  size_t late_calls() const { return late_.size(); }
  /// Frees the network copies (a later step that needs them makes them again).
  void release_copies() {
    depth_copy_.release();
    pose_copy_.release();
  }

  /// Steps 1–5: forward, the objective, backward into the model's parameter gradients. The same
  /// as `forward`, `objective_backward` and `networks_backward` in turn, except that here the
  /// objective's forward and backward are one call (Objective::forward_backward: one pass over
  /// the rows for each fused term), whose gradients equal backward's up to float rounding.
  /// Between `objective_backward` and `networks_backward` a caller may read or change the
  /// gradients of the networks' outputs (`depth_grad`, `pose_grad`).
  LossValues run(Model& model, const StepInputs<T>& in) {
    networks_forward(model, in);
    const LossValues v = objective_.forward_backward(oi_, output_grads());
    networks_backward(model);
    return v;
  }

  /// Zeroes the parameter gradients, runs the networks in training mode and the objective.
  LossValues forward(Model& model, const StepInputs<T>& in) {
    networks_forward(model, in);
    return objective_.forward(oi_);
  }

  /// After `forward`: d total / d (D, Σ, poses) into the output gradients (set, not accumulated).
  void objective_backward() { objective_.backward(output_grads()); }

 private:
  /// `forward` without the objective: the networks' outputs, and the objective's inputs in oi_.
  void networks_forward(Model& model, const StepInputs<T>& in) {
    check(in.tgt && in.intrinsics && !in.refs.empty(), "TrainStep: target, references and intrinsics are required");
    if (kVit) check(in.features.size() == in.refs.size() + 1, "TrainStep: the ViT DepthNet needs the features of ",
                    in.refs.size() + 1, " frames, got ", in.features.size());
    const size_t K = in.refs.size();
    const size_t F = K + 1;  // frames: target, then references
    nn::zero_grad<T>(model);
    model.set_training(true);
    frames_.resize(F);
    pairs_.resize(2 * K);
    for (size_t f = 0; f < F; ++f) {
      frames_[f].img = f == 0 ? in.tgt : in.refs[f - 1];
      if constexpr (kVit) {
        frames_[f].features = in.features[f];
        check(frames_[f].features != nullptr, "TrainStep: no features for frame ", f);
      }
    }
    DepthNetwork& depth = depth_network(model);
    split_ = concurrent_networks &&
             in.tgt->dimension(0) * in.tgt->dimension(2) * in.tgt->dimension(3) >= split_min_pixels;
    if (split_) {  // the CNN networks' copies read the networks' weights (the DPT head's copy its own)
      depth_copy_.prepare(depth, !kVit);
      pose_copy_.prepare(model.pose, true);
    }
    const Links links(*this, model);
    auto depth_forward = [&](size_t f, DepthNetwork& net, int) {
      Frame& fr = frames_[f];
      if constexpr (kVit)
        net.forward(*fr.features, fr.img->dimension(2), fr.img->dimension(3), fr.cache);
      else
        net.forward(*fr.img, fr.cache);
      nn::split_depth_sigma_forward(output(fr.cache), fr.depth, fr.sigma);
    };
    auto pose_forward = [&](size_t i, nn::PoseNet<T>& net) {
      Pair& p = pairs_[i];
      const size_t k = i / 2;
      const Tensor4<T>& a = i % 2 == 0 ? *in.tgt : *in.refs[k];
      const Tensor4<T>& b = i % 2 == 0 ? *in.refs[k] : *in.tgt;
      nn::concat_channels_forward(a, b, p.input);
      net.forward(p.input, p.cache);
    };
    run_calls(model, false, depth_forward, pose_forward);
    if (split_) {
      depth_copy_.fold_statistics(depth);
      pose_copy_.fold_statistics(model.pose);
    }
    ObjectiveInputs<T>& oi = oi_;
    oi.tgt_img = in.tgt;
    oi.intrinsics = in.intrinsics;
    oi.tgt_depth = &frames_[0].depth;
    oi.tgt_sigma = &frames_[0].sigma;
    for (auto* v : {&oi.ref_imgs, &oi.ref_depths, &oi.ref_sigmas}) v->clear();
    oi.poses.clear();
    oi.poses_inv.clear();
    for (size_t k = 0; k < K; ++k) {
      oi.ref_imgs.push_back(in.refs[k]);
      oi.ref_depths.push_back(&frames_[k + 1].depth);
      oi.ref_sigmas.push_back(&frames_[k + 1].sigma);
      oi.poses.push_back(&pairs_[2 * k].cache.pose);
      oi.poses_inv.push_back(&pairs_[2 * k + 1].cache.pose);
    }
  }

  /// The output gradients, zeroed, as the objective's destinations.
  const ObjectiveGrads<T>& output_grads() {
    const size_t F = frames_.size(), K = pairs_.size() / 2;
    ObjectiveGrads<T>& og = og_;
    for (size_t f = 0; f < F; ++f) {
      resize_zero(frames_[f].d_depth, dims_of(frames_[f].depth));
      resize_zero(frames_[f].d_sigma, dims_of(frames_[f].sigma));
    }
    for (auto& p : pairs_) resize_zero(p.d_pose, dims_of(p.cache.pose));
    og.tgt_depth = &frames_[0].d_depth;
    og.tgt_sigma = &frames_[0].d_sigma;
    for (auto* v : {&og.ref_depths, &og.ref_sigmas}) v->clear();
    og.poses.clear();
    og.poses_inv.clear();
    for (size_t k = 0; k < K; ++k) {
      og.ref_depths.push_back(&frames_[k + 1].d_depth);
      og.ref_sigmas.push_back(&frames_[k + 1].d_sigma);
      og.poses.push_back(&pairs_[2 * k].d_pose);
      og.poses_inv.push_back(&pairs_[2 * k + 1].d_pose);
    }
    return og;
  }

 public:
  /// After `objective_backward`: the output gradients through both networks into the model's
  /// parameter gradients (accumulated over the DepthNet's frames and the PoseNet's pairs).
  void networks_backward(Model& model) {
    const bool with_sigma = objective_.config().uses_sigma();
    // which calls run backward: decided before the threads start, from the output gradients
    skipped_calls_ = 0;
    for (auto& fr : frames_) {
      fr.skip = skip_zero_gradient_calls && all_zero(fr.d_depth) && (!with_sigma || all_zero(fr.d_sigma));
      skipped_calls_ += fr.skip;
    }
    for (auto& p : pairs_) {
      p.skip = skip_zero_gradient_calls && all_zero(p.d_pose);
      skipped_calls_ += p.skip;
    }
    auto depth_backward = [&](size_t f, DepthNetwork& net, int thread) {
      Frame& fr = frames_[f];
      Tensor4<T>& d_out = d_out_[thread];
      resize_zero(d_out, dims_of(output(fr.cache)));
      if (with_sigma && sigma_grad_scale != 1.0) {
        T* ds = fr.d_sigma.data();
        for (Index i = 0; i < fr.d_sigma.size(); ++i) ds[i] *= T(sigma_grad_scale);
      }
      nn::split_depth_sigma_backward(fr.depth, &fr.d_depth, with_sigma ? &fr.d_sigma : nullptr, d_out);
      if constexpr (kVit)
        net.backward(*fr.features, d_out, {{nullptr, nullptr, nullptr, nullptr}}, fr.cache);
      else
        net.backward(*fr.img, {&d_out, nullptr, nullptr, nullptr}, nullptr, fr.cache);
    };
    auto pose_backward = [&](size_t i, nn::PoseNet<T>& net) {
      Pair& p = pairs_[i];
      net.backward(p.input, p.d_pose, nullptr, p.cache);
    };
    const Links links(*this, model);
    run_calls(model, true, depth_backward, pose_backward);
    if (split_) {
      depth_copy_.add_gradients(depth_network(model));
      pose_copy_.add_gradients(model.pose);
    }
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

  static DepthNetwork& depth_network(Model& m) {
    if constexpr (kVit)
      return m.depth.depth_head;
    else
      return m.depth;
  }
  // A network call of the step: the DepthNet on frame `index` or the PoseNet on pair `index`,
  // on the network object of `lane` (0: thread A's, 1: thread B's; see run_calls).
  struct Call {
    bool depth;
    size_t index;
    int lane;
  };
  // The fixed rule of the header into lanes_ (the calls of thread A and of thread B, each in its
  // order) and late_ (the calls moved to after both threads, in their lanes' order): every call,
  // or in backward those not skipped. Depends on the shapes and the skips only.
  void plan_calls(bool backward) {
    const size_t F = frames_.size(), P = pairs_.size();
    for (auto& lane : lanes_) lane.clear();
    late_.clear();
    auto add = [&](bool depth, size_t index, int lane) {
      const bool skip = backward && (depth ? frames_[index].skip : pairs_[index].skip);
      if (!skip) lanes_[lane].push_back({depth, index, lane});
    };
    for (size_t f = 0; f + (split_ ? 1 : 0) < F; ++f) add(true, f, 0);
    if (split_) add(false, P - 1, 0);
    if (split_) add(true, F - 1, 1);
    for (size_t i = 0; i + (split_ ? 1 : 0) < P; ++i) add(false, i, 1);
    if (!split_) return;
    auto cost = [](const Call& c) { return c.depth ? 2 : 1; };
    int load[2] = {0, 0};
    for (int l = 0; l < 2; ++l)
      for (const Call& c : lanes_[l]) load[l] += cost(c);
    for (;;) {
      const int h = load[1] > load[0] ? 1 : 0;
      if (load[h] - load[1 - h] < 2 || lanes_[h].empty() || (kVit && lanes_[h].back().depth)) break;
      late_.insert(late_.begin(), lanes_[h].back());
      load[h] -= cost(lanes_[h].back());
      lanes_[h].pop_back();
    }
  }
  // The calls of plan_calls: depth_call(f, net, lane) and pose_call(i, net), lanes_ on two threads
  // (both), then late_ with every thread in the calls' inner loops. Lane 0's calls run on the
  // DepthNet and, split, the PoseNet copy; lane 1's on the PoseNet and, split, the DepthNet copy
  // (without the split lane 0 has only DepthNet calls and lane 1 only PoseNet calls).
  template <typename DepthCall, typename PoseCall>
  void run_calls(Model& model, bool backward, DepthCall&& depth_call, PoseCall&& pose_call) {
    plan_calls(backward);
    DepthNetwork& depth = depth_network(model);
    auto run = [&](const Call& c) {
      if (c.depth)
        depth_call(c.index, split_ && c.lane == 1 ? depth_copy_.copy() : depth, c.lane);
      else
        pose_call(c.index, split_ && c.lane == 0 ? pose_copy_.copy() : model.pose);
    };
    both([&] { for (const Call& c : lanes_[0]) run(c); }, [&] { for (const Call& c : lanes_[1]) run(c); });
    for (const Call& c : late_) run(c);
  }

  // The networks linked to shared_ by the rule of `share_scratch` (on) or unlinked (off).
  void link_scratch(Model& m, bool on) {
    if constexpr (!kVit) {
      nn::DepthNet<T>& depth = m.depth;
      nn::PoseNet<T>& pose = m.pose;
      const bool encoder_too = depth.encoder.num_ch == pose.encoder.num_ch;  // the same widths
      auto link = [&](auto& net, nn::SharedNetScratch<T>* s) { net.share_scratch(on ? s : nullptr, encoder_too); };
      on = on && share_scratch;
      if (split_) {
        link(depth, &shared_[0]);
        link(pose_copy_.copy(), &shared_[0]);
        link(depth_copy_.copy(), &shared_[1]);
        link(pose, &shared_[1]);
      } else {
        nn::SharedNetScratch<T>* s = concurrent_networks ? nullptr : &shared_[0];  // concurrent: apart
        link(depth, s);
        link(pose, s);
      }
    }
  }
  // link_scratch(on) for its lifetime, then off (an exception included).
  struct Links {
    TrainStep& step;
    Model& model;
    Links(TrainStep& s, Model& m) : step(s), model(m) { step.link_scratch(model, true); }
    ~Links() { step.link_scratch(model, false); }
    Links(const Links&) = delete;
    Links& operator=(const Links&) = delete;
  };

  static const Tensor4<T>& output(const nn::DepthNetCache<T>& c) { return c.output(0); }
  static const Tensor4<T>& output(const nn::DptCache<T>& c) { return c.out; }

  struct Frame {
    const Tensor4<T>* img = nullptr;
    const std::array<Tensor4<T>, 4>* features = nullptr;  // VitVoModel
    DepthCache cache;
    Tensor4<T> depth, sigma, d_depth, d_sigma;  // [B,1,H,W]
    bool skip = false;                          // this step's backward skips the call
  };
  struct Pair {
    Tensor4<T> input;  // [B,6,H,W]
    nn::PoseNetCache<T> cache;
    Tensor2<T> d_pose;  // [B,6]
    bool skip = false;
  };
  template <typename Tn>
  static bool all_zero(const Tn& t) {
    return std::all_of(t.data(), t.data() + t.size(), [](T v) { return v == T(0); });
  }
  Objective<T> objective_;
  ObjectiveInputs<T> oi_;  ///< the objective's inputs of the last forward (vectors reused)
  ObjectiveGrads<T> og_;   ///< its gradient destinations
  std::vector<Frame> frames_;
  std::vector<Pair> pairs_;
  NetworkReplica<T, DepthNetwork> depth_copy_;
  NetworkReplica<T, nn::PoseNet<T>> pose_copy_;
  nn::SharedNetScratch<T> shared_[2];  // share_scratch: thread A's networks, thread B's
  size_t skipped_calls_ = 0;
  bool split_ = false;  // this step's calls shared with the copies (concurrent_networks when it began)
  std::vector<Call> lanes_[2], late_;  // plan_calls
  Tensor4<T> d_out_[2];  // [B,2,H,W], d of head 0 for the DepthNet calls on thread 0 and on thread 1
};

}  // namespace train
}  // namespace coprou
