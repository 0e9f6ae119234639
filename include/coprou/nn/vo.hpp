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

namespace coprou {
namespace nn {

/// The normalised value of an 8-bit pixel, each step rounded to T as the float32 reference does:
/// a = v/255, b = a − 0.45, c = b/0.225 (true divisions).
template <typename T>
T normalize_pixel(uint8_t v) {
  const T a = T(v) / T(255);
  const T b = a - T(0.45);
  return b / T(0.225);
}

/// Writes the RGB image as three normalised CHW planes at `out` ([3,H,W]).
template <typename T>
void normalize_image(const Image8& img, T* out) {
  check(img.channels == 3, "normalize_image: expected an RGB image");
  T lut[256];
  for (int v = 0; v < 256; ++v) lut[v] = normalize_pixel<T>(static_cast<uint8_t>(v));
  const size_t HW = static_cast<size_t>(img.width) * img.height;
  for (size_t i = 0; i < HW; ++i)
    for (int c = 0; c < 3; ++c) out[c * HW + i] = lut[img.pixels[i * 3 + c]];
}

/// Bilinear resize of an 8-bit image (half-pixel centres, like OpenCV's INTER_LINEAR), rounded
/// to 8 bits. The released loader uses PIL's Lanczos instead; resized inputs therefore differ
/// slightly from the reference (images already at the network size are used unchanged).
inline Image8 resize_image_bilinear(const Image8& src, int width, int height) {
  check(width > 0 && height > 0, "resize_image_bilinear: invalid size ", width, "x", height);
  Image8 dst;
  dst.width = width;
  dst.height = height;
  dst.channels = src.channels;
  dst.pixels.resize(static_cast<size_t>(width) * height * src.channels);
  auto tap = [](int d, int in, int out, int& i0, int& i1, double& w) {
    double s = (d + 0.5) * double(in) / double(out) - 0.5;
    if (s < 0) s = 0;
    i0 = std::min(static_cast<int>(s), in - 1);
    i1 = std::min(i0 + 1, in - 1);
    w = s - i0;
  };
  for (int y = 0; y < height; ++y) {
    int y0, y1;
    double wy;
    tap(y, src.height, height, y0, y1, wy);
    for (int x = 0; x < width; ++x) {
      int x0, x1;
      double wx;
      tap(x, src.width, width, x0, x1, wx);
      for (int c = 0; c < src.channels; ++c) {
        const double v = (1 - wy) * ((1 - wx) * src.at(y0, x0, c) + wx * src.at(y0, x1, c)) +
                         wy * ((1 - wx) * src.at(y1, x0, c) + wx * src.at(y1, x1, c));
        dst.at(y, x, c) = static_cast<uint8_t>(std::min(255.0, std::max(0.0, std::round(v))));
      }
    }
  }
  return dst;
}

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
