// Learning diagnostics beside the KITTI metrics, because a constant bias can fake some metrics
// (a network that always predicts "forward" gets a decent ATE after 7-dof alignment on a
// straight road). All of them compare per-frame relative motions T_t = G_{t+1}⁻¹·G_t (camera t →
// camera t+1, the PoseNet's convention, SPEC §2):
//   fwd_cos   median over frames of cos∠(t_pred, t_true)                     1 = right direction
//   rev_cos   median of cos∠(t_pred(t, t+1), −t_pred(t+1, t)): the network run on the reversed
//             pair must predict the opposite motion; a constant forward bias scores −1
//   yaw_corr  Pearson correlation of predicted and true per-frame yaw (rotation about camera y)
//   yaw_gain  least-squares gain g of yaw_pred ≈ g·yaw_true (1 = right magnitude)
//   planar_*  t_err and ATE of trajectories rebuilt from (x, z, yaw) of every relative motion
//             alone, so a pitch/roll bias does not dominate
// and the AUROC of a per-pixel score for separating positive (moving-object) pixels.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include <Eigen/Dense>

#include "coprou/eval/kitti_metrics.hpp"

namespace coprou {
namespace eval {

inline double median_value(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

inline double cosine(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  const double na = a.norm(), nb = b.norm();
  if (na == 0 || nb == 0) return 0;
  return a.dot(b) / (na * nb);
}

/// Rotation about the camera's y axis (yaw for a camera with y down, z forward).
inline double yaw_of(const Eigen::Matrix4d& T) { return std::atan2(T(0, 2), T(2, 2)); }

/// Relative motions camera t → t+1 of a camera-to-world trajectory.
inline std::vector<Eigen::Matrix4d> relative_motions(const std::vector<Eigen::Matrix4d>& G) {
  std::vector<Eigen::Matrix4d> out;
  for (size_t t = 0; t + 1 < G.size(); ++t) out.push_back(G[t + 1].inverse() * G[t]);
  return out;
}

/// Chains relative motions into camera-to-world poses: G_0 = I, G_{t+1} = G_t · T_t⁻¹.
inline std::vector<Eigen::Matrix4d> chain_motions(const std::vector<Eigen::Matrix4d>& T) {
  std::vector<Eigen::Matrix4d> G{Eigen::Matrix4d::Identity()};
  for (const auto& m : T) G.push_back(G.back() * m.inverse());
  return G;
}

/// The motion with only its x, z translation and its yaw kept.
inline Eigen::Matrix4d planar_motion(const Eigen::Matrix4d& T) {
  const double yaw = yaw_of(T), c = std::cos(yaw), s = std::sin(yaw);
  Eigen::Matrix4d P = Eigen::Matrix4d::Identity();
  P(0, 0) = c, P(0, 2) = s, P(2, 0) = -s, P(2, 2) = c;
  P(0, 3) = T(0, 3), P(2, 3) = T(2, 3);
  return P;
}

struct MotionDiagnostics {
  double fwd_cos = std::numeric_limits<double>::quiet_NaN();
  double rev_cos = std::numeric_limits<double>::quiet_NaN();
  double yaw_corr = std::numeric_limits<double>::quiet_NaN();
  double yaw_gain = std::numeric_limits<double>::quiet_NaN();
  double planar_t_err = std::numeric_limits<double>::quiet_NaN();
  double planar_ate = std::numeric_limits<double>::quiet_NaN();
};

/// pred[t], truth[t]: motions camera t → t+1; reversed[t] (optional, may be empty): the
/// prediction for the pair (t+1, t), i.e. camera t+1 → t.
inline MotionDiagnostics motion_diagnostics(const std::vector<Eigen::Matrix4d>& pred,
                                            const std::vector<Eigen::Matrix4d>& truth,
                                            const std::vector<Eigen::Matrix4d>& reversed) {
  check(pred.size() == truth.size() && !pred.empty(), "motion_diagnostics: ", pred.size(), " predicted and ",
        truth.size(), " true motions");
  MotionDiagnostics d;
  std::vector<double> fwd, rev;
  double sp = 0, st = 0, spp = 0, stt = 0, spt = 0;
  const double n = double(pred.size());
  for (size_t t = 0; t < pred.size(); ++t) {
    fwd.push_back(cosine(pred[t].topRightCorner<3, 1>(), truth[t].topRightCorner<3, 1>()));
    if (!reversed.empty()) rev.push_back(cosine(pred[t].topRightCorner<3, 1>(), -reversed[t].topRightCorner<3, 1>()));
    const double yp = yaw_of(pred[t]), yt = yaw_of(truth[t]);
    sp += yp, st += yt, spp += yp * yp, stt += yt * yt, spt += yp * yt;
  }
  d.fwd_cos = median_value(fwd);
  if (!reversed.empty()) d.rev_cos = median_value(rev);
  const double cov = spt / n - (sp / n) * (st / n), vp = spp / n - (sp / n) * (sp / n), vt = stt / n - (st / n) * (st / n);
  d.yaw_corr = (vp > 0 && vt > 0) ? cov / std::sqrt(vp * vt) : 0.0;
  d.yaw_gain = stt > 0 ? spt / stt : std::numeric_limits<double>::quiet_NaN();
  std::vector<Eigen::Matrix4d> pp, pt;
  for (size_t t = 0; t < pred.size(); ++t) {
    pp.push_back(planar_motion(pred[t]));
    pt.push_back(planar_motion(truth[t]));
  }
  TrajectoryPair pair;
  pair.gt = chain_motions(pt);
  pair.pred = chain_motions(pp);
  for (size_t i = 0; i < pair.pred.size(); ++i) pair.pred_frames.push_back(i);
  const EvalResult r = evaluate(pair);
  d.planar_ate = r.ate;
  if (!r.no_segments) d.planar_t_err = r.t_err;
  return d;
}

/// Area under the ROC curve of `score` for telling positives from negatives (the Mann–Whitney
/// statistic, ties counted ½). NaN when either class is empty.
inline double auroc(const std::vector<float>& score, const std::vector<uint8_t>& positive) {
  std::vector<std::pair<float, uint8_t>> v;
  v.reserve(score.size());
  for (size_t i = 0; i < score.size(); ++i) v.emplace_back(score[i], positive[i] ? 1 : 0);
  std::sort(v.begin(), v.end());
  double n_pos = 0, n_neg = 0, rank_sum = 0;
  for (size_t i = 0; i < v.size();) {
    size_t j = i;
    while (j < v.size() && v[j].first == v[i].first) ++j;
    const double mid_rank = 0.5 * double(i + 1 + j);  // ranks i+1 … j share their mean
    for (size_t k = i; k < j; ++k) {
      if (v[k].second) {
        rank_sum += mid_rank;
        ++n_pos;
      } else {
        ++n_neg;
      }
    }
    i = j;
  }
  if (n_pos == 0 || n_neg == 0) return std::numeric_limits<double>::quiet_NaN();
  return (rank_sum - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg);
}

}  // namespace eval
}  // namespace coprou
