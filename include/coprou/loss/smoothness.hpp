// Edge-aware smoothness on mean-normalised depth (SPEC §3.11), per frame:
//   d = D / (mean_{H,W} D + 1e-7)   (per image; the mean is differentiated)
//   s = mean(|∂x d| · e^{−mean_c |∂x I|}) + mean(|∂y d| · e^{−mean_c |∂y I|})
// with forward differences; the means run over all B·H·(W−1) resp. B·(H−1)·W entries.
#pragma once

#include <cmath>
#include <vector>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

template <typename T>
struct SmoothnessCache {
  std::vector<double> mean_depth;  ///< [B] mean_{H,W} D
  Tensor4<T> norm_depth;           ///< [B,1,H,W] d
  Tensor4<T> weight_x, weight_y;   ///< [B,1,H,W−1], [B,1,H−1,W] e^{−mean_c|∂I|}
};

template <typename T>
double smoothness_forward(const Tensor4<T>& depth, const Tensor4<T>& img, SmoothnessCache<T>& cache,
                          double eps = 1e-7) {
  const Index B = depth.dimension(0), H = depth.dimension(2), W = depth.dimension(3), C = img.dimension(1);
  check_shape<T, 4>(depth, {B, 1, H, W}, "smoothness: depth");
  check_shape<T, 4>(img, {B, -1, H, W}, "smoothness: image");
  check(H >= 2 && W >= 2, "smoothness: images must be at least 2x2");
  cache.mean_depth.assign(static_cast<size_t>(B), 0.0);
  ensure_shape(cache.norm_depth, std::array<Index, 4>{B, 1, H, W});
  ensure_shape(cache.weight_x, std::array<Index, 4>{B, 1, H, W - 1});
  ensure_shape(cache.weight_y, std::array<Index, 4>{B, 1, H - 1, W});
  // one image per task, its two sums kept apart and added in image order: thread-count independent
  std::vector<double> partial(static_cast<size_t>(2 * B), 0.0);
  parallel_for(B, [&](int64_t b) {
    double sx = 0, sy = 0;
    double m = 0;
    for (Index i = 0; i < H * W; ++i) m += static_cast<double>((&depth(b, 0, 0, 0))[i]);
    m /= static_cast<double>(H * W);
    cache.mean_depth[b] = m;
    const T denom = static_cast<T>(m + eps);
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) cache.norm_depth(b, 0, y, x) = depth(b, 0, y, x) / denom;
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        if (x + 1 < W) {
          T g = 0;
          for (Index c = 0; c < C; ++c) g += std::abs(img(b, c, y, x) - img(b, c, y, x + 1));
          const T w = std::exp(-g / T(C));
          cache.weight_x(b, 0, y, x) = w;
          sx += static_cast<double>(std::abs(cache.norm_depth(b, 0, y, x) - cache.norm_depth(b, 0, y, x + 1)) * w);
        }
        if (y + 1 < H) {
          T g = 0;
          for (Index c = 0; c < C; ++c) g += std::abs(img(b, c, y, x) - img(b, c, y + 1, x));
          const T w = std::exp(-g / T(C));
          cache.weight_y(b, 0, y, x) = w;
          sy += static_cast<double>(std::abs(cache.norm_depth(b, 0, y, x) - cache.norm_depth(b, 0, y + 1, x)) * w);
        }
      }
    partial[size_t(2 * b)] = sx;
    partial[size_t(2 * b + 1)] = sy;
  });
  double sx = 0, sy = 0;
  for (Index b = 0; b < B; ++b) {
    sx += partial[size_t(2 * b)];
    sy += partial[size_t(2 * b + 1)];
  }
  return sx / static_cast<double>(B * H * (W - 1)) + sy / static_cast<double>(B * (H - 1) * W);
}

/// Accumulates d_depth += d_value · ∂s/∂D.
template <typename T>
void smoothness_backward(const Tensor4<T>& depth, const SmoothnessCache<T>& cache, double d_value, Tensor4<T>& d_depth,
                         double eps = 1e-7) {
  const Index B = depth.dimension(0), H = depth.dimension(2), W = depth.dimension(3);
  const double kx = d_value / static_cast<double>(B * H * (W - 1));
  const double ky = d_value / static_cast<double>(B * (H - 1) * W);
  parallel_for(B, [&](int64_t b) {  // one image per task: disjoint rows of d_depth
    double* g = thread_buffer<double, ThreadBufferSlot::smoothness>(H * W);  // ∂s/∂d for one image
    std::fill_n(g, H * W, 0.0);
    auto sgn = [](T v) { return v > T(0) ? 1.0 : (v < T(0) ? -1.0 : 0.0); };
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        const T d0 = cache.norm_depth(b, 0, y, x);
        if (x + 1 < W) {
          const double s =
              kx * static_cast<double>(cache.weight_x(b, 0, y, x)) * sgn(d0 - cache.norm_depth(b, 0, y, x + 1));
          g[y * W + x] += s;
          g[y * W + x + 1] -= s;
        }
        if (y + 1 < H) {
          const double s =
              ky * static_cast<double>(cache.weight_y(b, 0, y, x)) * sgn(d0 - cache.norm_depth(b, 0, y + 1, x));
          g[y * W + x] += s;
          g[(y + 1) * W + x] -= s;
        }
      }
    // forward: d_i = D_i / (m + ε), m = ΣD/N → ∂L/∂D_j = g_j/(m+ε) − Σ_i g_i D_i / ((m+ε)² N)
    const double denom = cache.mean_depth[b] + eps;
    double dot = 0;
    for (Index i = 0; i < H * W; ++i) dot += g[i] * static_cast<double>((&depth(b, 0, 0, 0))[i]);
    const double common = dot / (denom * denom * static_cast<double>(H * W));
    T* dd = &d_depth(b, 0, 0, 0);
    for (Index i = 0; i < H * W; ++i) dd[i] += static_cast<T>(g[i] / denom - common);
  });
}

}  // namespace coprou
