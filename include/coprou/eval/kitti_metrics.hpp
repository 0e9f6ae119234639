// The KITTI odometry metrics exactly as the reference tool (kitti-odom-eval, used by SC-Depth,
// DF-VO, KPDepth-VO and the CoProU paper) computes them; data/kitti_odom/README.md defines the
// protocol. Notation: ground truth G_i for every GT frame i = 0..N−1, prediction P_k for the
// frames k ∈ K it covers, angle(T) = arccos(clamp((T00 + T11 + T22 − 1)/2, −1, 1)).
//
//   rebase     P_k ← P_k0⁻¹ P_k,  G_i ← G_k0⁻¹ G_i  (k0 = first predicted frame)
//   align      alignment.hpp, fitted on the frames of K
//   segments   d_i = Σ_{j≤i} |t(G_j) − t(G_{j−1})|; start frames f = 0, 10, 20, … (GT frame
//              numbers); L ∈ {100, …, 800} m; end e = min{e ≥ f : d_e > d_f + L}; kept only if e
//              exists and f, e ∈ K; E = (P_f⁻¹ P_e)⁻¹ (G_f⁻¹ G_e);
//              t_err = 100 · mean |t(E)|/L [%],  r_err = 100 · (180/π) · mean angle(E)/L [deg/100 m],
//              a plain mean over every kept (f, L) pair (short lengths, having more pairs, weigh more)
//   ATE        sqrt(mean_k |t(G_k) − t(P_k)|²) [m]
//   RPE        F = (G_k⁻¹ G_{k+1})⁻¹ (P_k⁻¹ P_{k+1}) for k, k+1 ∈ K; mean |t(F)| [m],
//              mean angle(F) [deg] — arithmetic means, as the reference prints them, not RMSE
//
// No kept segment ⇒ t_err = r_err = 0, as the reference reports, but here `no_segments` is set
// so that callers can warn instead of printing a silent zero.
#pragma once

#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/LU>

#include "coprou/core/error.hpp"
#include "coprou/eval/alignment.hpp"
#include "coprou/io/pose_file.hpp"

namespace coprou {
namespace eval {

constexpr double kPi = 3.14159265358979323846;

/// A prediction paired with its ground truth: `gt` holds every GT pose in GT order (index i is
/// GT frame i), `pred[j]` is the prediction of GT frame `pred_frames[j]` (strictly increasing).
struct TrajectoryPair {
  std::vector<Eigen::Matrix4d> gt;
  std::vector<size_t> pred_frames;
  std::vector<Eigen::Matrix4d> pred;
};

/// How to pair two files: KITTI with KITTI by frame index; anything with a TUM file by
/// timestamp (nearest GT timestamp within `max_dt` seconds). A KITTI file paired with a TUM file
/// needs its timestamps from a times.txt (`gt_times` / `pred_times`).
struct PairingOptions {
  double max_dt = 0.01;
  std::vector<double> gt_times;
  std::vector<double> pred_times;
};

namespace detail {
inline std::vector<double> file_times(const PoseFile& f, const std::vector<double>& given, const char* role) {
  if (f.format == PoseFormat::tum) return f.timestamps;
  if (given.empty())
    fail(f.path, ": KITTI ", role, " file paired with a TUM file needs timestamps (--", role, "-times times.txt)");
  if (given.size() != f.size())
    fail(f.path, ": ", f.size(), " poses but ", given.size(), " timestamps in the ", role, " times file");
  return given;
}
}  // namespace detail

/// Pairs the predicted poses with ground-truth frames. Errors (one line, naming the prediction
/// file and line): a predicted frame that the ground truth does not have, two predictions of one
/// GT frame, no GT timestamp within `max_dt`.
inline TrajectoryPair pair_trajectories(const PoseFile& gt, const PoseFile& pred, const PairingOptions& opt = {}) {
  check(!gt.poses.empty(), gt.path, ": no ground-truth poses");
  check(!pred.poses.empty(), pred.path, ": no predicted poses");
  TrajectoryPair pair;
  pair.gt = gt.poses;
  pair.pred = pred.poses;
  pair.pred_frames.resize(pred.size());
  const bool by_time = gt.format == PoseFormat::tum || pred.format == PoseFormat::tum;
  if (!by_time) {
    // Segments start every 10th GT pose and RPE uses consecutive poses, so the GT must not skip
    // frames. GT frame numbers → positions (a 12-column GT has frame i at position i).
    for (size_t i = 1; i < gt.size(); ++i)
      if (gt.frames[i] != gt.frames[i - 1] + 1)
        fail(gt.path, ":", gt.lines[i], ": the ground truth skips from frame ", gt.frames[i - 1], " to ",
             gt.frames[i], " (it must list every frame)");
    std::map<long long, size_t> position;
    for (size_t i = 0; i < gt.size(); ++i) position[gt.frames[i]] = i;
    for (size_t j = 0; j < pred.size(); ++j) {
      auto it = position.find(pred.frames[j]);
      if (it == position.end())
        fail(pred.path, ":", pred.lines[j], ": frame ", pred.frames[j], " is not in the ground truth ", gt.path,
             " (", gt.size(), " poses)");
      pair.pred_frames[j] = it->second;
    }
  } else {
    const std::vector<double> tg = detail::file_times(gt, opt.gt_times, "gt");
    const std::vector<double> tp = detail::file_times(pred, opt.pred_times, "pred");
    for (size_t i = 1; i < tg.size(); ++i)
      check(tg[i] > tg[i - 1], gt.path, ": ground-truth timestamps do not increase at pose ", i);
    for (size_t j = 0; j < pred.size(); ++j) {
      // Nearest GT timestamp: the first one ≥ t or the one before it.
      const size_t hi = static_cast<size_t>(std::lower_bound(tg.begin(), tg.end(), tp[j]) - tg.begin());
      size_t best = hi;
      if (hi == tg.size() || (hi > 0 && tp[j] - tg[hi - 1] <= tg[hi] - tp[j])) best = hi - 1;
      if (std::abs(tg[best] - tp[j]) > opt.max_dt)
        fail(pred.path, ":", pred.lines[j], ": no ground-truth pose within ", opt.max_dt, " s of t = ", tp[j]);
      pair.pred_frames[j] = best;
    }
  }
  for (size_t j = 1; j < pred.size(); ++j)
    if (pair.pred_frames[j] <= pair.pred_frames[j - 1])
      fail(pred.path, ":", pred.lines[j], ": matches ground-truth frame ", pair.pred_frames[j],
           ", which an earlier pose already matched or passed");
  return pair;
}

/// One kept (f, L) pair, as the reference writes it to errors/<seq>.txt.
struct SegmentError {
  size_t first_frame = 0, last_frame = 0;
  double length = 0;   ///< nominal L [m], the divisor
  double r_err = 0;    ///< angle(E) / L [rad/m]
  double t_err = 0;    ///< |t(E)| / L [m/m]
  double speed = 0;    ///< L / (0.1 (e − f + 1)) [m/s], 10 fps assumed; not used in any summary
};

/// Mean errors of the segments of one length (the error-versus-length plot).
struct LengthError {
  double length = 0;
  size_t count = 0;
  double t_err = 0;  ///< [%]
  double r_err = 0;  ///< [deg/100 m]
};

struct EvalOptions {
  Alignment align = Alignment::sim3_7dof;
  std::vector<double> lengths = {100, 200, 300, 400, 500, 600, 700, 800};
  size_t step = 10;  ///< start frames f = 0, step, 2·step, …
};

struct EvalResult {
  Alignment align = Alignment::sim3_7dof;
  double ate = 0;        ///< [m]
  double t_err = 0;      ///< [%]
  double r_err = 0;      ///< [deg/100 m]
  double rpe_trans = 0;  ///< [m per frame]
  double rpe_rot = 0;    ///< [deg per frame]
  size_t segments = 0;
  bool no_segments = true;
  size_t frames = 0;     ///< predicted frames evaluated
  size_t gt_frames = 0;
  size_t rpe_pairs = 0;  ///< consecutive frame pairs (k, k+1) both predicted
  double gt_path_length = 0;  ///< [m] over all GT frames
  double covered_path_length = 0;  ///< [m] of GT path from the first to the last predicted frame
  Similarity similarity;      ///< the fitted alignment
  std::vector<SegmentError> segment_errors;
  std::vector<LengthError> per_length;
  std::vector<Eigen::Matrix4d> gt;            ///< rebased GT, every frame
  std::vector<Eigen::Matrix4d> aligned_pred;  ///< rebased and aligned prediction
  std::vector<size_t> pred_frames;
};

/// angle(T) from the diagonal, as the reference does (no re-orthonormalisation).
inline double rotation_angle(const Eigen::Matrix4d& T) {
  const double c = 0.5 * (T(0, 0) + T(1, 1) + T(2, 2) - 1.0);
  return std::acos(std::max(-1.0, std::min(1.0, c)));
}

inline double translation_norm(const Eigen::Matrix4d& T) { return T.topRightCorner<3, 1>().norm(); }

/// d_i: the GT path length from frame 0 to frame i.
inline std::vector<double> trajectory_distances(const std::vector<Eigen::Matrix4d>& gt) {
  std::vector<double> d(gt.size(), 0.0);
  for (size_t i = 1; i < gt.size(); ++i)
    d[i] = d[i - 1] + (gt[i].topRightCorner<3, 1>() - gt[i - 1].topRightCorner<3, 1>()).norm();
  return d;
}

/// Segment errors of an already rebased and aligned pair (`pred_of[i]` = index into `pred` of
/// GT frame i, or −1). The end search stays at the first frame past d_f + L: if that frame is not
/// predicted, the segment is dropped rather than moved.
inline std::vector<SegmentError> segment_errors(const std::vector<Eigen::Matrix4d>& gt,
                                                const std::vector<Eigen::Matrix4d>& pred,
                                                const std::vector<long>& pred_of, const EvalOptions& opt) {
  check(opt.step > 0, "eval: the start-frame step must be positive");
  const std::vector<double> d = trajectory_distances(gt);
  std::vector<SegmentError> out;
  for (size_t f = 0; f < gt.size(); f += opt.step) {
    for (double L : opt.lengths) {
      // d is non-decreasing, so the first e ≥ f with d_e > d_f + L is an upper bound.
      const auto it = std::upper_bound(d.begin() + static_cast<long>(f), d.end(), d[f] + L);
      if (it == d.end()) continue;
      const size_t e = static_cast<size_t>(it - d.begin());
      if (pred_of[f] < 0 || pred_of[e] < 0) continue;
      const Eigen::Matrix4d dg = gt[f].inverse() * gt[e];
      const Eigen::Matrix4d dp = pred[pred_of[f]].inverse() * pred[pred_of[e]];
      const Eigen::Matrix4d E = dp.inverse() * dg;
      SegmentError s;
      s.first_frame = f;
      s.last_frame = e;
      s.length = L;
      s.r_err = rotation_angle(E) / L;
      s.t_err = translation_norm(E) / L;
      s.speed = L / (0.1 * static_cast<double>(e - f + 1));
      out.push_back(s);
    }
  }
  return out;
}

/// Rebases, aligns and scores one prediction.
inline EvalResult evaluate(const TrajectoryPair& pair, const EvalOptions& opt = {}) {
  const size_t N = pair.gt.size(), n = pair.pred.size();
  check(n > 0 && n == pair.pred_frames.size(), "eval: empty or inconsistent prediction");
  EvalResult r;
  r.align = opt.align;
  r.frames = n;
  r.gt_frames = N;
  r.pred_frames = pair.pred_frames;
  std::vector<long> pred_of(N, -1);
  for (size_t j = 0; j < n; ++j) {
    check(pair.pred_frames[j] < N, "eval: predicted frame ", pair.pred_frames[j], " outside the ground truth");
    check(j == 0 || pair.pred_frames[j] > pair.pred_frames[j - 1], "eval: predicted frames must increase");
    pred_of[pair.pred_frames[j]] = static_cast<long>(j);
  }

  // Rebase both to the first predicted frame k0. Every GT frame is rebased (the reference only
  // rebases those in K; no metric depends on the difference, see the README's quirks).
  const size_t k0 = pair.pred_frames.front();
  const Eigen::Matrix4d gt0_inv = pair.gt[k0].inverse(), pred0_inv = pair.pred.front().inverse();
  r.gt.resize(N);
  for (size_t i = 0; i < N; ++i) r.gt[i] = gt0_inv * pair.gt[i];
  r.aligned_pred.resize(n);
  for (size_t j = 0; j < n; ++j) r.aligned_pred[j] = pred0_inv * pair.pred[j];

  std::vector<Eigen::Matrix4d> gt_k(n);
  for (size_t j = 0; j < n; ++j) gt_k[j] = r.gt[pair.pred_frames[j]];
  r.similarity = align_trajectory(r.aligned_pred, gt_k, opt.align);

  r.segment_errors = segment_errors(r.gt, r.aligned_pred, pred_of, opt);
  r.segments = r.segment_errors.size();
  r.no_segments = r.segments == 0;
  if (!r.no_segments) {
    double t_sum = 0, r_sum = 0;
    for (const auto& s : r.segment_errors) {
      t_sum += s.t_err;
      r_sum += s.r_err;
    }
    r.t_err = 100.0 * t_sum / static_cast<double>(r.segments);
    r.r_err = 100.0 * (180.0 / kPi) * r_sum / static_cast<double>(r.segments);
  }
  for (double L : opt.lengths) {
    LengthError le;
    le.length = L;
    for (const auto& s : r.segment_errors)
      if (s.length == L) {
        ++le.count;
        le.t_err += s.t_err;
        le.r_err += s.r_err;
      }
    if (le.count) {
      le.t_err *= 100.0 / static_cast<double>(le.count);
      le.r_err *= 100.0 * (180.0 / kPi) / static_cast<double>(le.count);
    }
    r.per_length.push_back(le);
  }

  double sq = 0;
  for (size_t j = 0; j < n; ++j)
    sq += (gt_k[j].topRightCorner<3, 1>() - r.aligned_pred[j].topRightCorner<3, 1>()).squaredNorm();
  r.ate = std::sqrt(sq / static_cast<double>(n));

  // RPE over consecutive GT frames that are both predicted (the reference looks up k+1 and
  // stops with a KeyError at a gap; coprou skips the pair instead and counts the pairs used).
  double rt = 0, rr = 0;
  for (size_t j = 0; j + 1 < n; ++j) {
    if (pair.pred_frames[j + 1] != pair.pred_frames[j] + 1) continue;
    const Eigen::Matrix4d dg = gt_k[j].inverse() * gt_k[j + 1];
    const Eigen::Matrix4d dp = r.aligned_pred[j].inverse() * r.aligned_pred[j + 1];
    const Eigen::Matrix4d F = dg.inverse() * dp;
    rt += translation_norm(F);
    rr += rotation_angle(F);
    ++r.rpe_pairs;
  }
  if (r.rpe_pairs) {
    r.rpe_trans = rt / static_cast<double>(r.rpe_pairs);
    r.rpe_rot = rr / static_cast<double>(r.rpe_pairs) * 180.0 / kPi;
  }
  const std::vector<double> d = trajectory_distances(r.gt);
  r.gt_path_length = d.back();
  r.covered_path_length = d[pair.pred_frames.back()] - d[k0];
  return r;
}

/// Reads, pairs and evaluates two files.
inline EvalResult evaluate_files(const std::string& gt_path, const std::string& pred_path,
                                 const EvalOptions& opt = {}, const PairingOptions& pairing = {}) {
  const PoseFile gt = read_pose_file(gt_path);
  const PoseFile pred = read_pose_file(pred_path);
  return evaluate(pair_trajectories(gt, pred, pairing), opt);
}

}  // namespace eval
}  // namespace coprou
