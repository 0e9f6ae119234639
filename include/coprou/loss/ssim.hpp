// SSIM loss map (SPEC §3.3), per channel: 3×3 mean windows on reflection-padded inputs (pad 1,
// the edge pixel not repeated), μ, σ² = E[x²] − μ², σ_xy = E[xy] − μx μy,
//   S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)),
//   ssim_loss = clamp((1 − S)/2, 0, 1).
#pragma once

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

struct SsimOptions {
  double C1 = 0.01 * 0.01;
  double C2 = 0.03 * 0.03;
};

/// Window moments of the forward, kept for the backward. [B,C,H,W] each.
template <typename T>
struct SsimCache {
  SsimOptions opts;
  Tensor4<T> mu_x, mu_y, e_xx, e_yy, e_xy, ssim;
};

namespace detail {
/// Reflection padding by one pixel: −1 → 1, n → n − 2.
inline Index reflect_index(Index i, Index n) { return i < 0 ? -i : (i >= n ? 2 * n - 2 - i : i); }
}  // namespace detail

/// out[b,c,y,x] = ssim_loss of x and y ([B,C,H,W], H, W ≥ 2).
template <typename T>
void ssim_forward(const Tensor4<T>& x, const Tensor4<T>& y, const SsimOptions& opts, SsimCache<T>& cache,
                  Tensor4<T>& out) {
  const auto dims = dims_of(x);
  check_shape<T, 4>(y, dims, "ssim: second image");
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  check(H >= 2 && W >= 2, "ssim: images must be at least 2x2 for reflection padding");
  cache.opts = opts;
  for (Tensor4<T>* t : {&cache.mu_x, &cache.mu_y, &cache.e_xx, &cache.e_yy, &cache.e_xy, &cache.ssim, &out})
    ensure_shape(*t, dims);
  const T C1 = static_cast<T>(opts.C1), C2 = static_cast<T>(opts.C2), ninth = T(1) / T(9);
  parallel_for(B * C * H, [&](int64_t row) {
    const Index bc = row / H, r = row % H, b = bc / C, c = bc % C;
    const T* px = &x(b, c, 0, 0);
    const T* py = &y(b, c, 0, 0);
    for (Index q = 0; q < W; ++q) {
      T sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
      for (int dr = -1; dr <= 1; ++dr) {
        const Index rr = detail::reflect_index(r + dr, H);
        for (int dq = -1; dq <= 1; ++dq) {
          const Index qq = detail::reflect_index(q + dq, W);
          const T a = px[rr * W + qq], v = py[rr * W + qq];
          sx += a;
          sy += v;
          sxx += a * a;
          syy += v * v;
          sxy += a * v;
        }
      }
      const T mx = sx * ninth, my = sy * ninth, exx = sxx * ninth, eyy = syy * ninth, exy = sxy * ninth;
      const T vx = exx - mx * mx, vy = eyy - my * my, cxy = exy - mx * my;
      const T S = ((T(2) * mx * my + C1) * (T(2) * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2));
      cache.mu_x(b, c, r, q) = mx;
      cache.mu_y(b, c, r, q) = my;
      cache.e_xx(b, c, r, q) = exx;
      cache.e_yy(b, c, r, q) = eyy;
      cache.e_xy(b, c, r, q) = exy;
      cache.ssim(b, c, r, q) = S;
      const T l = (T(1) - S) / T(2);
      out(b, c, r, q) = l < T(0) ? T(0) : (l > T(1) ? T(1) : l);
    }
  });
}

/// Accumulates ∂L/∂x and ∂L/∂y (either may be null) from d_out = ∂L/∂ssim_loss.
template <typename T>
void ssim_backward(const Tensor4<T>& x, const Tensor4<T>& y, const SsimCache<T>& cache, const Tensor4<T>& d_out,
                   Tensor4<T>* d_x, Tensor4<T>* d_y) {
  const auto dims = dims_of(x);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  check_shape<T, 4>(d_out, dims, "ssim: d_out");
  const T C1 = static_cast<T>(cache.opts.C1), C2 = static_cast<T>(cache.opts.C2), ninth = T(1) / T(9);
  // One (b, c) plane per task, so the scatter through the windows never races.
  parallel_for(B * C, [&](int64_t bc) {
    const Index b = bc / C, c = bc % C;
    const T* px = &x(b, c, 0, 0);
    const T* py = &y(b, c, 0, 0);
    T* gx = d_x ? &(*d_x)(b, c, 0, 0) : nullptr;
    T* gy = d_y ? &(*d_y)(b, c, 0, 0) : nullptr;
    for (Index r = 0; r < H; ++r)
      for (Index q = 0; q < W; ++q) {
        const T S = cache.ssim(b, c, r, q);
        const T l = (T(1) - S) / T(2);
        if (l < T(0) || l > T(1)) continue;  // clamp: no gradient outside [0, 1]
        const T dS = -d_out(b, c, r, q) / T(2);
        if (dS == T(0)) continue;
        const T mx = cache.mu_x(b, c, r, q), my = cache.mu_y(b, c, r, q);
        const T A = T(2) * mx * my + C1;
        const T Bn = T(2) * (cache.e_xy(b, c, r, q) - mx * my) + C2;
        const T Cd = mx * mx + my * my + C1;
        const T D = cache.e_xx(b, c, r, q) - mx * mx + cache.e_yy(b, c, r, q) - my * my + C2;
        const T CD = Cd * D;
        // S = A·Bn/(Cd·D); σxy = Exy − μxμy, σx² = Exx − μx², σy² = Eyy − μy²
        const T g_mx = dS * (T(2) * my * (Bn - A) / CD - T(2) * mx * S * (T(1) / Cd - T(1) / D));
        const T g_my = dS * (T(2) * mx * (Bn - A) / CD - T(2) * my * S * (T(1) / Cd - T(1) / D));
        const T g_exx = dS * (-S / D), g_eyy = g_exx;
        const T g_exy = dS * (T(2) * A / CD);
        for (int dr = -1; dr <= 1; ++dr) {
          const Index rr = detail::reflect_index(r + dr, H);
          for (int dq = -1; dq <= 1; ++dq) {
            const Index k = rr * W + detail::reflect_index(q + dq, W);
            // μ = Σ/9, E[x²] = Σx²/9, E[xy] = Σxy/9 over the window
            if (gx) gx[k] += ninth * (g_mx + T(2) * px[k] * g_exx + py[k] * g_exy);
            if (gy) gy[k] += ninth * (g_my + T(2) * py[k] * g_eyy + px[k] * g_exy);
          }
        }
      }
  });
}

}  // namespace coprou
