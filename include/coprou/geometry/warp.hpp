// Inverse warp (SPEC §3.1–3.2): back-project the target depth, move the points into the
// reference camera, project, and sample reference maps bilinearly at the projections.
//
//   X  = D_t(p) · K⁻¹ p            p = (x, y, 1), x the column, y the row
//   X' = R X + t                   the pose T_{t→t'}
//   (a, b, c) = K X',  Z = max(c, min_depth),  (u, v) = (a, b) / Z      Z is the computed depth
//
// Two sampling conventions:
//   official  u_n = 2u/(W−1) − 1 (and v_n); |u_n| > 1 → 2 (no gradient); sampled as
//             grid_sample(align_corners=False) at ix = ((u_n+1)W − 1)/2 = u·W/(W−1) − ½;
//             valid = |u_n| ≤ 1 and |v_n| ≤ 1 after the replacement. The released behaviour.
//   exact     sampled at (u, v) itself; valid = 0 ≤ u ≤ W−1 and 0 ≤ v ≤ H−1.
// Invalid pixels sample exactly 0 in both (in `official` that is what grid_sample gives, since
// the replaced coordinate lies outside the image; in `exact` it is our choice, so that both
// conventions feed the same zeros into the SSIM windows of valid neighbours).
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/geometry/camera.hpp"
#include "coprou/geometry/pose.hpp"

namespace coprou {

enum class Sampling { official, exact };

inline Sampling parse_sampling(const std::string& s) {
  if (s == "official") return Sampling::official;
  if (s == "exact") return Sampling::exact;
  fail("unknown sampling convention '", s, "' (expected official or exact)");
}

struct WarpOptions {
  Sampling sampling = Sampling::official;
  RotationParam rotation = RotationParam::euler;
  double min_depth = 1e-3;  ///< the clamp on the projected z
};

/// Everything the warp's backward needs, plus its outputs. Owned by the caller and reused
/// across calls (no reallocation while the shape stays the same).
template <typename T>
struct WarpCache {
  WarpOptions opts;
  Index B = 0, H = 0, W = 0;
  Tensor3<T> ix, iy;                    ///< [B,H,W] sampling position in pixels (meaningful where valid)
  Tensor3<T> valid;                     ///< [B,H,W] 1 / 0
  Tensor3<T> computed_depth;            ///< [B,H,W] Z, the clamped projected depth
  Tensor4<T> X_ref;                     ///< [B,H,W,3] X' = R X + t
  Tensor3<uint8_t> z_clamped;           ///< [B,H,W] 1 where c < min_depth (Z has no gradient)
  Tensor3<int32_t> x0, y0;              ///< [B,H,W] the bilinear cell (floor of the position)
  Tensor3<T> wx, wy;                    ///< [B,H,W] fractional parts (weight of x0+1, y0+1)
  std::vector<RigidTransform<T>> pose;  ///< per batch item, with ∂R
  std::vector<Mat3<T>> K, K_inv;
  /// [B·H·6] per-row pose-gradient partials of backward, summed in order (scratch: backward
  /// takes the cache as const, so a user term may call it on the objective's warp)
  mutable std::vector<double> row_partials;
};

namespace detail {
/// One pixel of the warp: where (x, y) with target depth D lands in the reference image.
template <typename T>
struct WarpPixel {
  Vec3<T> Xr;     ///< X' = R X + t
  T px, py, Z;    ///< sampling position in pixels, the clamped projected depth
  bool valid, clamped;
};
template <typename T>
COPROU_INLINE WarpPixel<T> warp_pixel(const WarpCache<T>& cache, Index b, T D, Index x, Index y) {
  const Mat3<T>& Kb = cache.K[b];
  const RigidTransform<T>& P = cache.pose[b];
  const T min_depth = static_cast<T>(cache.opts.min_depth);
  const T Wm1 = T(cache.W - 1), Hm1 = T(cache.H - 1);
  WarpPixel<T> w;
  const Vec3<T> X = D * (cache.K_inv[b] * Vec3<T>(T(x), T(y), T(1)));
  w.Xr = P.R * X + P.t;
  const Vec3<T> abc = Kb * w.Xr;
  w.clamped = !(abc.z() >= min_depth);
  w.Z = w.clamped ? min_depth : abc.z();
  const T u = abc.x() / w.Z, v = abc.y() / w.Z;
  if (cache.opts.sampling == Sampling::official) {
    T un = T(2) * u / Wm1 - T(1), vn = T(2) * v / Hm1 - T(1);
    if (!(std::abs(un) <= T(1))) un = T(2);  // NaN is replaced as well
    if (!(std::abs(vn) <= T(1))) vn = T(2);
    w.valid = un != T(2) && vn != T(2);
    w.px = ((un + T(1)) * T(cache.W) - T(1)) / T(2);
    w.py = ((vn + T(1)) * T(cache.H) - T(1)) / T(2);
  } else {
    w.valid = u >= T(0) && u <= Wm1 && v >= T(0) && v <= Hm1;
    w.px = u;
    w.py = v;
  }
  return w;
}

/// Backward of one pixel of the warp: from the gradients of its sampling position (gix, giy) and
/// computed depth (gZ) to its target depth (added to *d_depth) and the pose (added to
/// partial[0..5]: translation, then rotation parameters); either destination may be null.
template <typename T>
COPROU_INLINE void warp_pixel_backward(const WarpCache<T>& cache, Index b, const Vec3<T>& Xr, T Z, bool clamped, T D, Index x, Index y,
                         T gix, T giy, T gZ, T* d_depth, double* partial) {
  const Mat3<T>& Kb = cache.K[b];
  const RigidTransform<T>& P = cache.pose[b];
  // ∂ix/∂u: W/(W−1) in `official` (ix = u·W/(W−1) − ½), 1 in `exact`.
  const bool official = cache.opts.sampling == Sampling::official;
  const T sx = official ? T(cache.W) / T(cache.W - 1) : T(1), sy = official ? T(cache.H) / T(cache.H - 1) : T(1);
  const Vec3<T> abc = Kb * Xr;
  // u = a/Z, v = b/Z: ∂u/∂X' = K₀/Z − a/Z²·∂Z/∂X', ∂Z/∂X' = K₂ (0 when clamped).
  const Eigen::Matrix<T, 1, 3> dZ = clamped ? Eigen::Matrix<T, 1, 3>::Zero() : Eigen::Matrix<T, 1, 3>(Kb.row(2));
  const Eigen::Matrix<T, 1, 3> du = Kb.row(0) / Z - (abc.x() / (Z * Z)) * dZ;
  const Eigen::Matrix<T, 1, 3> dv = Kb.row(1) / Z - (abc.y() / (Z * Z)) * dZ;
  const Eigen::Matrix<T, 1, 3> gX = (gix * sx) * du + (giy * sy) * dv + gZ * dZ;  // ∂L/∂X'
  const Vec3<T> ray = cache.K_inv[b] * Vec3<T>(T(x), T(y), T(1));
  if (d_depth) *d_depth += gX.dot(P.R * ray);  // X' = R(D·ray) + t
  if (partial) {
    const Vec3<T> X = D * ray;
    for (int k = 0; k < 3; ++k) partial[k] += static_cast<double>(gX(k));
    for (int k = 0; k < 3; ++k) partial[3 + k] += static_cast<double>(gX.dot(P.dR[k] * X));
  }
}

/// d_pose[b] += Σ_y partials[b·H + y][0..5], summed in row order (fixed: thread-count independent).
template <typename T>
void add_row_partials(const std::vector<double>& partials, Index B, Index H, Tensor2<T>& d_pose) {
  check_shape<T, 2>(d_pose, {B, 6}, "d_pose");
  for (Index b = 0; b < B; ++b) {
    double acc[6] = {0, 0, 0, 0, 0, 0};
    for (Index y = 0; y < H; ++y)
      for (int k = 0; k < 6; ++k) acc[k] += partials[static_cast<size_t>(b * H + y) * 6 + k];
    for (int k = 0; k < 6; ++k) d_pose(b, k) += static_cast<T>(acc[k]);
  }
}

/// Sets the cache's per-batch pose, K and K⁻¹ (and its options and size).
template <typename T>
void warp_setup(const Tensor2<T>& pose, const Tensor3<T>& K, const WarpOptions& opts, Index B, Index H, Index W,
                WarpCache<T>& cache) {
  cache.opts = opts;
  cache.B = B;
  cache.H = H;
  cache.W = W;
  cache.pose.resize(B);
  cache.K.resize(B);
  cache.K_inv.resize(B);
  for (Index b = 0; b < B; ++b) {
    cache.pose[b] = pose_vec2mat<T>(&pose(b, 0), opts.rotation);
    cache.K[b] = intrinsics_at(K, b);
    cache.K_inv[b] = invert_intrinsics(cache.K[b]);
  }
}
}  // namespace detail

/// Fills `cache` from the target depth [B,1,H,W], pose vectors [B,6] and intrinsics [B,3,3].
template <typename T>
void warp_forward(const Tensor4<T>& tgt_depth, const Tensor2<T>& pose, const Tensor3<T>& K, const WarpOptions& opts,
                  WarpCache<T>& cache) {
  const Index B = tgt_depth.dimension(0), H = tgt_depth.dimension(2), W = tgt_depth.dimension(3);
  check_shape<T, 4>(tgt_depth, {B, 1, H, W}, "depth");
  check_shape<T, 2>(pose, {B, 6}, "pose");
  check_shape<T, 3>(K, {B, 3, 3}, "intrinsics");
  check(H >= 2 && W >= 2, "warp: images must be at least 2x2, got ", H, "x", W);
  detail::warp_setup(pose, K, opts, B, H, W, cache);
  const std::array<Index, 3> d3{B, H, W};
  ensure_shape(cache.ix, d3);
  ensure_shape(cache.iy, d3);
  ensure_shape(cache.valid, d3);
  ensure_shape(cache.computed_depth, d3);
  ensure_shape(cache.X_ref, std::array<Index, 4>{B, H, W, 3});
  ensure_shape(cache.z_clamped, d3);
  ensure_shape(cache.x0, d3);
  ensure_shape(cache.y0, d3);
  ensure_shape(cache.wx, d3);
  ensure_shape(cache.wy, d3);
  parallel_for(B * H, [&](int64_t row) {
    const Index b = row / H, y = row % H;
    for (Index x = 0; x < W; ++x) {
      const auto w = detail::warp_pixel(cache, b, tgt_depth(b, 0, y, x), x, y);
      cache.ix(b, y, x) = w.px;
      cache.iy(b, y, x) = w.py;
      cache.valid(b, y, x) = w.valid ? T(1) : T(0);
      cache.computed_depth(b, y, x) = w.Z;
      for (int k = 0; k < 3; ++k) cache.X_ref(b, y, x, k) = w.Xr(k);
      cache.z_clamped(b, y, x) = w.clamped ? 1 : 0;
      if (w.valid) {
        const T fx = std::floor(w.px), fy = std::floor(w.py);
        cache.x0(b, y, x) = static_cast<int32_t>(fx);
        cache.y0(b, y, x) = static_cast<int32_t>(fy);
        cache.wx(b, y, x) = w.px - fx;
        cache.wy(b, y, x) = w.py - fy;
      } else {
        cache.x0(b, y, x) = cache.y0(b, y, x) = -2;
        cache.wx(b, y, x) = cache.wy(b, y, x) = T(0);
      }
    }
  });
}

namespace detail {
/// The four taps of the bilinear cell at (x0, y0) of one H×W plane; taps outside read 0.
template <typename T>
struct BilinearCell {
  T v00, v01, v10, v11;  // (y0, x0), (y0, x0+1), (y0+1, x0), (y0+1, x0+1)
};
template <typename T>
COPROU_INLINE BilinearCell<T> bilinear_cell(const T* plane, Index H, Index W, int32_t x0, int32_t y0) {
  auto tap = [&](Index yy, Index xx) { return yy >= 0 && yy < H && xx >= 0 && xx < W ? plane[yy * W + xx] : T(0); };
  return {tap(y0, x0), tap(y0, x0 + 1), tap(y0 + 1, x0), tap(y0 + 1, x0 + 1)};
}
/// The bilinear blend of a cell with weights wx (of x0+1) and wy (of y0+1).
template <typename T>
COPROU_INLINE T bilinear_value(const BilinearCell<T>& v, T wx, T wy) {
  return (T(1) - wy) * ((T(1) - wx) * v.v00 + wx * v.v01) + wy * ((T(1) - wx) * v.v10 + wx * v.v11);
}
/// gx, gy += go · ∂(bilinear_value)/∂(x, y) within the cell.
template <typename T>
COPROU_INLINE void bilinear_position_grad(const BilinearCell<T>& v, T wx, T wy, T go, T& gx, T& gy) {
  gx += go * ((T(1) - wy) * (v.v01 - v.v00) + wy * (v.v11 - v.v10));
  gy += go * ((T(1) - wx) * (v.v10 - v.v00) + wx * (v.v11 - v.v01));
}
/// The adjoint of bilinear_value on one H×W plane: go spread over the in-image taps of the cell.
template <typename T>
COPROU_INLINE void bilinear_scatter(T* g, Index H, Index W, int32_t x0, int32_t y0, T wx, T wy, T go) {
  auto add = [&](Index yy, Index xx, T w) {
    if (yy >= 0 && yy < H && xx >= 0 && xx < W) g[yy * W + xx] += w * go;
  };
  add(y0, x0, (T(1) - wy) * (T(1) - wx));
  add(y0, x0 + 1, (T(1) - wy) * wx);
  add(y0 + 1, x0, wy * (T(1) - wx));
  add(y0 + 1, x0 + 1, wy * wx);
}
}  // namespace detail

/// Bilinear sampling of `src` [B,C,H,W] at the warp's positions into `out` [B,C,H,W]; taps
/// outside the image read 0; invalid pixels are 0.
template <typename T>
void sample_forward(const Tensor4<T>& src, const WarpCache<T>& cache, Tensor4<T>& out) {
  const Index B = cache.B, C = src.dimension(1), H = cache.H, W = cache.W;
  check_shape<T, 4>(src, {B, -1, H, W}, "sampled map");
  ensure_shape(out, std::array<Index, 4>{B, C, H, W});
  parallel_for(B * H, [&](int64_t row) {
    const Index b = row / H, y = row % H;
    for (Index x = 0; x < W; ++x) {
      if (cache.valid(b, y, x) == T(0)) {
        for (Index c = 0; c < C; ++c) out(b, c, y, x) = T(0);
        continue;
      }
      const int32_t x0 = cache.x0(b, y, x), y0 = cache.y0(b, y, x);
      const T wx = cache.wx(b, y, x), wy = cache.wy(b, y, x);
      for (Index c = 0; c < C; ++c) {
        const auto v = detail::bilinear_cell(&src(b, c, 0, 0), H, W, x0, y0);
        out(b, c, y, x) = detail::bilinear_value(v, wx, wy);
      }
    }
  });
}

/// Backward of sample_forward. Accumulates into d_src [B,C,H,W] (may be null: images are data)
/// and into d_ix, d_iy [B,H,W] (may be null). The derivative with respect to the position is
/// that of the bilinear cell chosen by floor, as in grid_sample.
template <typename T>
void sample_backward(const Tensor4<T>& src, const WarpCache<T>& cache, const Tensor4<T>& d_out, Tensor4<T>* d_src,
                     Tensor3<T>* d_ix, Tensor3<T>* d_iy) {
  const Index B = cache.B, C = src.dimension(1), H = cache.H, W = cache.W;
  check_shape<T, 4>(d_out, {B, C, H, W}, "d_sampled");
  if (d_src) {
    check_shape<T, 4>(*d_src, {B, C, H, W}, "d_src");
    // One (b, c) plane per task: scatters never collide, and the order is fixed.
    parallel_for(B * C, [&](int64_t bc) {
      const Index b = bc / C, c = bc % C;
      T* g = &(*d_src)(b, c, 0, 0);
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          if (cache.valid(b, y, x) == T(0)) continue;
          detail::bilinear_scatter(g, H, W, cache.x0(b, y, x), cache.y0(b, y, x), cache.wx(b, y, x), cache.wy(b, y, x),
                                   d_out(b, c, y, x));
        }
    });
  }
  if (d_ix || d_iy) {
    parallel_for(B * H, [&](int64_t row) {
      const Index b = row / H, y = row % H;
      for (Index x = 0; x < W; ++x) {
        if (cache.valid(b, y, x) == T(0)) continue;
        const int32_t x0 = cache.x0(b, y, x), y0 = cache.y0(b, y, x);
        const T wx = cache.wx(b, y, x), wy = cache.wy(b, y, x);
        T gx = 0, gy = 0;
        for (Index c = 0; c < C; ++c) {
          detail::bilinear_position_grad(detail::bilinear_cell(&src(b, c, 0, 0), H, W, x0, y0), wx, wy, d_out(b, c, y, x),
                                         gx, gy);
        }
        if (d_ix) (*d_ix)(b, y, x) += gx;
        if (d_iy) (*d_iy)(b, y, x) += gy;
      }
    });
  }
}

/// Backward of warp_forward: from d_ix, d_iy (gradients of the sampling positions) and d_Z (of
/// the computed depth; any may be null) to the target depth [B,1,H,W] and the pose [B,6]
/// (both accumulated; either may be null). Replaced (`official`) coordinates and a clamped Z
/// carry no gradient.
template <typename T>
void warp_backward(const Tensor4<T>& tgt_depth, const WarpCache<T>& cache, const Tensor3<T>* d_ix, const Tensor3<T>* d_iy,
                   const Tensor3<T>* d_Z, Tensor4<T>* d_depth, Tensor2<T>* d_pose) {
  const Index B = cache.B, H = cache.H, W = cache.W;
  cache.row_partials.assign(static_cast<size_t>(B * H * 6), 0.0);
  parallel_for(B * H, [&](int64_t row) {
    const Index b = row / H, y = row % H;
    double* partial = &cache.row_partials[static_cast<size_t>(row) * 6];
    for (Index x = 0; x < W; ++x) {
      const bool valid = cache.valid(b, y, x) != T(0);
      const T gix = (d_ix && valid) ? (*d_ix)(b, y, x) : T(0);
      const T giy = (d_iy && valid) ? (*d_iy)(b, y, x) : T(0);
      const T gZ = d_Z ? (*d_Z)(b, y, x) : T(0);
      if (gix == T(0) && giy == T(0) && gZ == T(0)) continue;
      const Vec3<T> Xr(cache.X_ref(b, y, x, 0), cache.X_ref(b, y, x, 1), cache.X_ref(b, y, x, 2));
      detail::warp_pixel_backward(cache, b, Xr, cache.computed_depth(b, y, x), cache.z_clamped(b, y, x) != 0,
                                  tgt_depth(b, 0, y, x), x, y, gix, giy, gZ, d_depth ? &(*d_depth)(b, 0, y, x) : nullptr,
                                  d_pose ? partial : nullptr);
    }
  });
  if (d_pose) detail::add_row_partials(cache.row_partials, B, H, *d_pose);
}

}  // namespace coprou
