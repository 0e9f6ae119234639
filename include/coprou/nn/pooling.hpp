// Max pooling (ResNet's 3×3, stride 2, padding 1) and the spatial mean.
//   maxpool:  y[b,c,oy,ox] = max over the k×k window at (oy·s − p, ox·s − p) of the cells inside
//             the input (padded cells never win, as PyTorch's −∞ padding); floor rounding
//             Ho = ⌊(H + 2p − k)/s⌋ + 1. The first maximum in row-major window order wins a tie
//             (PyTorch's rule); backward routes dy to that cell: dx[argmax] += dy.
//   mean:     y[b,c] = (1/(H·W)) Σ_{h,w} x[b,c,h,w],   dx[b,c,h,w] += dy[b,c]/(H·W)
#pragma once

#include <algorithm>
#include <cstdint>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

template <typename T>
struct MaxPoolCache {
  Eigen::Tensor<int32_t, 4, Eigen::RowMajor> argmax;  // [B,C,Ho,Wo]: flat index in the H·W plane
  std::array<Index, 4> input_dims{};
};

struct MaxPool2d {
  Index kernel = 3, stride = 2, padding = 1;
  Index out_size(Index n) const { return (n + 2 * padding - kernel) / stride + 1; }

  // x [B,C,H,W] → y [B,C,Ho,Wo]
  template <typename T>
  void forward(const Tensor4<T>& x, Tensor4<T>& y, MaxPoolCache<T>& cache) const {
    const Index B = x.dimension(0), C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
    check(padding * 2 <= kernel && H + 2 * padding >= kernel && W + 2 * padding >= kernel,
          "MaxPool2d: input ", H, "x", W, " too small for the window");
    const Index Ho = out_size(H), Wo = out_size(W);
    ensure_shape(y, {B, C, Ho, Wo});
    cache.argmax.resize(B, C, Ho, Wo);  // no reallocation when the size is unchanged
    cache.input_dims = dims_of(x);
    // Windows wholly inside the input: ox in [x_lo, x_hi) of rows oy in [y_lo, y_hi) (empty
    // ranges when the input is too small); the ResNet case, 3×3 stride 2, without bounds checks.
    const bool fast = kernel == 3 && stride == 2;
    const Index x_lo = (padding + stride - 1) / stride, y_lo = x_lo;
    const Index x_hi = std::max(x_lo, std::min(Wo, (W - kernel + padding) / stride + 1));
    const Index y_hi = std::max(y_lo, std::min(Ho, (H - kernel + padding) / stride + 1));
    parallel_items(B * C, 9 * y.size(), [&](int64_t bc) {
      const T* plane = x.data() + bc * H * W;
      T* out = y.data() + bc * Ho * Wo;
      int32_t* arg = cache.argmax.data() + bc * Ho * Wo;
      auto window = [&](Index oy, Index ox) {  // any window, cells outside skipped
        T best = T(0);
        Index best_i = -1;
        for (Index ky = 0; ky < kernel; ++ky) {
          const Index iy = oy * stride - padding + ky;
          if (iy < 0 || iy >= H) continue;
          for (Index kx = 0; kx < kernel; ++kx) {
            const Index ix = ox * stride - padding + kx;
            if (ix < 0 || ix >= W) continue;
            const T v = plane[iy * W + ix];
            if (best_i < 0 || v > best) {
              best = v;
              best_i = iy * W + ix;
            }
          }
        }
        out[oy * Wo + ox] = best;
        arg[oy * Wo + ox] = static_cast<int32_t>(best_i);
      };
      for (Index oy = 0; oy < Ho; ++oy) {
        const bool inside = fast && oy >= y_lo && oy < y_hi;
        for (Index ox = 0; ox < Wo; ++ox) {
          if (inside && ox == x_lo)
            ox = interior_row(plane, W, oy * stride - padding, ox, x_hi, out + oy * Wo, arg + oy * Wo);
          if (ox < Wo) window(oy, ox);
        }
      }
    });
  }

  // 3×3 stride-2 windows of row iy0 … iy0+2 at ox in [lo, hi), all cells inside: the same
  // selection as the general loop (the first maximum in window order; a NaN first cell stays)
  // as selects the vectoriser can take. Returns hi.
  template <typename T>
  Index interior_row(const T* plane, Index W, Index iy0, Index lo, Index hi, T* out, int32_t* arg) const {
    for (Index ox = lo; ox < hi; ++ox) {
      const int32_t base = static_cast<int32_t>(iy0 * W + ox * 2 - padding);  // stride 2: a constant for the vectoriser
      T best = plane[base];
      int32_t bi = base;
      for (int32_t ky = 0; ky < 3; ++ky)
        for (int32_t kx = 0; kx < 3; ++kx) {
          if (ky == 0 && kx == 0) continue;
          const int32_t i = base + ky * static_cast<int32_t>(W) + kx;
          const T v = plane[i];
          const bool take = v > best;
          best = take ? v : best;
          bi = take ? i : bi;
        }
      out[ox] = best;
      arg[ox] = bi;
    }
    return hi;
  }

  // dy [B,C,Ho,Wo]; accumulates into dx [B,C,H,W].
  template <typename T>
  void backward(const Tensor4<T>& dy, Tensor4<T>& dx, const MaxPoolCache<T>& cache) const {
    expect_shape(dx, cache.input_dims, "MaxPool2d backward: dx");
    expect_shape(dy, dims_of(cache.argmax), "MaxPool2d backward: dy");
    const Index BC = dy.dimension(0) * dy.dimension(1), P = dy.dimension(2) * dy.dimension(3);
    const Index HW = cache.input_dims[2] * cache.input_dims[3];
    parallel_items(BC, dy.size(), [&](int64_t bc) {  // windows overlap only within one plane
      const T* g = dy.data() + bc * P;
      const int32_t* arg = cache.argmax.data() + bc * P;
      T* d = dx.data() + bc * HW;
      for (Index i = 0; i < P; ++i) d[arg[i]] += g[i];
    });
  }
};

/// x [B,C,H,W] → y [B,C]. Sums in double (in the order w, then h), like `.mean(3).mean(2)` up
/// to rounding.
template <typename T>
void spatial_mean_forward(const Tensor4<T>& x, Tensor2<T>& y) {
  const Index B = x.dimension(0), C = x.dimension(1), HW = x.dimension(2) * x.dimension(3);
  ensure_shape(y, {B, C});
  for (Index bc = 0; bc < B * C; ++bc) {
    double s = 0;
    const T* p = x.data() + bc * HW;
    for (Index i = 0; i < HW; ++i) s += p[i];
    y.data()[bc] = T(s / HW);
  }
}

template <typename T>
void spatial_mean_backward(const Tensor2<T>& dy, Tensor4<T>& dx) {
  const Index B = dx.dimension(0), C = dx.dimension(1), HW = dx.dimension(2) * dx.dimension(3);
  expect_shape(dy, {B, C}, "spatial_mean_backward: dy");
  for (Index bc = 0; bc < B * C; ++bc) {
    const T g = dy.data()[bc] / T(HW);
    T* d = dx.data() + bc * HW;
    for (Index i = 0; i < HW; ++i) d[i] += g;
  }
}

}  // namespace nn
}  // namespace coprou
