// Winograd F(4×4, 3×3) (Lavin & Gray 2016, interpolation points 0, ±1, ±2, ∞) for the 3×3,
// stride-1, padding-1 convolutions, forward and backward, zero or reflection padding: the same
// chain as F(2×2, 3×3) in nn/winograd.hpp on 4×4 output tiles, each from the 6×6 block of the
// padded input above it (tiles overlap by 2):
//   U = G·g·Gᵀ, V = Bᵀ·d·B, M[ξ] = U[ξ]·V[ξ] for the 36 positions ξ = 6a + b, Y = Aᵀ·M·A,
//   Bᵀ = [4 0 −5 0 1 0; 0 −4 −4 1 1 0; 0 4 −4 −1 1 0; 0 −2 −1 2 1 0; 0 2 −1 −2 1 0; 0 4 0 −5 0 1],
//   G = [¼ 0 0; −⅙ −⅙ −⅙; −⅙ ⅙ −⅙; 1/24 1/12 ⅙; 1/24 −1/12 ⅙; 0 0 1],
//   Aᵀ = [1 1 1 1 1 0; 0 1 −1 2 −2 0; 0 1 1 4 4 0; 0 1 −1 8 −8 1].
// 36 products of Cin·Cout per 16 outputs instead of 16 per 4 (4× fewer multiplications than
// im2col, against 2.25× for F(2×2)), and the transformed input is 2.25× the input, not 4×. The
// price is rounding: float32 outputs differ from the direct sum by a few 1e-6 relative (F(2×2):
// a few 1e-7; the PoseNet parity check's float32 intermediates stay ≤ 2.6e-6 against its 1e-5).
// nn::Conv2d's rule (conv.hpp) picks it by shape alone, for float and double alike. Backward:
// the exact adjoint of each transform, as in nn/winograd.hpp.
// Layout: as nn/winograd.hpp with 36 positions: V [36][Cin][m·TY·TX], M [36][Cout][m·TY·TX],
// U [36][Cout][Cin] (ξ blocks xi_stride() apart), TY = ⌈H/4⌉, TX = ⌈W/4⌉. Each padded row is
// split once into its 4 column phases (padded column 4t + r), so every tile's 6 columns are
// unit-stride loads over t.
// Threads: as nn/winograd.hpp; results do not depend on the thread count.
#pragma once

#include <algorithm>

#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"
#include "coprou/nn/winograd.hpp"

namespace coprou {
namespace nn {
namespace winograd4 {

constexpr int kTaps = 36;  // the 6×6 transform positions ξ = 6a + b

/// Tiles of one item: ⌈H/4⌉ rows of ⌈W/4⌉.
using Tiling = winograd::TilingOf<4>;

// The 1-D transforms, each on 6 (or 4) values; all are applied elementwise to rows of values.
// v = Bᵀ·d
template <typename T>
inline void bt(T d0, T d1, T d2, T d3, T d4, T d5, T* v) {
  v[0] = T(4) * d0 - T(5) * d2 + d4;
  v[1] = d3 + d4 - T(4) * (d1 + d2);
  v[2] = d4 - d3 + T(4) * (d1 - d2);
  v[3] = d4 - d2 + T(2) * (d3 - d1);
  v[4] = d4 - d2 + T(2) * (d1 - d3);
  v[5] = T(4) * d1 - T(5) * d3 + d5;
}
// d = B·w (the adjoint of bt)
template <typename T>
inline void b(T w0, T w1, T w2, T w3, T w4, T w5, T* d) {
  d[0] = T(4) * w0;
  d[1] = T(4) * (w2 - w1 + w5) + T(2) * (w4 - w3);
  d[2] = -T(5) * w0 - T(4) * (w1 + w2) - w3 - w4;
  d[3] = w1 - w2 + T(2) * (w3 - w4) - T(5) * w5;
  d[4] = w0 + w1 + w2 + w3 + w4;
  d[5] = w5;
}
// y = Aᵀ·m
template <typename T>
inline void at(T m0, T m1, T m2, T m3, T m4, T m5, T* y) {
  const T p12 = m1 + m2, n12 = m1 - m2, p34 = m3 + m4, n34 = m3 - m4;
  y[0] = m0 + p12 + p34;
  y[1] = n12 + T(2) * n34;
  y[2] = p12 + T(4) * p34;
  y[3] = n12 + T(8) * n34 + m5;
}
// m = A·q (the adjoint of at)
template <typename T>
inline void a(T q0, T q1, T q2, T q3, T* m) {
  m[0] = q0;
  m[1] = q0 + q1 + q2 + q3;
  m[2] = q0 - q1 + q2 - q3;
  m[3] = q0 + T(2) * q1 + T(4) * q2 + T(8) * q3;
  m[4] = q0 - T(2) * q1 + T(4) * q2 - T(8) * q3;
  m[5] = q3;
}
// u = G·g
template <typename T>
inline void gk(T g0, T g1, T g2, T* u) {
  const T s = T(1) / T(6), e = T(1) / T(24);
  u[0] = T(0.25) * g0;
  u[1] = -s * (g0 + g1 + g2);
  u[2] = -s * (g0 - g1 + g2);
  u[3] = e * g0 + T(2) * e * g1 + T(4) * e * g2;
  u[4] = e * g0 - T(2) * e * g1 + T(4) * e * g2;
  u[5] = g2;
}
// g = Gᵀ·z (the adjoint of gk)
template <typename T>
inline void gkt(T z0, T z1, T z2, T z3, T z4, T z5, T* g) {
  const T s = T(1) / T(6), e = T(1) / T(24);
  g[0] = T(0.25) * z0 - s * (z1 + z2) + e * (z3 + z4);
  g[1] = s * (z2 - z1) + T(2) * e * (z3 - z4);
  g[2] = -s * (z1 + z2) + T(4) * e * (z3 + z4) + z5;
}

/// U[ξ][o][c] = (G·w[o][c]·Gᵀ)[ξ] for w [Cout, Cin, 3, 3], vectorised over c as in nn/winograd.hpp.
template <typename T>
void transform_weights(const T* w, Index Cout, Index Cin, T* U) {
  const Index OC = Cout * Cin, SU = winograd::xi_stride<T>(OC);
  parallel_items(Cout, OC * 120, [&](int64_t o) {
    T* g = thread_buffer<T, ThreadBufferSlot::winograd_weights>(27 * Cin);  // g[k][c] (9 rows), then G·g (18 rows)
    T* t = g + 9 * Cin;
    const T* wo = w + o * Cin * 9;
    for (Index c = 0; c < Cin; ++c)
      for (int k = 0; k < 9; ++k) g[k * Cin + c] = wo[c * 9 + k];
    for (int k = 0; k < 3; ++k)  // t[i][k] = Σ_r G[i][r]·g[r][k] (over the kernel's rows)
      for (Index c = 0; c < Cin; ++c) {
        T u[6];
        gk(g[k * Cin + c], g[(3 + k) * Cin + c], g[(6 + k) * Cin + c], u);
        for (int i = 0; i < 6; ++i) t[(3 * i + k) * Cin + c] = u[i];
      }
    for (int i = 0; i < 6; ++i)  // (G·g)·Gᵀ, row i of G·g
      for (Index c = 0; c < Cin; ++c) {
        T u[6];
        gk(t[(3 * i) * Cin + c], t[(3 * i + 1) * Cin + c], t[(3 * i + 2) * Cin + c], u);
        for (int j = 0; j < 6; ++j) U[(6 * i + j) * SU + o * Cin + c] = u[j];
      }
  });
}

/// dw[o][c] += Gᵀ·dU[·][o][c]·G, the adjoint of transform_weights.
template <typename T>
void weight_gradient_add(const T* dU, Index Cout, Index Cin, T* dw) {
  const Index OC = Cout * Cin, SU = winograd::xi_stride<T>(OC);
  parallel_items(Cout, OC * 120, [&](int64_t o) {
    T* z = thread_buffer<T, ThreadBufferSlot::winograd_weights>(27 * Cin);  // z = dU·G (18 rows [i][k]), g (9 rows)
    T* g = z + 18 * Cin;
    for (int i = 0; i < 6; ++i)
      for (Index c = 0; c < Cin; ++c) {
        const T* u = dU + (6 * i) * SU + o * Cin + c;
        T r[3];
        gkt(u[0], u[SU], u[2 * SU], u[3 * SU], u[4 * SU], u[5 * SU], r);
        for (int k = 0; k < 3; ++k) z[(3 * i + k) * Cin + c] = r[k];
      }
    for (int k = 0; k < 3; ++k)  // Gᵀ·(dU·G) over the rows
      for (Index c = 0; c < Cin; ++c) {
        T r[3];
        gkt(z[k * Cin + c], z[(3 + k) * Cin + c], z[(6 + k) * Cin + c], z[(9 + k) * Cin + c], z[(12 + k) * Cin + c],
            z[(15 + k) * Cin + c], r);
        for (int q = 0; q < 3; ++q) g[(3 * q + k) * Cin + c] = r[q];
      }
    T* wo = dw + o * Cin * 9;
    for (Index c = 0; c < Cin; ++c)
      for (int k = 0; k < 9; ++k) wo[c * 9 + k] += g[k * Cin + c];
  });
}

// One padded row (input columns −1 … 4E − 2; beyond the padding zeros) split into its 4 phases,
// phase r holding padded columns 4t + r (input column 4t + r − 1) for t < E: ph[r·E + t]. Where
// all four read inside the row the phases are taken in one pass (one interleaved group of 4,
// which the compiler deinterleaves with permutes: 4 loads a vector of each phase instead of 16);
// only the cells outside it go through the padding rule.
template <typename T>
inline void split_row(const T* src, Index W, Index E, bool reflect, T* ph) {
  auto cell = [&](Index ix) {
    const Index s = winograd::padded_source(ix, W, reflect);
    return s < 0 ? T(0) : src[s];
  };
  auto edge = [&](Index t) {
    for (int r = 0; r < 4; ++r) ph[r * E + t] = cell(4 * t + r - 1);
  };
  // input columns 4t − 1 … 4t + 2 inside [0, W) for lo ≤ t < hi
  const Index lo = std::min<Index>(1, E), hi = std::max(lo, std::min(E, (W + 1) / 4));
  for (Index t = 0; t < lo; ++t) edge(t);
  T *p0 = ph, *p1 = ph + E, *p2 = ph + 2 * E, *p3 = ph + 3 * E;
  winograd::overlapping_blocks(hi - lo, [&](Index k) {  // a copy: blocks may overlap
    const Index t = lo + k;
    p0[t] = src[4 * t - 1];
    p1[t] = src[4 * t];
    p2[t] = src[4 * t + 1];
    p3[t] = src[4 * t + 2];
  });
  for (Index t = hi; t < E; ++t) edge(t);
}

/// V for items b0 … b0+m−1 of x [B, C, H, W].
template <typename T>
void input_transform(const Tensor4<T>& x, Index b0, Index m, bool reflect, T* V) {
  const Index C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt, E = TX + 1, R = 4 * E, PH = 4 * TY + 2;
  parallel_items(m * C, m * C * Tt * 80, [&](int64_t i) {
    const Index j = i / C, c = i % C;
    const T* plane = x.data() + ((b0 + j) * C + c) * H * W;
    // the padded plane, rows −1 … 4·TY, each row split into phases; then 6 combined rows
    T* split = thread_buffer<T, ThreadBufferSlot::winograd_plane>(PH * R + 6 * R);
    T* comb = split + PH * R;
    for (Index py = 0; py < PH; ++py) {
      const Index sy = winograd::padded_source(py - 1, H, reflect);
      if (sy < 0)
        std::fill_n(split + py * R, R, T(0));
      else
        split_row(plane + sy * W, W, E, reflect, split + py * R);
    }
    const Index S = winograd::xi_stride<T>(C * Ts);  // stride between ξ
    for (Index ty = 0; ty < TY; ++ty) {
      const T *r0 = split + 4 * ty * R, *r1 = r0 + R, *r2 = r1 + R, *r3 = r2 + R, *r4 = r3 + R, *r5 = r4 + R;
      T *c0 = comb, *c1 = c0 + R, *c2 = c1 + R, *c3 = c2 + R, *c4 = c3 + R, *c5 = c4 + R;
#pragma GCC ivdep
      for (Index q = 0; q < R; ++q) {  // Bᵀ over the rows, every phase at once
        T v[6];
        bt(r0[q], r1[q], r2[q], r3[q], r4[q], r5[q], v);
        c0[q] = v[0], c1[q] = v[1], c2[q] = v[2], c3[q] = v[3], c4[q] = v[4], c5[q] = v[5];
      }
      T* out = V + c * Ts + j * Tt + ty * TX;
      for (int ra = 0; ra < 6; ++ra) {  // Bᵀ over the columns of combined row ra
        const T *p0 = comb + ra * R, *p1 = p0 + E, *p2 = p1 + E, *p3 = p2 + E;
        T* o0 = out + (6 * ra) * S;
        T *o1 = o0 + S, *o2 = o1 + S, *o3 = o2 + S, *o4 = o3 + S, *o5 = o4 + S;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[6];
          bt(p0[t], p1[t], p2[t], p3[t], p0[t + 1], p1[t + 1], v);
          o0[t] = v[0], o1[t] = v[1], o2[t] = v[2], o3[t] = v[3], o4[t] = v[4], o5[t] = v[5];
        });
      }
    }
  });
}

/// y[b0 + j] = Aᵀ·M·A (+ bias) for items b0 … b0+m−1 of y [B, Cout, H, W].
template <typename T>
void output_transform(const T* M, Index b0, Index m, const T* bias, Tensor4<T>& y) {
  const Index Cout = y.dimension(1), H = y.dimension(2), W = y.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt;
  parallel_items(m * Cout, m * Cout * Tt * 60, [&](int64_t i) {
    const Index j = i / Cout, o = i % Cout;
    T* plane = y.data() + ((b0 + j) * Cout + o) * H * W;
    const T add = bias ? bias[o] : T(0);
    // s[a][x][t]: Aᵀ over the columns of row a (24 rows of TX); then the 4 output rows, phase x
    T* s = thread_buffer<T, ThreadBufferSlot::winograd_rows>(40 * TX);
    T* rows = s + 24 * TX;
    const Index S = winograd::xi_stride<T>(Cout * Ts);
    for (Index ty = 0; ty < TY; ++ty) {
      const T* p = M + o * Ts + j * Tt + ty * TX;
      for (int ra = 0; ra < 6; ++ra) {
        const T* q0 = p + (6 * ra) * S;
        const T *q1 = q0 + S, *q2 = q1 + S, *q3 = q2 + S, *q4 = q3 + S, *q5 = q4 + S;
        T *s0 = s + (4 * ra) * TX, *s1 = s0 + TX, *s2 = s1 + TX, *s3 = s2 + TX;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[4];
          at(q0[t], q1[t], q2[t], q3[t], q4[t], q5[t], v);
          s0[t] = v[0], s1[t] = v[1], s2[t] = v[2], s3[t] = v[3];
        });
      }
      for (int x = 0; x < 4; ++x) {  // Aᵀ over the rows, column phase x
        const T* s0 = s + x * TX;
        T *y0 = rows + x * TX, *y1 = y0 + 4 * TX, *y2 = y1 + 4 * TX, *y3 = y2 + 4 * TX;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[4];
          at(s0[t], s0[4 * TX + t], s0[8 * TX + t], s0[12 * TX + t], s0[16 * TX + t], s0[20 * TX + t], v);
          y0[t] = v[0] + add, y1[t] = v[1] + add, y2[t] = v[2] + add, y3[t] = v[3] + add;
        });
      }
      for (int r = 0; r < 4; ++r) {
        const Index yy = 4 * ty + r;
        if (yy >= H) break;
        T* dst = plane + yy * W;
        const T* ph = rows + r * 4 * TX;
        const T *q0 = ph, *q1 = ph + TX, *q2 = ph + 2 * TX, *q3 = ph + 3 * TX;
        const Index full = W / 4;
        winograd::overlapping_blocks(full, [&](Index t) {  // the phases interleaved (a copy)
          dst[4 * t] = q0[t];
          dst[4 * t + 1] = q1[t];
          dst[4 * t + 2] = q2[t];
          dst[4 * t + 3] = q3[t];
        });
        for (Index xx = 4 * full; xx < W; ++xx) dst[xx] = ph[(xx % 4) * TX + full];
      }
    }
  });
}

/// dM = A·dY·Aᵀ for items b0 … b0+m−1 of dy [B, Cout, H, W] (the adjoint of output_transform).
template <typename T>
void output_adjoint(const Tensor4<T>& dy, Index b0, Index m, T* dM) {
  const Index Cout = dy.dimension(1), H = dy.dimension(2), W = dy.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt;
  parallel_items(m * Cout, m * Cout * Tt * 60, [&](int64_t i) {
    const Index j = i / Cout, o = i % Cout;
    const T* plane = dy.data() + ((b0 + j) * Cout + o) * H * W;
    // q[r][x][t]: output row r of the tile row, column phase x; w[a][x][t] = A over the rows
    T* q = thread_buffer<T, ThreadBufferSlot::winograd_rows>(40 * TX);
    T* w = q + 16 * TX;
    const Index S = winograd::xi_stride<T>(Cout * Ts), full = W / 4;
    for (Index ty = 0; ty < TY; ++ty) {
      for (int r = 0; r < 4; ++r) {
        T* ph = q + r * 4 * TX;
        const Index yy = 4 * ty + r;
        if (yy >= H) {
          std::fill_n(ph, 4 * TX, T(0));
          continue;
        }
        const T* src = plane + yy * W;
        T *q0 = ph, *q1 = ph + TX, *q2 = ph + 2 * TX, *q3 = ph + 3 * TX;
        winograd::overlapping_blocks(full, [&](Index t) {  // the row split into its phases (a copy)
          q0[t] = src[4 * t];
          q1[t] = src[4 * t + 1];
          q2[t] = src[4 * t + 2];
          q3[t] = src[4 * t + 3];
        });
        if (full < TX)
          for (int x = 0; x < 4; ++x) ph[x * TX + full] = 4 * full + x < W ? src[4 * full + x] : T(0);
      }
      for (int x = 0; x < 4; ++x) {
        const T *q0 = q + x * TX, *q1 = q0 + 4 * TX, *q2 = q1 + 4 * TX, *q3 = q2 + 4 * TX;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[6];
          a(q0[t], q1[t], q2[t], q3[t], v);
          for (int ra = 0; ra < 6; ++ra) w[(4 * ra + x) * TX + t] = v[ra];
        });
      }
      T* p = dM + o * Ts + j * Tt + ty * TX;
      for (int ra = 0; ra < 6; ++ra) {
        const T *w0 = w + (4 * ra) * TX, *w1 = w0 + TX, *w2 = w1 + TX, *w3 = w2 + TX;
        T* d0 = p + (6 * ra) * S;
        T *d1 = d0 + S, *d2 = d1 + S, *d3 = d2 + S, *d4 = d3 + S, *d5 = d4 + S;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[6];
          a(w0[t], w1[t], w2[t], w3[t], v);
          d0[t] = v[0], d1[t] = v[1], d2[t] = v[2], d3[t] = v[3], d4[t] = v[4], d5[t] = v[5];
        });
      }
    }
  });
}

/// dx[b0 + j] += the adjoint of input_transform applied to dV (same layout as V); with `add`
/// false, dx[b0 + j] = it.
template <typename T>
void input_adjoint_add(const T* dV, Index b0, Index m, bool reflect, Tensor4<T>& dx, bool add = true) {
  const Index C = dx.dimension(1), H = dx.dimension(2), W = dx.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt, E = TX + 1, R = 4 * E, PH = 4 * TY + 2;
  parallel_items(m * C, m * C * Tt * 80, [&](int64_t i) {
    const Index j = i / C, c = i % C;
    T* plane = dx.data() + ((b0 + j) * C + c) * H * W;
    // the padded plane's gradient, split into phases as in input_transform; h[a][k][t]: B over
    // the columns of one tile row's dV
    T* pad = thread_buffer<T, ThreadBufferSlot::winograd_plane>(PH * R + 36 * TX);
    T* h = pad + PH * R;
    std::fill_n(pad, PH * R, T(0));
    const Index S = winograd::xi_stride<T>(C * Ts);
    for (Index ty = 0; ty < TY; ++ty) {
      const T* p = dV + c * Ts + j * Tt + ty * TX;
      for (int ra = 0; ra < 6; ++ra) {  // B over the columns of row ra
        const T* u0 = p + (6 * ra) * S;
        const T *u1 = u0 + S, *u2 = u1 + S, *u3 = u2 + S, *u4 = u3 + S, *u5 = u4 + S;
        T* h0 = h + (6 * ra) * TX;
        winograd::overlapping_blocks(TX, [&](Index t) {
          T v[6];
          b(u0[t], u1[t], u2[t], u3[t], u4[t], u5[t], v);
          for (int k = 0; k < 6; ++k) h0[k * TX + t] = v[k];
        });
      }
      for (int k = 0; k < 6; ++k) {  // B over the rows; tile column k is phase k % 4, offset k / 4
        const T* hk = h + k * TX;
        const Index off = (k % 4) * E + k / 4;
        T* d0 = pad + (4 * ty) * R + off;
        T *d1 = d0 + R, *d2 = d1 + R, *d3 = d2 + R, *d4 = d3 + R, *d5 = d4 + R;
#pragma GCC ivdep
        for (Index t = 0; t < TX; ++t) {
          T v[6];
          b(hk[t], hk[6 * TX + t], hk[12 * TX + t], hk[18 * TX + t], hk[24 * TX + t], hk[30 * TX + t], v);
          d0[t] += v[0], d1[t] += v[1], d2[t] += v[2], d3[t] += v[3], d4[t] += v[4], d5[t] += v[5];
        }
      }
    }
    // fold the padded plane into dx: padded (py, q) is input (py − 1, q − 1)
    auto fold_row = [&](Index py, bool add_row) {
      const Index sy = winograd::padded_source(py - 1, H, reflect);
      if (sy < 0) return;
      const T* ph = pad + py * R;
      T* dst = plane + sy * W;
      // padded column 4t + r is input column 4t + r − 1: inside the row for lo_r ≤ t < hi_r; each
      // input column takes one cell, so the phases may go in any order: where all four are
      // inside (1 ≤ t < mid) in one interleaved pass, as split_row reads them
      const Index mid = std::max<Index>(1, std::min(E, (W + 1) / 4));
      auto phase = [&](int r, Index a, Index b) {
        const T* in = ph + r * E;
        const Index lo = std::max<Index>(a, r == 0 ? 1 : 0), hi = std::min({b, E, (W - r + 4) / 4});
        T* d = dst + r - 1;
        if (add_row)
          for (Index t = lo; t < hi; ++t) d[4 * t] += in[t];
        else
          for (Index t = lo; t < hi; ++t) d[4 * t] = in[t];
      };
      const T *p0 = ph, *p1 = ph + E, *p2 = ph + 2 * E, *p3 = ph + 3 * E;
      for (int r = 0; r < 4; ++r) phase(r, 0, 1);
      if (add_row)
        for (Index t = 1; t < mid; ++t) {
          dst[4 * t - 1] += p0[t];
          dst[4 * t] += p1[t];
          dst[4 * t + 1] += p2[t];
          dst[4 * t + 2] += p3[t];
        }
      else
        for (Index t = 1; t < mid; ++t) {
          dst[4 * t - 1] = p0[t];
          dst[4 * t] = p1[t];
          dst[4 * t + 1] = p2[t];
          dst[4 * t + 2] = p3[t];
        }
      for (int r = 0; r < 4; ++r) phase(r, mid, E);
      if (!reflect) return;
      auto padded = [&](Index q) { return ph[(q % 4) * E + q / 4]; };  // padded column q
      dst[winograd::padded_source(-1, W, true)] += padded(0);
      dst[winograd::padded_source(W, W, true)] += padded(W + 1);
    };
    winograd::fold_rows(PH, H, add, fold_row);
  });
}

}  // namespace winograd4
}  // namespace nn
}  // namespace coprou
