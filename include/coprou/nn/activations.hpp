// Elementwise activations. Each backward uses the forward's OUTPUT y (so the input need not be
// kept, and forward may run in place):
//   ReLU     y = max(x, 0)                    dy/dx = [y > 0]
//   ELU      y = x (x > 0), eˣ − 1 (x ≤ 0)    dy/dx = 1 (y > 0), y + 1 (y ≤ 0)   (α = 1)
//   Sigmoid  y = 1/(1 + e⁻ˣ)                  dy/dx = y(1 − y)
// Backward accumulates: dx += dy · dy/dx.  Shapes: any rank-4 tensor, dx/dy/y the same shape.
#pragma once

#include <algorithm>
#include <cmath>

#include <Eigen/Core>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

namespace detail {
template <typename T, typename Fn>
void elementwise(Index n, Fn&& fn) {
  const Index chunk = 1 << 14;
  parallel_for((n + chunk - 1) / chunk, [&](int64_t k) {
    const Index end = std::min<Index>(n, (k + 1) * chunk);
    for (Index i = k * chunk; i < end; ++i) fn(i);
  });
}
// b[i] = ELU(a[i]) for i in [0, n) (b may be a). Built for AVX2 or wider: Eigen's vectorised
// expm1 on the non-positive part (libm's scalar expm1f was 3 % of a demo training step; this is
// 3.3× faster with AVX-512). Eigen's expm1 is its own (exp, then a log correction): within 2 ulp of
// std::expm1. With SSE only, 4 lanes of it are slower than libm (2× in a test), so such builds
// keep std::expm1.
template <typename T>
void elu_range(const T* a, T* b, Index n) {
#if defined(__AVX2__) || defined(__AVX512F__)
  using Array = Eigen::Array<T, Eigen::Dynamic, 1>;
  constexpr Index kBlock = 256;
  T e[kBlock];
  for (Index s = 0; s < n; s += kBlock) {
    const Index m = std::min(kBlock, n - s);
    // expm1 of min(x, 0) (no overflow for large x), then a blend GCC vectorises (Eigen's select
    // does not); `x <= 0` is false for a NaN, which therefore stays a NaN.
    Eigen::Map<Array>(e, m) = Eigen::Map<const Array>(a + s, m).min(T(0)).expm1();
    const T* x = a + s;
    T* y = b + s;
    for (Index i = 0; i < m; ++i) y[i] = x[i] <= T(0) ? e[i] : x[i];
  }
#else
  for (Index i = 0; i < n; ++i) b[i] = a[i] > T(0) ? a[i] : std::expm1(a[i]);
#endif
}
}  // namespace detail

template <typename T, int R>
void relu_forward(const Tensor<T, R>& x, Tensor<T, R>& y) {
  ensure_shape(y, dims_of(x));
  const T* a = x.data();
  T* b = y.data();
  detail::elementwise<T>(x.size(), [&](Index i) { b[i] = a[i] > T(0) ? a[i] : T(0); });
}
template <typename T, int R>
void relu_inplace(Tensor<T, R>& x) {
  T* a = x.data();
  detail::elementwise<T>(x.size(), [&](Index i) { a[i] = a[i] > T(0) ? a[i] : T(0); });
}
template <typename T, int R>
void relu_backward(const Tensor<T, R>& y, const Tensor<T, R>& dy, Tensor<T, R>& dx) {
  expect_shape(dx, dims_of(y), "relu_backward: dx");
  const T *o = y.data(), *g = dy.data();
  T* d = dx.data();
  detail::elementwise<T>(y.size(), [&](Index i) { d[i] += o[i] > T(0) ? g[i] : T(0); });
}
/// dy ← dy·[y > 0] in place (the ReLU backward when dy is scratch owned by the caller).
template <typename T, int R>
void relu_mask_inplace(const Tensor<T, R>& y, Tensor<T, R>& dy) {
  const T* o = y.data();
  T* g = dy.data();
  detail::elementwise<T>(y.size(), [&](Index i) { g[i] = o[i] > T(0) ? g[i] : T(0); });  // a select: vectorises
}

template <typename T, int R>
void elu_forward(const Tensor<T, R>& x, Tensor<T, R>& y) {
  ensure_shape(y, dims_of(x));
  const T* a = x.data();
  T* b = y.data();
  parallel_range(x.size(), [&](int64_t s, int64_t e) { detail::elu_range(a + s, b + s, e - s); });
}
template <typename T, int R>
void elu_backward(const Tensor<T, R>& y, const Tensor<T, R>& dy, Tensor<T, R>& dx) {
  expect_shape(dx, dims_of(y), "elu_backward: dx");
  const T *o = y.data(), *g = dy.data();
  T* d = dx.data();
  detail::elementwise<T>(y.size(), [&](Index i) { d[i] += o[i] > T(0) ? g[i] : g[i] * (o[i] + T(1)); });
}

template <typename T, int R>
void elu_inplace(Tensor<T, R>& x) {
  T* a = x.data();
  parallel_range(x.size(), [&](int64_t s, int64_t e) { detail::elu_range(a + s, a + s, e - s); });
}
/// dy ← dy·ELU'(x) in place, from the output y.
template <typename T, int R>
void elu_mask_inplace(const Tensor<T, R>& y, Tensor<T, R>& dy) {
  const T* o = y.data();
  T* g = dy.data();
  detail::elementwise<T>(y.size(), [&](Index i) { g[i] = o[i] > T(0) ? g[i] : g[i] * (o[i] + T(1)); });
}

template <typename T, int R>
void sigmoid_inplace(Tensor<T, R>& x) {
  T* a = x.data();
  detail::elementwise<T>(x.size(), [&](Index i) { a[i] = T(1) / (T(1) + std::exp(-a[i])); });
}

template <typename T, int R>
void sigmoid_forward(const Tensor<T, R>& x, Tensor<T, R>& y) {
  ensure_shape(y, dims_of(x));
  const T* a = x.data();
  T* b = y.data();
  detail::elementwise<T>(x.size(), [&](Index i) { b[i] = T(1) / (T(1) + std::exp(-a[i])); });
}
template <typename T, int R>
void sigmoid_backward(const Tensor<T, R>& y, const Tensor<T, R>& dy, Tensor<T, R>& dx) {
  expect_shape(dx, dims_of(y), "sigmoid_backward: dx");
  const T *o = y.data(), *g = dy.data();
  T* d = dx.data();
  detail::elementwise<T>(y.size(), [&](Index i) { d[i] += g[i] * o[i] * (T(1) - o[i]); });
}

}  // namespace nn
}  // namespace coprou
