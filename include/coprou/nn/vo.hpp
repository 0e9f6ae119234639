// Visual odometry with the PoseNet, as the released test_vo.py (SPEC §6, parity/posenet-s3):
//   input  = [(I_t/255 − 0.45)/0.225 ; (I_t+1/255 − 0.45)/0.225]       // [1,6,H,W]
//   p      = PoseNet(input) (evaluation mode) = [tx ty tz rx ry rz]
//   T_t    = [R | t], R = (Rx(rx)·Ry(ry))·Rz(rz) in the network's scalar type, widened to double
//   G_0 = I,  G_t+1 = G_t · T_t⁻¹  (a general 4×4 inverse in double, as np.linalg.inv)
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include <Eigen/Dense>

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/geometry/pose.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"

namespace coprou {
namespace nn {

// The image preparation used here lives in io/image_prep.hpp; these keep the nn:: names working.
using ::coprou::normalize_image;
using ::coprou::normalize_pixel;
using ::coprou::resize_image_bilinear;

/// [R | t] of a pose vector computed in T (as the reference's float32 matrices), as a double 4×4.
template <typename T>
Eigen::Matrix4d pose_vector_to_matrix(const T* p) {
  const RigidTransform<T> X = pose_vec2mat<T>(p, RotationParam::euler, false);
  return to_homogeneous<T>(X.R, X.t).template cast<double>();
}

/// Chains relative poses T_t (target t → t+1) into camera-to-world poses: G_t+1 = G_t · T_t⁻¹.
class TrajectoryChain {
 public:
  TrajectoryChain() { poses_.push_back(Eigen::Matrix4d::Identity()); }
  void push(const Eigen::Matrix4d& T_rel) { poses_.push_back(poses_.back() * T_rel.inverse()); }
  const std::vector<Eigen::Matrix4d>& poses() const { return poses_; }
  std::vector<Eigen::Matrix<double, 3, 4>> top_rows() const {
    std::vector<Eigen::Matrix<double, 3, 4>> out;
    for (const auto& G : poses_) out.push_back(G.topRows<3>());
    return out;
  }

 private:
  std::vector<Eigen::Matrix4d> poses_;
};

}  // namespace nn
}  // namespace coprou
