// Validation of a model on a held-out sequence: VO with the PoseNet (evaluation mode, every
// consecutive pair and, for rev_cos, every reversed pair), the KITTI metrics of the chained
// trajectory (eval/kitti_metrics.hpp, 7-dof by default) and the learning diagnostics
// (eval/diagnostics.hpp); where the synthetic benchmark's labels exist, depth AbsRel after
// per-frame median scaling (ground truth in (0, 80] m) and the AUROC of σ_eff and of Σ_t for
// telling moving-object pixels (dynamic_2) from static ones — the paper's claim that the combined
// uncertainty flags dynamic objects, measured. σ_eff of frame t is that of the pair (t ← t+1).
#pragma once

#include <cmath>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "coprou/eval/diagnostics.hpp"
#include "coprou/eval/kitti_metrics.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/loss/pairwise.hpp"
#include "coprou/nn/vo.hpp"
#include "coprou/train/dataset.hpp"
#include "coprou/train/model.hpp"

namespace coprou {
namespace train {

struct ValidationOptions {
  int camera = 2;
  int max_frames = 0;     ///< 0: every frame of the sequence
  int batch = 8;          ///< frames per network call
  bool depth_metrics = true;  ///< depth AbsRel and the σ AUROCs (needs the DepthNet; labels when present)
  LossConfig loss;        ///< sampling and uncertainty mode for σ_eff
  eval::Alignment align = eval::Alignment::sim3_7dof;
  int visual_frame = -1;  ///< ≥ 0: keep this frame's maps in ValidationResult::visual
};

/// The maps of one frame, for pictures: [H,W] each, row-major.
struct FrameMaps {
  int frame = -1, width = 0, height = 0;
  Image8 image;
  std::vector<float> depth, sigma, sigma_eff, residual;  ///< residual: mean over channels of r
  std::vector<float> gt_depth;
  std::vector<uint8_t> dynamic;
};

struct ValidationResult {
  std::string sequence;
  int frames = 0;
  std::vector<Eigen::Matrix4d> motions, reversed;  ///< predicted T_t (t → t+1), and for (t+1, t)
  std::vector<Eigen::Matrix4d> trajectory;         ///< chained camera-to-world poses
  bool has_ground_truth = false;
  eval::EvalResult kitti;
  eval::MotionDiagnostics diagnostics;
  double depth_abs_rel = std::numeric_limits<double>::quiet_NaN();
  double sigma_auroc = std::numeric_limits<double>::quiet_NaN();    ///< σ_eff
  double sigma_t_auroc = std::numeric_limits<double>::quiet_NaN();  ///< Σ_t alone
  FrameMaps visual;
};

/// KITTI metrics and diagnostics of predicted motions against a ground-truth trajectory.
inline void evaluate_motions(const std::vector<Eigen::Matrix4d>& motions, const std::vector<Eigen::Matrix4d>& reversed,
                             const std::vector<Eigen::Matrix4d>& gt, eval::Alignment align, ValidationResult& r) {
  r.trajectory = eval::chain_motions(motions);
  if (gt.size() < r.trajectory.size()) return;
  r.has_ground_truth = true;
  eval::TrajectoryPair pair;
  pair.gt.assign(gt.begin(), gt.begin() + static_cast<long>(r.trajectory.size()));
  pair.pred = r.trajectory;
  for (size_t i = 0; i < pair.pred.size(); ++i) pair.pred_frames.push_back(i);
  eval::EvalOptions eo;
  eo.align = align;
  r.kitti = eval::evaluate(pair, eo);
  r.diagnostics = eval::motion_diagnostics(motions, eval::relative_motions(pair.gt), reversed);
}

/// The constant-velocity baseline: identity rotation, equal steps of `step_m` along +z (camera t
/// → t+1 moves the world by −step_m·z in camera coordinates).
inline std::vector<Eigen::Matrix4d> constant_velocity_motions(int frames, double step_m = 1.0) {
  std::vector<Eigen::Matrix4d> m;
  for (int t = 0; t + 1 < frames; ++t) {
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T(2, 3) = -step_m;
    m.push_back(T);
  }
  return m;
}

namespace validate_detail {

/// D and Σ [F,1,H,W] of F frames (`frames` normalised for the CNN, `imgs` the same frames as RGB).
template <typename T>
struct DepthScratch {
  nn::DepthNetCache<T> dc;
  Tensor4<T> x, out;
  nn::VitDepthNetCache<T> vc;
};
template <typename T>
void depth_maps(VoModel<T>& m, const Tensor4<T>& frames, const std::vector<Image8>&, Tensor4<T>& depth,
                Tensor4<T>& sigma, DepthScratch<T>& s) {
  m.depth.forward(frames, s.dc);
  nn::split_depth_sigma_forward(s.dc.output(0), depth, sigma);
}
/// The ViT DepthNet one frame at a time (B = 1, as the training features are computed).
template <typename T>
void depth_maps(VitVoModel<T>& m, const Tensor4<T>& frames, const std::vector<Image8>& imgs, Tensor4<T>& depth,
                Tensor4<T>& sigma, DepthScratch<T>& s) {
  const Index F = frames.dimension(0), H = frames.dimension(2), W = frames.dimension(3);
  ensure_shape(s.out, {F, 2, H, W});
  for (Index f = 0; f < F; ++f) {
    m.backbone_features(imgs[size_t(f)], s.x, s.vc.vit);
    m.depth.depth_head.forward(s.vc.vit.feat, H, W, s.vc.head);
    std::copy(s.vc.head.out.data(), s.vc.head.out.data() + 2 * H * W, s.out.data() + f * 2 * H * W);
  }
  nn::split_depth_sigma_forward(s.out, depth, sigma);
}

}  // namespace validate_detail

/// Model: VoModel or VitVoModel.
template <typename T, template <typename> class Model>
ValidationResult validate_sequence(Model<T>& model, KittiDataset& data, int seq, const ValidationOptions& o) {
  ValidationResult r;
  r.sequence = data.sequence_names().at(static_cast<size_t>(seq));
  int N = data.frame_count(seq, o.camera);
  if (o.max_frames > 0 && o.max_frames < N) N = o.max_frames;
  check(N >= 2, "validation: sequence ", r.sequence, " has fewer than 2 frames");
  r.frames = N;
  const Index H = data.options().height, W = data.options().width, HW = H * W;
  const bool train_mode = model.training();
  model.set_training(false);
  const std::array<T, 256> lut = normalization_lut<T>();
  const Mat3<double> K = data.intrinsics(seq, o.camera);
  const auto gt_poses = data.ground_truth_poses(seq);

  Tensor4<T> pair_fwd, pair_rev, frames;
  Tensor2<T> pf;
  Tensor3<T> Kb;
  nn::PoseNetCache<T> pc;
  validate_detail::DepthScratch<T> ds;
  Tensor4<T> depth, sigma;
  PairwiseTerm<T> term;
  std::vector<float> dyn_sigma_eff, dyn_sigma_t;
  std::vector<uint8_t> dyn_label;
  double abs_rel_sum = 0;
  int abs_rel_frames = 0;
  const bool want_maps = o.depth_metrics;
  for (int c0 = 0; c0 + 1 < N; c0 += o.batch) {
    const int B = std::min(o.batch, N - 1 - c0);  // pairs (t, t+1) for t = c0 … c0+B−1
    // frames c0 … c0+B, normalised
    frames.resize(B + 1, 3, H, W);
    std::vector<Image8> imgs(static_cast<size_t>(B + 1));
    for (int i = 0; i <= B; ++i) {
      imgs[size_t(i)] = data.load_frame(seq, o.camera, c0 + i);
      image_to_chw(imgs[size_t(i)], lut, frames.data() + Index(i) * 3 * HW);
    }
    // The PoseNet sees one pair per call, as `coprou vo` does: a convolution runs one GEMM over
    // a chunk of the batch, whose rounding depends on what else is in the chunk, and these
    // poses must be the bytes `coprou vo` writes (scripts/demo.sh compares them).
    pair_fwd.resize(1, 6, H, W);
    pair_rev.resize(1, 6, H, W);
    pf.resize(B, 6);  // the chunk's forward poses, for σ_eff below
    for (int i = 0; i < B; ++i) {
      const T* a = frames.data() + Index(i) * 3 * HW;
      const T* b = frames.data() + Index(i + 1) * 3 * HW;
      std::copy(a, a + 3 * HW, pair_fwd.data());
      std::copy(b, b + 3 * HW, pair_fwd.data() + 3 * HW);
      std::copy(b, b + 3 * HW, pair_rev.data());
      std::copy(a, a + 3 * HW, pair_rev.data() + 3 * HW);
      const T* p = model.pose.forward(pair_fwd, pc).data();
      std::copy(p, p + 6, pf.data() + 6 * i);
      r.motions.push_back(nn::pose_vector_to_matrix<T>(p));
      r.reversed.push_back(nn::pose_vector_to_matrix<T>(model.pose.forward(pair_rev, pc).data()));
    }
    if (!want_maps) continue;
    // depth and Σ of frames c0 … c0+B; σ_eff of (t ← t+1) for t = c0 … c0+B−1
    validate_detail::depth_maps(model, frames, imgs, depth, sigma, ds);
    Kb.resize(B, 3, 3);
    for (int i = 0; i < B; ++i)
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) Kb(i, a, b) = T(K(a, b));
    auto slice = [&](const Tensor4<T>& x, int first, Tensor4<T>& out) {
      const Index C = x.dimension(1);
      out.resize(B, C, H, W);
      std::copy(x.data() + Index(first) * C * HW, x.data() + Index(first + B) * C * HW, out.data());
    };
    Tensor4<T> img_t, img_s, d_t, d_s, s_t, s_s;
    slice(frames, 0, img_t), slice(frames, 1, img_s), slice(depth, 0, d_t), slice(depth, 1, d_s);
    slice(sigma, 0, s_t), slice(sigma, 1, s_s);
    PairwiseInputs<T> pi;
    pi.tgt_img = &img_t, pi.ref_img = &img_s, pi.tgt_depth = &d_t, pi.ref_depth = &d_s;
    pi.tgt_sigma = &s_t, pi.ref_sigma = &s_s, pi.pose = &pf, pi.intrinsics = &Kb;
    term.forward(o.loss, pi);
    const bool have_sigma = o.loss.uses_sigma();
    for (int i = 0; i < B; ++i) {
      const int t = c0 + i;
      const T* D = d_t.data() + Index(i) * HW;
      if (const auto gt = data.ground_truth_depth(seq, t)) {
        std::vector<double> g, p;
        for (Index j = 0; j < HW; ++j) {
          const float z = gt->data()[j];
          if (z > 0 && z <= 80) g.push_back(z), p.push_back(double(D[j]));
        }
        if (!g.empty()) {
          const double scale = eval::median_value(g) / eval::median_value(p);
          double s = 0;
          for (size_t j = 0; j < g.size(); ++j) s += std::abs(scale * p[j] - g[j]) / g[j];
          abs_rel_sum += s / double(g.size());
          ++abs_rel_frames;
        }
      }
      const auto dyn = data.dynamic_mask(seq, t);
      if (dyn && have_sigma) {
        for (Index j = 0; j < HW; ++j) {
          dyn_label.push_back(dyn->pixels[size_t(j)] > 127 ? 1 : 0);
          dyn_sigma_t.push_back(float(s_t.data()[Index(i) * HW + j]));
          dyn_sigma_eff.push_back(float(term.sigma_eff.data()[Index(i) * HW + j]));
        }
      }
      if (t == o.visual_frame) {
        FrameMaps& v = r.visual;
        v.frame = t, v.width = int(W), v.height = int(H), v.image = imgs[size_t(i)];
        v.depth.assign(D, D + HW);
        v.sigma.assign(s_t.data() + Index(i) * HW, s_t.data() + Index(i + 1) * HW);
        if (have_sigma) v.sigma_eff.assign(term.sigma_eff.data() + Index(i) * HW, term.sigma_eff.data() + Index(i + 1) * HW);
        v.residual.assign(size_t(HW), 0.f);
        for (Index c = 0; c < 3; ++c)
          for (Index j = 0; j < HW; ++j) v.residual[size_t(j)] += float(term.r.data()[(Index(i) * 3 + c) * HW + j]) / 3.f;
        if (const auto gt = data.ground_truth_depth(seq, t)) v.gt_depth.assign(gt->data(), gt->data() + HW);
        if (dyn) v.dynamic.assign(dyn->pixels.begin(), dyn->pixels.end());
      }
    }
  }
  model.set_training(train_mode);
  if (abs_rel_frames > 0) r.depth_abs_rel = abs_rel_sum / abs_rel_frames;
  if (!dyn_label.empty()) {
    r.sigma_auroc = eval::auroc(dyn_sigma_eff, dyn_label);
    r.sigma_t_auroc = eval::auroc(dyn_sigma_t, dyn_label);
  }
  if (gt_poses) evaluate_motions(r.motions, r.reversed, *gt_poses, o.align, r);
  else r.trajectory = eval::chain_motions(r.motions);
  return r;
}

}  // namespace train
}  // namespace coprou
