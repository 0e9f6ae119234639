// Learnability diagnostic: how wide is the pose basin of the library's objective on this
// benchmark? For frame pairs (t, t+1) of a rendered sequence, with the ground-truth depth of
// both frames held fixed, the two pose vectors (t→t+1 and t+1→t, as a PoseNet predicts them)
// are optimised alone from zero with Adam on the objective of a preset. A pair converges when
// the forward translation ends within 20 % of the truth: |t̂ − t| < 0.2·|t|.
//
// Why: an unsupervised VO network only learns motion the loss can see. If the true pose lies
// outside the basin reachable from the identity (an image shift beyond the ±1-pixel reach of a
// bilinear-warp gradient, or texture too smooth to give one), training stalls however good the
// network is. The fraction reported here is an upper bound on what the pose network can learn
// at a given speed, resolution and texture, so it is the evidence for the defaults.
#pragma once

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/geometry/pose.hpp"
#include "coprou/loss/objective.hpp"
#include "coprou/synth/generate.hpp"
#include "coprou/synth/render.hpp"

namespace coprou {
namespace synth {

struct BasinOptions {
  std::string preset = "coprou-paper";  // exact sampling, plain masked means (sc-depth zeroes the mean below 10000 pixels)
  int pairs = 16;
  int iterations = 300;
  double lr_translation = 0.02, lr_rotation = 0.002;  ///< Adam step sizes (m, rad), cosine-decayed
  double sigma = 0.1;        ///< a constant uncertainty, for presets that need Σ
  double sky_depth = 100;    ///< depth given to sky pixels (the DepthNet's maximum, SPEC §2)
  double converged_below = 0.2;
  /// The auto-mask keeps pixels whose warped error is below the unwarped one; at exactly zero
  /// pose the two are equal everywhere (with exact sampling), every pixel is masked and the
  /// gradient is zero — so the diagnostic switches it off unless asked.
  bool auto_mask = false;
  /// Coarse to fine: `levels` > 1 optimises first on frames rendered at 1/2^(levels−1) of the
  /// size, then at each finer size, `iterations` at every level (the renderer makes each level
  /// exactly, with K scaled, so this is an image pyramid without resampling).
  int levels = 1;
};

struct BasinResult {
  int pairs = 0, converged = 0;
  std::vector<double> translation_errors;  ///< |t̂ − t| / |t| per pair
  std::vector<double> true_translation;    ///< |t| per pair (metres)
  double median_error() const {
    if (translation_errors.empty()) return 0;
    std::vector<double> e = translation_errors;
    std::sort(e.begin(), e.end());
    return e[e.size() / 2];
  }
};

namespace basin_detail {

/// Network inputs of SPEC §2: (x/255 − 0.45)/0.225, and the depth with sky filled in.
inline void frame_tensors(const Frame& f, double sky_depth, Tensor4<double>& img, Tensor4<double>& depth) {
  const int W = f.width, H = f.height;
  img.resize(1, 3, H, W);
  depth.resize(1, 1, H, W);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const size_t i = static_cast<size_t>(y) * W + x;
      for (int c = 0; c < 3; ++c) img(0, c, y, x) = (f.rgb[3 * i + c] / 255.0 - 0.45) / 0.225;
      depth(0, 0, y, x) = f.depth[i] > 0 ? f.depth[i] : sky_depth;
    }
}

}  // namespace basin_detail

/// Runs the diagnostic on `pairs` pairs spread evenly over the world's frames.
inline BasinResult pose_basin(const World& w, const BasinOptions& o) {
  using namespace basin_detail;
  const int F = w.params.frames;
  check(F >= 2, "basin: the sequence needs at least two frames");
  check(o.pairs >= 1 && o.iterations >= 1, "basin: needs at least one pair and one iteration");
  check(o.levels >= 1 && o.levels <= 6, "basin: levels must be between 1 and 6");
  LossConfig cfg = LossConfig::preset_config(o.preset);
  cfg.auto_mask = o.auto_mask;
  BasinResult result;
  const int pairs = std::min(o.pairs, F - 1);
  for (int k = 0; k < pairs; ++k) {
    const int t = static_cast<int>((static_cast<long>(k) * (F - 1)) / pairs);
    // ground truth T_{t→t+1} = C_{t+1}⁻¹ C_t
    const CameraPose& ca = w.cameras[static_cast<size_t>(t)];
    const CameraPose& cb = w.cameras[static_cast<size_t>(t + 1)];
    const Eigen::Matrix4d T = invert_rigid(to_homogeneous(cb.R, cb.p)) * to_homogeneous(ca.R, ca.p);
    const Vec3<double> t_true = T.topRightCorner<3, 1>();
    Tensor2<double> P(1, 6), Q(1, 6), gP(1, 6), gQ(1, 6);
    P.setZero();
    Q.setZero();
    for (int level = o.levels - 1; level >= 0; --level) {
      World wl = w;  // the same scene at this level's size
      wl.params.width = std::max(8, w.params.width >> level);
      wl.params.height = std::max(8, w.params.height >> level);
      const Mat3<double> Kl = kitti_intrinsics(wl.params.width, wl.params.height);
      Tensor3<double> K(1, 3, 3);
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) K(0, r, c) = Kl(r, c);
      Frame fa, fb;
      render_frame(wl, t, ca, Kl, w.exposure[static_cast<size_t>(t)], fa);
      render_frame(wl, t + 1, cb, Kl, w.exposure[static_cast<size_t>(t + 1)], fb);
      Tensor4<double> img_a, dep_a, img_b, dep_b;
      frame_tensors(fa, o.sky_depth, img_a, dep_a);
      frame_tensors(fb, o.sky_depth, img_b, dep_b);
      Tensor4<double> sig_a(dep_a.dimensions()), sig_b(dep_b.dimensions());
      sig_a.setConstant(o.sigma);
      sig_b.setConstant(o.sigma);
      double m[12] = {0}, v[12] = {0};
      Objective<double> objective(cfg);
      ObjectiveInputs<double> in;
      in.tgt_img = &img_a;
      in.intrinsics = &K;
      in.tgt_depth = &dep_a;
      in.ref_imgs = {&img_b};
      in.ref_depths = {&dep_b};
      in.poses = {&P};
      in.poses_inv = {&Q};
      if (cfg.uses_sigma()) {
        in.tgt_sigma = &sig_a;
        in.ref_sigmas = {&sig_b};
      }
      const double b1 = 0.9, b2 = 0.999;
      for (int it = 0; it < o.iterations; ++it) {
        objective.forward(in);
        gP.setZero();
        gQ.setZero();
        ObjectiveGrads<double> g;
        g.poses = {&gP};
        g.poses_inv = {&gQ};
        objective.backward(g);
        // Adam, per parameter: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², step = lr·m̂/(√v̂ + ε)
        const double decay = 0.5 * (1 + std::cos(M_PI * it / o.iterations));
        for (int j = 0; j < 12; ++j) {
          double& param = j < 6 ? P(0, j) : Q(0, j - 6);
          const double grad = j < 6 ? gP(0, j) : gQ(0, j - 6);
          m[j] = b1 * m[j] + (1 - b1) * grad;
          v[j] = b2 * v[j] + (1 - b2) * grad * grad;
          const double mh = m[j] / (1 - std::pow(b1, it + 1)), vh = v[j] / (1 - std::pow(b2, it + 1));
          const double lr = (j % 6 < 3 ? o.lr_translation : o.lr_rotation) * decay;
          param -= lr * mh / (std::sqrt(vh) + 1e-12);
        }
      }
    }
    const Vec3<double> t_est(P(0, 0), P(0, 1), P(0, 2));
    const double err = (t_est - t_true).norm() / std::max(1e-9, t_true.norm());
    result.translation_errors.push_back(err);
    result.true_translation.push_back(t_true.norm());
    ++result.pairs;
    if (err < o.converged_below) ++result.converged;
  }
  return result;
}

}  // namespace synth
}  // namespace coprou
