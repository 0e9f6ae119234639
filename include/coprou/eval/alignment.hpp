// Aligning a monocular trajectory to the ground truth before it is scored (SPEC §7,
// data/kitti_odom/README.md "Alignment"). Monocular VO has no metric scale, so the reference
// tool fits the prediction's camera positions p_k to the ground-truth positions g_k (every
// predicted frame, the first one included) and then rewrites the predicted poses:
//
//   none        nothing
//   scale       s = Σ p·g / Σ |p|²  (least squares, no centring);  p ← s p, rotations untouched
//   7dof        Umeyama Sim(3) (R, t, c);  p ← c R p + t,  R(P) ← R R(P)
//   6dof        Umeyama with c = 1;        p ← R p + t,    R(P) ← R R(P)
//   scale_7dof  Umeyama's c only;          p ← c p         (R and t discarded)
//
// Umeyama (1991), with μ the means over the n frames:
//   σ² = (1/n) Σ |p − μ_p|²,  C = (1/n) Σ (g − μ_g)(p − μ_p)ᵀ = U D Vᵀ,
//   S = diag(1, 1, −1) if det U · det V < 0 else I   (the reflection fix: a proper rotation),
//   R = U S Vᵀ,  c = tr(D S) / σ²,  t = μ_g − c R μ_p.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/LU>
#include <Eigen/SVD>

#include "coprou/core/error.hpp"

namespace coprou {
namespace eval {

enum class Alignment { none, scale, sim3_7dof, se3_6dof, scale_7dof };

inline Alignment parse_alignment(const std::string& s) {
  if (s == "7dof") return Alignment::sim3_7dof;
  if (s == "6dof") return Alignment::se3_6dof;
  if (s == "scale") return Alignment::scale;
  if (s == "scale_7dof") return Alignment::scale_7dof;
  if (s == "none") return Alignment::none;
  fail("unknown alignment '", s, "' (expected 7dof, 6dof, scale, scale_7dof or none)");
}

inline const char* alignment_name(Alignment a) {
  switch (a) {
    case Alignment::none: return "none";
    case Alignment::scale: return "scale";
    case Alignment::sim3_7dof: return "7dof";
    case Alignment::se3_6dof: return "6dof";
    case Alignment::scale_7dof: return "scale_7dof";
  }
  return "?";
}

/// g ≈ scale · R · p + t.
struct Similarity {
  double scale = 1.0;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

/// Umeyama's least-squares similarity from `src` (p) onto `dst` (g), both 3×n. With `with_scale`
/// false the scale is fixed to 1 (a rigid fit). (Named apart from Eigen::umeyama, which
/// argument-dependent lookup would otherwise pick for Eigen expression arguments.)
inline Similarity umeyama_similarity(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst, bool with_scale) {
  check(src.cols() == dst.cols(), "umeyama_similarity: ", src.cols(), " source points but ", dst.cols(), " targets");
  check(src.cols() >= 1, "umeyama_similarity: no points to align");
  const double n = static_cast<double>(src.cols());
  const Eigen::Vector3d mu_p = src.rowwise().mean(), mu_g = dst.rowwise().mean();
  const Eigen::Matrix3Xd pc = src.colwise() - mu_p, gc = dst.colwise() - mu_g;
  const double sigma2 = pc.squaredNorm() / n;
  const Eigen::Matrix3d C = gc * pc.transpose() / n;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(C, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d& U = svd.matrixU();
  const Eigen::Matrix3d& V = svd.matrixV();
  Eigen::Vector3d S(1, 1, 1);
  if (U.determinant() * V.determinant() < 0) S(2) = -1;
  Similarity sim;
  sim.R = U * S.asDiagonal() * V.transpose();
  if (with_scale) {
    // A prediction that does not move at all (σ² = 0) has no scale to recover.
    check(sigma2 > 0, "alignment: the predicted positions are all identical, no scale can be fitted");
    sim.scale = svd.singularValues().dot(S) / sigma2;
  }
  sim.t = mu_g - sim.scale * sim.R * mu_p;
  return sim;
}

/// Fits the chosen alignment on the positions of `pred` against `gt` (paired by index) and
/// applies it to `pred` in place. Returns the fitted similarity (for `scale` and `scale_7dof`
/// only its scale is applied; R and t are reported as identity/zero for those modes).
inline Similarity align_trajectory(std::vector<Eigen::Matrix4d>& pred, const std::vector<Eigen::Matrix4d>& gt,
                                   Alignment mode) {
  check(pred.size() == gt.size(), "align: ", pred.size(), " predicted poses but ", gt.size(), " ground-truth poses");
  Similarity sim;
  if (mode == Alignment::none || pred.empty()) return sim;
  if (mode == Alignment::scale) {
    double num = 0, den = 0;
    for (size_t k = 0; k < pred.size(); ++k) {
      num += pred[k].topRightCorner<3, 1>().dot(gt[k].topRightCorner<3, 1>());
      den += pred[k].topRightCorner<3, 1>().squaredNorm();
    }
    check(den > 0, "align scale: every predicted position is zero, no scale can be fitted");
    sim.scale = num / den;
    for (auto& P : pred) P.topRightCorner<3, 1>() *= sim.scale;
    return sim;
  }
  Eigen::Matrix3Xd p(3, pred.size()), g(3, pred.size());
  for (size_t k = 0; k < pred.size(); ++k) {
    p.col(k) = pred[k].topRightCorner<3, 1>();
    g.col(k) = gt[k].topRightCorner<3, 1>();
  }
  sim = umeyama_similarity(p, g, mode != Alignment::se3_6dof);
  // The reference order: scale the translation first, then left-multiply by [R t; 0 1].
  for (auto& P : pred) P.topRightCorner<3, 1>() *= sim.scale;
  if (mode == Alignment::scale_7dof) {
    sim.R.setIdentity();
    sim.t.setZero();
    return sim;
  }
  Eigen::Matrix4d A = Eigen::Matrix4d::Identity();
  A.topLeftCorner<3, 3>() = sim.R;
  A.topRightCorner<3, 1>() = sim.t;
  for (auto& P : pred) P = A * P;
  return sim;
}

}  // namespace eval
}  // namespace coprou
