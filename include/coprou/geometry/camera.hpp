// Pinhole intrinsics K (3x3, pixels) and how image operations change them (SPEC §2): resizing by
// (sx, sy) scales row 0 by sx and row 1 by sy; a horizontal flip sets cx ← W − cx (the released
// loader); a crop at (ox, oy) subtracts the offset from the principal point.
#pragma once

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

template <typename T>
struct Intrinsics {
  T fx = 1, fy = 1, cx = 0, cy = 0;

  static Intrinsics from_matrix(const Mat3<T>& K) {
    Intrinsics k;
    k.fx = K(0, 0);
    k.fy = K(1, 1);
    k.cx = K(0, 2);
    k.cy = K(1, 2);
    return k;
  }
  Mat3<T> matrix() const {
    Mat3<T> K;
    K << fx, T(0), cx, T(0), fy, cy, T(0), T(0), T(1);
    return K;
  }
};

/// K of batch item b from a [B,3,3] tensor.
template <typename T>
Mat3<T> intrinsics_at(const Tensor3<T>& K, Index b) {
  Mat3<T> m;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m(r, c) = K(b, r, c);
  return m;
}

/// Checks that K is a usable pinhole matrix (finite, positive focal lengths, last row 0 0 1).
template <typename T>
void check_intrinsics(const Mat3<T>& K, const std::string& name) {
  for (int i = 0; i < 9; ++i)
    check(std::isfinite(static_cast<double>(K.data()[i])), name, ": intrinsics contain NaN or Inf");
  check(K(0, 0) > 0 && K(1, 1) > 0, name, ": focal lengths must be positive");
  check(K(2, 0) == 0 && K(2, 1) == 0 && K(2, 2) == 1, name, ": the last row of K must be (0, 0, 1)");
}

template <typename T>
Mat3<T> scale_intrinsics(const Mat3<T>& K, T sx, T sy) {
  Mat3<T> out = K;
  out.row(0) *= sx;
  out.row(1) *= sy;
  return out;
}

template <typename T>
Mat3<T> crop_intrinsics(const Mat3<T>& K, T ox, T oy) {
  Mat3<T> out = K;
  out(0, 2) -= ox;
  out(1, 2) -= oy;
  return out;
}

/// Horizontal flip of an image `width` pixels wide, as the released loader does (cx ← W − cx).
template <typename T>
Mat3<T> flip_intrinsics(const Mat3<T>& K, T width) {
  Mat3<T> out = K;
  out(0, 2) = width - K(0, 2);
  return out;
}

/// K⁻¹ of a pinhole K in closed form.
template <typename T>
Mat3<T> invert_intrinsics(const Mat3<T>& K) {
  return K.inverse();
}

}  // namespace coprou
