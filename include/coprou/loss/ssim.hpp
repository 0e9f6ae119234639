// SSIM loss map (SPEC §3.3), per channel: 3×3 mean windows on reflection-padded inputs (pad 1,
// the edge pixel not repeated), μ, σ² = E[x²] − μ², σ_xy = E[xy] − μx μy,
//   S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)),
//   ssim_loss = clamp((1 − S)/2, 0, 1).
#pragma once

#include <algorithm>
#include <vector>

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

/// out[q] = a[q−1] + a[q] + a[q+1] with reflection at both ends (n ≥ 2).
template <typename T>
void box3_row(const T* a, T* out, Index n) {
  out[0] = a[1] + a[0] + a[1];
  COPROU_SIMD
  for (Index q = 1; q < n - 1; ++q) out[q] = a[q - 1] + a[q] + a[q + 1];
  out[n - 1] = a[n - 2] + a[n - 1] + a[n - 2];
}

/// The adjoint of box3_row, accumulated: every a[q] adds into the cells of its window (n ≥ 2).
template <typename T>
void box3_row_adjoint(const T* a, T* out, Index n) {
  if (n < 4) {  // windows overlap both ends: scatter
    for (Index q = 0; q < n; ++q) {
      out[reflect_index(q - 1, n)] += a[q];
      out[q] += a[q];
      out[reflect_index(q + 1, n)] += a[q];
    }
    return;
  }
  // Cell i receives a[i−1] + a[i] + a[i+1] inside; at the ends the reflected taps of windows 0
  // and n−1 land on cells 1 and n−2 (twice each), and cells 0, n−1 lose their outer neighbour.
  out[0] += a[0] + a[1];
  out[1] += a[0] + a[0] + a[1] + a[2];
  for (Index q = 2; q + 2 < n; ++q) out[q] += a[q - 1] + a[q] + a[q + 1];
  out[n - 2] += a[n - 3] + a[n - 2] + a[n - 1] + a[n - 1];
  out[n - 1] += a[n - 2] + a[n - 1];
}

/// The 3×3 window sums of x, y, x², y², xy at every centre of one row: a0..a2 are the rows of x
/// above, at and below it (reflected), b0..b2 those of y. `v` is W×5 scratch (the column sums),
/// `h` receives the five W-long rows of window sums.
template <typename T>
void ssim_window_sums(const T* a0, const T* a1, const T* a2, const T* b0, const T* b1, const T* b2, Index W, T* v,
                      T* h) {
  T *vx = v, *vy = v + W, *vxx = v + 2 * W, *vyy = v + 3 * W, *vxy = v + 4 * W;
  COPROU_SIMD
  for (Index q = 0; q < W; ++q) {
    vx[q] = a0[q] + a1[q] + a2[q];
    vy[q] = b0[q] + b1[q] + b2[q];
    vxx[q] = a0[q] * a0[q] + a1[q] * a1[q] + a2[q] * a2[q];
    vyy[q] = b0[q] * b0[q] + b1[q] * b1[q] + b2[q] * b2[q];
    vxy[q] = a0[q] * b0[q] + a1[q] * b1[q] + a2[q] * b2[q];
  }
  for (int k = 0; k < 5; ++k) box3_row(v + k * W, h + k * W, W);
}

/// S of one window from its means μx, μy, E[x²], E[y²], E[xy].
template <typename T>
COPROU_INLINE T ssim_index(T mx, T my, T exx, T eyy, T exy, T C1, T C2) {
  const T vx = exx - mx * mx, vy = eyy - my * my, cxy = exy - mx * my;
  return ((T(2) * mx * my + C1) * (T(2) * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2));
}

/// ssim_loss = clamp((1 − S)/2, 0, 1).
template <typename T>
COPROU_INLINE T ssim_loss_of(T S) {
  const T l = (T(1) - S) / T(2);
  return l < T(0) ? T(0) : (l > T(1) ? T(1) : l);
}

/// From d = ∂L/∂ssim_loss at one centre to ∂L/∂(μx, μy, E[x²] (= E[y²]), E[xy]) in g0..g3.
template <typename T>
COPROU_INLINE void ssim_moment_grads(T d, T S, T mx, T my, T exx, T eyy, T exy, T C1, T C2, T& g0, T& g1, T& g2,
                                     T& g3) {
  const T l = (T(1) - S) / T(2);
  const T pass = (l < T(0) || l > T(1)) ? T(0) : T(1);  // clamp: no gradient outside
  const T dS = pass * (-d / T(2));                          // (a product, not a select: vectorises)
  const T A = T(2) * mx * my + C1;
  const T Bn = T(2) * (exy - mx * my) + C2;
  const T Cd = mx * mx + my * my + C1;
  const T D = exx - mx * mx + eyy - my * my + C2;
  const T CD = Cd * D;
  // S = A·Bn/(Cd·D); σxy = Exy − μxμy, σx² = Exx − μx², σy² = Eyy − μy²
  g0 = dS * (T(2) * my * (Bn - A) / CD - T(2) * mx * S * (T(1) / Cd - T(1) / D));
  g1 = dS * (T(2) * mx * (Bn - A) / CD - T(2) * my * S * (T(1) / Cd - T(1) / D));
  g2 = dS * (-S / D);
  g3 = dS * (T(2) * A / CD);
}

/// The column adjoint of the 3-row windows for row r: acc[m·W + q] = Σ over the rows rr whose
/// window holds r (reflection may count one twice) of t[m·N + rr·W + q], for the `nm` moment
/// planes of t (N = H·W apart). With ring > 0, each plane keeps only `ring` rows, row rr at
/// rr mod ring (N = ring·W apart). acc is overwritten.
template <typename T>
void column_adjoint_row(const T* t, Index N, Index H, Index W, Index r, int nm, T* acc, Index ring = 0) {
  std::fill_n(acc, nm * W, T(0));
  for (Index rr = r - 2; rr <= r + 2; ++rr) {
    if (rr < 0 || rr >= H) continue;
    int hits = 0;  // how often row r is in the window of row rr
    for (int dr = -1; dr <= 1; ++dr) hits += reflect_index(rr + dr, H) == r;
    if (!hits) continue;
    for (int m = 0; m < nm; ++m) {
      const T* src = t + m * N + (ring > 0 ? rr % ring : rr) * W;
      T* dst = acc + m * W;
      if (hits == 1)
        for (Index q = 0; q < W; ++q) dst[q] += src[q];
      else
        for (Index q = 0; q < W; ++q) dst[q] += T(hits) * src[q];
    }
  }
}
}  // namespace detail

/// out[b,c,y,x] = ssim_loss of x and y ([B,C,H,W], H, W ≥ 2). The 3×3 window sums are separable:
/// column sums over three reflected rows, then row sums over three reflected columns.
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
    const Index bc = row / H, r = row % H;
    const Index r0 = detail::reflect_index(r - 1, H), r2 = detail::reflect_index(r + 1, H);
    const T* px = x.data() + bc * H * W;
    const T* py = y.data() + bc * H * W;
    // column sums of x, y, x², y², xy over rows r−1, r, r+1, then their row sums
    T* v = thread_buffer<T, ThreadBufferSlot::ssim>(10 * W);
    T* h = v + 5 * W;
    detail::ssim_window_sums(px + r0 * W, px + r * W, px + r2 * W, py + r0 * W, py + r * W, py + r2 * W, W, v, h);
    const Index o = (bc * H + r) * W;
    T *mu_x = cache.mu_x.data() + o, *mu_y = cache.mu_y.data() + o, *e_xx = cache.e_xx.data() + o;
    T *e_yy = cache.e_yy.data() + o, *e_xy = cache.e_xy.data() + o, *ss = cache.ssim.data() + o;
    T* lo = out.data() + o;
    for (Index q = 0; q < W; ++q) {
      const T mx = h[q] * ninth, my = h[W + q] * ninth, exx = h[2 * W + q] * ninth, eyy = h[3 * W + q] * ninth,
              exy = h[4 * W + q] * ninth;
      const T S = detail::ssim_index(mx, my, exx, eyy, exy, C1, C2);
      mu_x[q] = mx;
      mu_y[q] = my;
      e_xx[q] = exx;
      e_yy[q] = eyy;
      e_xy[q] = exy;
      ss[q] = S;
      lo[q] = detail::ssim_loss_of(S);
    }
  });
}

/// Accumulates ∂L/∂x and ∂L/∂y (either may be null) from d_out = ∂L/∂ssim_loss. Per plane: the
/// gradients of the four window moments at every centre, pushed back through the adjoint of the
/// separable window sums (rows, then columns), then applied per pixel.
template <typename T>
void ssim_backward(const Tensor4<T>& x, const Tensor4<T>& y, const SsimCache<T>& cache, const Tensor4<T>& d_out,
                   Tensor4<T>* d_x, Tensor4<T>* d_y) {
  const auto dims = dims_of(x);
  const Index B = dims[0], C = dims[1], H = dims[2], W = dims[3];
  check_shape<T, 4>(d_out, dims, "ssim: d_out");
  const T C1 = static_cast<T>(cache.opts.C1), C2 = static_cast<T>(cache.opts.C2), ninth = T(1) / T(9);
  const Index N = H * W;
  parallel_for(B * C, [&](int64_t bc) {
    const Index o = bc * N;
    // g: ∂/∂μx, ∂/∂μy, ∂/∂E[x²] (= ∂/∂E[y²]), ∂/∂E[xy] at each centre; t: after the row adjoint
    T* g = thread_buffer<T, ThreadBufferSlot::ssim>(8 * N + 4 * W);
    T* t = g + 4 * N;
    T* acc = t + 4 * N;  // one row of the column adjoint, 4 moments
    for (Index i = 0; i < N; ++i) {
      const Index k = o + i;
      detail::ssim_moment_grads(d_out.data()[k], cache.ssim.data()[k], cache.mu_x.data()[k], cache.mu_y.data()[k],
                                cache.e_xx.data()[k], cache.e_yy.data()[k], cache.e_xy.data()[k], C1, C2, g[i], g[N + i],
                                g[2 * N + i], g[3 * N + i]);
    }
    std::fill_n(t, 4 * N, T(0));
    for (int m = 0; m < 4; ++m)
      for (Index r = 0; r < H; ++r) detail::box3_row_adjoint(g + m * N + r * W, t + m * N + r * W, W);
    const T* px = x.data() + o;
    const T* py = y.data() + o;
    T* gx = d_x ? d_x->data() + o : nullptr;
    T* gy = d_y ? d_y->data() + o : nullptr;
    // column adjoint: row r receives the rows whose 3-row window holds it
    for (Index r = 0; r < H; ++r) {
      detail::column_adjoint_row(t, N, H, W, r, 4, acc);
      const T *s_mx = acc, *s_my = acc + W, *s_e2 = acc + 2 * W, *s_xy = acc + 3 * W;
      const Index k = r * W;
      // μ = Σ/9, E[x²] = Σx²/9, E[xy] = Σxy/9 over the window
      if (gx)
        for (Index q = 0; q < W; ++q)
          gx[k + q] += ninth * (s_mx[q] + T(2) * px[k + q] * s_e2[q] + py[k + q] * s_xy[q]);
      if (gy)
        for (Index q = 0; q < W; ++q)
          gy[k + q] += ninth * (s_my[q] + T(2) * py[k + q] * s_e2[q] + px[k + q] * s_xy[q]);
    }
  });
}

}  // namespace coprou
