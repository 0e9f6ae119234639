// Edge-aware smoothness on mean-normalised depth (SPEC §3.11), per frame:
//   d = D / (mean_{H,W} D + 1e-7)   (per image; the mean is differentiated)
//   s = mean(|∂x d| · e^{−mean_c |∂x I|}) + mean(|∂y d| · e^{−mean_c |∂y I|})
// with forward differences; the means run over all B·H·(W−1) resp. B·(H−1)·W entries.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "coprou/core/lanes.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

template <typename T>
struct SmoothnessCache {
  std::vector<double> mean_depth;  ///< [B] mean_{H,W} D
  Tensor4<T> norm_depth;           ///< [B,1,H,W] d
  Tensor4<T> weight_x, weight_y;   ///< [B,1,H,W−1], [B,1,H−1,W] e^{−mean_c|∂I|}
  std::vector<double> sums;        ///< [B][2] each image's x and y sums (scratch of forward)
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
  cache.sums.assign(static_cast<size_t>(2 * B), 0.0);
  parallel_for(B, [&](int64_t b) {
    const Index N = H * W;
    const T* D = &depth(b, 0, 0, 0);
    detail::Lanes ml;  // eight interleaved double sums (core/lanes.hpp): one chain is latency-bound
    detail::lane_sums(N, ml, [D](Index i) { return static_cast<double>(D[i]); });
    const double m = ml.total() / static_cast<double>(N);
    cache.mean_depth[b] = m;
    const T denom = static_cast<T>(m + eps);
    T* nd = &cache.norm_depth(b, 0, 0, 0);
    for (Index i = 0; i < N; ++i) nd[i] = D[i] / denom;
    const T* I = &img(b, 0, 0, 0);
    // n edges of row y, each from pixel x to x + step (1: along x, W: along y): the weights
    // e^{−mean_c|∂I|} (the exponents first, then Eigen's vectorised exp), and |∂d|·w added to
    // the lanes of `sum` in double, edge by edge
    auto edges = [&](Index y, Index n, Index step, T* w, detail::Lanes& sum) {
      const Index o = y * W;
      // channel by channel over the row (unit stride: vectorises; the same sum per edge, in
      // channel order, as one edge at a time over the channels)
      std::fill_n(w, n, T(0));
      for (Index c = 0; c < C; ++c) {
        const T* a = I + c * N + o;
        for (Index x = 0; x < n; ++x) w[x] += std::abs(a[x] - a[x + step]);
      }
      for (Index x = 0; x < n; ++x) w[x] = -w[x] / T(C);
      Eigen::Map<Eigen::Array<T, Eigen::Dynamic, 1>> a(w, n);
      a = a.exp();
      const T* d = nd + o;
      detail::lane_sums(n, sum, [d, w, step](Index x) { return static_cast<double>(std::abs(d[x] - d[x + step]) * w[x]); });
    };
    detail::Lanes sx, sy;
    for (Index y = 0; y < H; ++y) {
      edges(y, W - 1, 1, &cache.weight_x(b, 0, y, 0), sx);
      if (y + 1 < H) edges(y, W, W, &cache.weight_y(b, 0, y, 0), sy);
    }
    cache.sums[size_t(2 * b)] = sx.total();
    cache.sums[size_t(2 * b + 1)] = sy.total();
  });
  double sx = 0, sy = 0;
  for (Index b = 0; b < B; ++b) {
    sx += cache.sums[size_t(2 * b)];
    sy += cache.sums[size_t(2 * b + 1)];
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
    // ∂s/∂d for one image, then the x and y terms' per-edge values of one row: s = k·w·sign(Δd)
    double* g = thread_buffer<double, ThreadBufferSlot::smoothness>(H * W + 3 * W);
    double *ex = g + H * W, *ey = ex + W, *ey_prev = ey + W;
    const T* nd = &cache.norm_depth(b, 0, 0, 0);
    auto sgn = [](T v) { return v > T(0) ? 1.0 : (v < T(0) ? -1.0 : 0.0); };
    std::fill_n(ey_prev, W, 0.0);
    for (Index y = 0; y < H; ++y) {
      const T *d0 = nd + y * W, *wx = &cache.weight_x(b, 0, y, 0);
      for (Index x = 0; x + 1 < W; ++x) ex[x] = kx * static_cast<double>(wx[x]) * sgn(d0[x] - d0[x + 1]);
      if (y + 1 < H) {
        const T *d1 = nd + (y + 1) * W, *wy = &cache.weight_y(b, 0, y, 0);
        for (Index x = 0; x < W; ++x) ey[x] = ky * static_cast<double>(wy[x]) * sgn(d0[x] - d1[x]);
      } else {
        std::fill_n(ey, W, 0.0);
      }
      // each pixel's terms in the order the edges were once visited: −(edge above), −(edge to the
      // left), +(its own x edge), +(its own y edge)
      double* gr = g + y * W;
      for (Index x = 0; x < W; ++x) {
        double v = 0.0 - ey_prev[x];
        if (x > 0) v -= ex[x - 1];
        if (x + 1 < W) v += ex[x];
        v += ey[x];
        gr[x] = v;
      }
      std::swap(ey, ey_prev);
    }
    // forward: d_i = D_i / (m + ε), m = ΣD/N → ∂L/∂D_j = g_j/(m+ε) − Σ_i g_i D_i / ((m+ε)² N)
    const double denom = cache.mean_depth[b] + eps;
    const T* D = &depth(b, 0, 0, 0);
    detail::Lanes dot;
    detail::lane_sums(H * W, dot, [g, D](Index i) { return g[i] * static_cast<double>(D[i]); });
    const double common = dot.total() / (denom * denom * static_cast<double>(H * W));
    T* dd = &d_depth(b, 0, 0, 0);
    for (Index i = 0; i < H * W; ++i) dd[i] += static_cast<T>(g[i] / denom - common);
  });
}

}  // namespace coprou
