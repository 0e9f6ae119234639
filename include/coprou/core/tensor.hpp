// Tensor aliases and shape checks. One representation everywhere: Eigen::Tensor in row-major
// (C) order, so NCHW data is contiguous exactly as in PyTorch and `.data()` can be mapped for
// GEMMs. Hot loops index the raw buffer; `Eigen::Map` wraps it for matrix products.
#pragma once

#include <Eigen/Dense>
#include <array>
#include <cstdint>
#include <initializer_list>
#include <sstream>
#include <string>
#include <unsupported/Eigen/CXX11/Tensor>
#include <vector>

#include "coprou/core/error.hpp"

/// Forces the small per-pixel helpers of the loss kernels inline (GCC and Clang otherwise leave
/// some out of line in the fused kernel's long row loops, and their calls dominate).
#if defined(__GNUC__)
#define COPROU_INLINE inline __attribute__((always_inline))
#else
#define COPROU_INLINE inline
#endif
/// `omp simd` on a loop whose iterations are independent (the vectoriser then skips its alias
/// run-time checks and cost doubts); nothing without OpenMP.
#if defined(_OPENMP)
#define COPROU_SIMD _Pragma("omp simd")
#else
#define COPROU_SIMD
#endif

namespace coprou {

using Index = Eigen::Index;

template <typename T, int Rank>
using Tensor = Eigen::Tensor<T, Rank, Eigen::RowMajor>;
template <typename T>
using Tensor1 = Tensor<T, 1>;
template <typename T>
using Tensor2 = Tensor<T, 2>;
template <typename T>
using Tensor3 = Tensor<T, 3>;
/// NCHW images, depths, uncertainties, feature maps.
template <typename T>
using Tensor4 = Tensor<T, 4>;

template <typename T>
using Mat3 = Eigen::Matrix<T, 3, 3>;
template <typename T>
using Vec3 = Eigen::Matrix<T, 3, 1>;
template <typename T>
using Vec6 = Eigen::Matrix<T, 6, 1>;
/// [R | t] as a 3x4 matrix.
template <typename T>
using Mat34 = Eigen::Matrix<T, 3, 4>;

/// A shape of a given rank. `ShapeOf<Rank>` in a parameter is a non-deduced context, so the rank
/// comes from the tensor argument and a brace list `{B, 1, H, W}` works as the shape.
template <int Rank>
using Shape = std::array<Index, static_cast<size_t>(Rank)>;
template <int Rank>
struct ShapeOfRank {
  using type = Shape<Rank>;
};
template <int Rank>
using ShapeOf = typename ShapeOfRank<Rank>::type;

template <typename Dims>
std::string shape_string(const Dims& dims) {
  std::ostringstream os;
  os << '[';
  for (size_t i = 0; i < static_cast<size_t>(dims.size()); ++i) os << (i ? "," : "") << dims[i];
  os << ']';
  return os.str();
}

/// Shape as a std::vector (for messages and .npy headers).
template <typename T, int Rank>
std::vector<int64_t> shape_of(const Tensor<T, Rank>& t) {
  std::vector<int64_t> s(Rank);
  for (int i = 0; i < Rank; ++i) s[i] = t.dimension(i);
  return s;
}

/// Throws unless `t` has exactly `expected` as its shape; -1 in `expected` matches any extent.
template <typename T, int Rank>
void check_shape(const Tensor<T, Rank>& t, const ShapeOf<Rank>& expected, const std::string& name) {
  bool ok = true;
  for (int i = 0; i < Rank; ++i)
    if (expected[i] >= 0 && t.dimension(i) != expected[i]) ok = false;
  if (!ok) fail(name, ": expected shape ", shape_string(expected), ", got ", shape_string(shape_of(t)));
}

/// Resizes `t` to `dims` (no allocation if the size is unchanged) and sets it to zero.
template <typename T, int Rank>
void resize_zero(Tensor<T, Rank>& t, const ShapeOf<Rank>& dims) {
  bool same = true;
  for (int i = 0; i < Rank; ++i) same = same && t.dimension(i) == dims[i];
  if (!same) t.resize(dims);
  t.setZero();
}

/// Resizes without clearing (no allocation when the shape is unchanged).
template <typename T, int Rank>
void ensure_shape(Tensor<T, Rank>& t, const ShapeOf<Rank>& dims) {
  bool same = true;
  for (int i = 0; i < Rank; ++i) same = same && t.dimension(i) == dims[i];
  if (!same) t.resize(dims);
}

template <typename T, int Rank>
Shape<Rank> dims_of(const Tensor<T, Rank>& t) {
  Shape<Rank> d;
  for (int i = 0; i < Rank; ++i) d[i] = t.dimension(i);
  return d;
}

/// Casts a tensor to another scalar type (used at the boundary, e.g. float64 files → float).
template <typename To, typename From, int Rank>
Tensor<To, Rank> cast_tensor(const Tensor<From, Rank>& t) {
  Tensor<To, Rank> out(dims_of(t));
  for (Index i = 0; i < t.size(); ++i) out.data()[i] = static_cast<To>(t.data()[i]);
  return out;
}

/// Which per-thread scratch buffer (thread_buffer) a caller uses: buffers of different slots are
/// distinct, so code that holds one while it calls code that takes another uses its own slot.
enum class ThreadBufferSlot { gemm_lhs, gemm_rhs, winograd_plane, winograd_rows, winograd_weights, conv_phases,
                              conv_band, conv_direct, ssim, fused_loss, smoothness };

/// A per-thread buffer of at least n scalars for `slot`, aligned for Eigen's packets, grown (the
/// old one freed first, so the peak is the new size) and never shrunk: no allocation once every
/// size has been seen. Contents unspecified.
template <typename T, ThreadBufferSlot slot>
T* thread_buffer(Index n) {
  thread_local std::vector<T, Eigen::aligned_allocator<T>> buffer;
  if (static_cast<Index>(buffer.size()) < n) {
    buffer.clear();
    buffer.shrink_to_fit();
    buffer.resize(static_cast<size_t>(n));
  }
  return buffer.data();
}

}  // namespace coprou
