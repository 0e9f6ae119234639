// Pose vectors [tx ty tz rx ry rz] ↔ rigid transforms [R | t], with the Jacobians of R.
// Conventions (SPEC §2): R = Rx(rx)·Ry(ry)·Rz(rz), each the standard right-handed rotation; a pose
// T_{t→t'} maps a point X of the target camera to R·X + t in the reference camera. Axis-angle
// (Rodrigues: the rotation by |ω| about ω/|ω|) is the alternative parameterisation.
#pragma once

#include <array>
#include <cmath>

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

enum class RotationParam { euler, axis_angle };

inline RotationParam parse_rotation_param(const std::string& s) {
  if (s == "euler") return RotationParam::euler;
  if (s == "axis_angle" || s == "axis-angle") return RotationParam::axis_angle;
  fail("unknown rotation parameterisation '", s, "' (expected euler or axis_angle)");
}

/// A rigid transform with the derivatives of R with respect to the three rotation parameters.
template <typename T>
struct RigidTransform {
  Mat3<T> R = Mat3<T>::Identity();
  Vec3<T> t = Vec3<T>::Zero();
  std::array<Mat3<T>, 3> dR{};  ///< ∂R/∂(rx, ry, rz) (or ∂R/∂ω_i for axis-angle)

  Vec3<T> apply(const Vec3<T>& x) const { return R * x + t; }
  Mat34<T> matrix() const {
    Mat34<T> m;
    m.template leftCols<3>() = R;
    m.col(3) = t;
    return m;
  }
};

template <typename T>
Mat3<T> skew(const Vec3<T>& w) {
  Mat3<T> m;
  m << T(0), -w.z(), w.y(), w.z(), T(0), -w.x(), -w.y(), w.x(), T(0);
  return m;
}

/// R = Rx(rx)·Ry(ry)·Rz(rz) and, if `jac` is given, ∂R/∂rx, ∂R/∂ry, ∂R/∂rz.
template <typename T>
Mat3<T> euler_to_rotation(T rx, T ry, T rz, std::array<Mat3<T>, 3>* jac = nullptr) {
  using std::cos;
  using std::sin;
  const T cx = cos(rx), sx = sin(rx), cy = cos(ry), sy = sin(ry), cz = cos(rz), sz = sin(rz);
  Mat3<T> Rx, Ry, Rz;
  Rx << T(1), T(0), T(0), T(0), cx, -sx, T(0), sx, cx;
  Ry << cy, T(0), sy, T(0), T(1), T(0), -sy, T(0), cy;
  Rz << cz, -sz, T(0), sz, cz, T(0), T(0), T(0), T(1);
  if (jac) {
    Mat3<T> dRx, dRy, dRz;
    dRx << T(0), T(0), T(0), T(0), -sx, -cx, T(0), cx, -sx;
    dRy << -sy, T(0), cy, T(0), T(0), T(0), -cy, T(0), -sy;
    dRz << -sz, -cz, T(0), cz, -sz, T(0), T(0), T(0), T(0);
    (*jac)[0] = dRx * Ry * Rz;
    (*jac)[1] = Rx * dRy * Rz;
    (*jac)[2] = Rx * Ry * dRz;
  }
  return Rx * Ry * Rz;
}

/// Rodrigues' formula and, if `jac` is given, ∂R/∂ω_i (Gallego & Yezzi 2015:
/// ∂R/∂ω_i = (ω_i[ω]× + [ω × (I − R)e_i]×) R / |ω|², and [e_i]× at ω = 0).
template <typename T>
Mat3<T> axis_angle_to_rotation(const Vec3<T>& w, std::array<Mat3<T>, 3>* jac = nullptr) {
  const T theta2 = w.squaredNorm();
  const Mat3<T> K = skew(w);
  Mat3<T> R;
  if (theta2 < T(1e-20)) {
    R = Mat3<T>::Identity() + K;
    if (jac)
      for (int i = 0; i < 3; ++i) (*jac)[i] = skew<T>(Vec3<T>::Unit(i));
    return R;
  }
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T theta = sqrt(theta2);
  R = Mat3<T>::Identity() + (sin(theta) / theta) * K + ((T(1) - cos(theta)) / theta2) * (K * K);
  if (jac) {
    const Mat3<T> I_minus_R = Mat3<T>::Identity() - R;
    for (int i = 0; i < 3; ++i) {
      const Vec3<T> v = w.cross(I_minus_R.col(i));
      (*jac)[i] = (w(i) * K + skew(v)) * R / theta2;
    }
  }
  return R;
}

/// The pose vector `p` = [tx ty tz r0 r1 r2] as [R | t] (translation first, SPEC §2).
template <typename T>
RigidTransform<T> pose_vec2mat(const T* p, RotationParam param = RotationParam::euler, bool with_jacobian = true) {
  RigidTransform<T> X;
  X.t = Vec3<T>(p[0], p[1], p[2]);
  std::array<Mat3<T>, 3>* jac = with_jacobian ? &X.dR : nullptr;
  if (param == RotationParam::euler)
    X.R = euler_to_rotation<T>(p[3], p[4], p[5], jac);
  else
    X.R = axis_angle_to_rotation<T>(Vec3<T>(p[3], p[4], p[5]), jac);
  return X;
}

/// Euler angles (rx, ry, rz) of R = Rx·Ry·Rz (the inverse of euler_to_rotation for |ry| < π/2).
template <typename T>
Vec3<T> rotation_to_euler(const Mat3<T>& R) {
  using std::asin;
  using std::atan2;
  const T sy = std::max(T(-1), std::min(T(1), R(0, 2)));
  return Vec3<T>(atan2(-R(1, 2), R(2, 2)), asin(sy), atan2(-R(0, 1), R(0, 0)));
}

/// Axis-angle vector of R (the inverse of axis_angle_to_rotation for angles below π).
template <typename T>
Vec3<T> rotation_to_axis_angle(const Mat3<T>& R) {
  const Eigen::AngleAxis<T> aa(R);
  return aa.axis() * aa.angle();
}

/// [R | t] → pose vector in the chosen parameterisation.
template <typename T>
Vec6<T> mat2pose_vec(const Mat3<T>& R, const Vec3<T>& t, RotationParam param = RotationParam::euler) {
  Vec6<T> p;
  p.template head<3>() = t;
  p.template tail<3>() = param == RotationParam::euler ? rotation_to_euler(R) : rotation_to_axis_angle(R);
  return p;
}

/// 4x4 homogeneous form of [R | t].
template <typename T>
Eigen::Matrix<T, 4, 4> to_homogeneous(const Mat3<T>& R, const Vec3<T>& t) {
  Eigen::Matrix<T, 4, 4> m = Eigen::Matrix<T, 4, 4>::Identity();
  m.template topLeftCorner<3, 3>() = R;
  m.template topRightCorner<3, 1>() = t;
  return m;
}

/// Inverse of a rigid 4x4 transform: [Rᵀ | −Rᵀt].
template <typename T>
Eigen::Matrix<T, 4, 4> invert_rigid(const Eigen::Matrix<T, 4, 4>& m) {
  Eigen::Matrix<T, 4, 4> inv = Eigen::Matrix<T, 4, 4>::Identity();
  const Mat3<T> Rt = m.template topLeftCorner<3, 3>().transpose();
  inv.template topLeftCorner<3, 3>() = Rt;
  inv.template topRightCorner<3, 1>() = -Rt * m.template topRightCorner<3, 1>();
  return inv;
}

}  // namespace coprou
