// Winograd F(2×2, 3×3) for the 3×3, stride-1, padding-1 convolutions (Lavin & Gray 2016), forward
// and backward, zero or reflection padding. Each 2×2 block of outputs ("tile") is computed from
// the 4×4 block of the padded input above it:
//   U = G·g·Gᵀ (per output/input channel pair), V = Bᵀ·d·B (per input channel and tile),
//   M[ξ] = U[ξ] · V[ξ] for each of the 16 positions ξ of the 4×4 transform (a GEMM
//   [Cout, Cin]·[Cin, tiles]), Y = Aᵀ·M·A (+ bias).
//   G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1], Bᵀ = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1],
//   Aᵀ = [1 1 1 0; 0 1 −1 −1].
// 16 products of Cin·Cout per tile instead of 36 (2.25× fewer multiplications than im2col), and
// the transformed input is 4× the input, not 9×. The backward is the exact adjoint of the same
// chain: dM = A·dY·Aᵀ, dU[ξ] += dM[ξ]·V[ξ]ᵀ, dV[ξ] = U[ξ]ᵀ·dM[ξ], dd = B·dV·Bᵀ scattered back
// onto the overlapping input blocks and folded through the padding (a reflected cell adds into
// the cell it copied), dW += Gᵀ·dU·G.
// Layout for a chunk of m batch items with TY×TX tiles each (TY = ⌈H/2⌉, TX = ⌈W/2⌉): tile
// t = j·TY·TX + ty·TX + tx; V is [16][Cin][m·TY·TX], M [16][Cout][m·TY·TX], U [16][Cout][Cin],
// each ξ block xi_stride() scalars after the one before (a little more than its size).
// Tiles past an odd H or W read zeros beyond the padding; their extra outputs are dropped.
// Threads: the transforms run over (item, channel) and the 16 GEMMs over ξ, each GEMM serial
// (Eigen does not nest inside a parallel region), so every value is computed the same way at
// any thread count: results do not depend on it.
#pragma once

#include <algorithm>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {
namespace winograd {

constexpr int kTaps = 16;  // the 4×4 transform positions ξ = 4a + b

/// Tiles of m×m outputs of one item: ⌈H/m⌉ rows of ⌈W/m⌉.
template <int m>
struct TilingOf {
  Index H = 0, W = 0, TY = 0, TX = 0;
  TilingOf(Index h, Index w) : H(h), W(w), TY((h + m - 1) / m), TX((w + m - 1) / m) {}
  Index tiles() const { return TY * TX; }
};
using Tiling = TilingOf<2>;

/// The distance (in scalars) between consecutive ξ blocks of U, V or M when a block holds n:
/// n rounded up to whole cache lines, and to an odd number of them. The transforms read or write
/// the 16 or 36 blocks at once, and when the distance was a multiple of 4 KiB (64 channels ×
/// 832 tiles) all those streams fell in the same L1 sets: a 64-channel F(4×4) conv at 32×104 ran
/// 23 % slower than at 28×104 per pixel. The layout changes, not a value.
template <typename T>
constexpr Index xi_stride(Index n) {
  constexpr Index line = Index(64 / sizeof(T));
  const Index lines = (n + line - 1) / line;
  return (lines % 2 == 0 ? lines + 1 : lines) * line;
}

/// U[ξ][o][c] = (G·w[o][c]·Gᵀ)[ξ] for w [Cout, Cin, 3, 3]. Vectorised over c: w[o] is first
/// turned into 9 rows of Cin, and each U[ξ][o] row is written as one contiguous run (writing the
/// 16 values of one (o, c) at once strides by Cout·Cin, which at 512×512 hits one cache set).
template <typename T>
void transform_weights(const T* w, Index Cout, Index Cin, T* U) {
  const Index OC = Cout * Cin, SU = xi_stride<T>(OC);
  parallel_items(Cout, OC * 60, [&](int64_t o) {
    const T h = T(0.5);
    T* g = thread_buffer<T, ThreadBufferSlot::winograd_weights>(21 * Cin);  // g[k][c] (9 rows), then t = G·g (12 rows)
    T* t = g + 9 * Cin;
    const T* wo = w + o * Cin * 9;
    for (Index c = 0; c < Cin; ++c)
      for (int k = 0; k < 9; ++k) g[k * Cin + c] = wo[c * 9 + k];
    for (int k = 0; k < 3; ++k) {
      const T *g0 = g + k * Cin, *g1 = g + (3 + k) * Cin, *g2 = g + (6 + k) * Cin;
      T *t0 = t + k * Cin, *t1 = t + (3 + k) * Cin, *t2 = t + (6 + k) * Cin, *t3 = t + (9 + k) * Cin;
      for (Index c = 0; c < Cin; ++c) {
        t0[c] = g0[c];
        t1[c] = h * (g0[c] + g1[c] + g2[c]);
        t2[c] = h * (g0[c] - g1[c] + g2[c]);
        t3[c] = g2[c];
      }
    }
    for (int a = 0; a < 4; ++a) {  // (G·g)·Gᵀ, row a of G·g
      const T *r0 = t + (3 * a) * Cin, *r1 = r0 + Cin, *r2 = r1 + Cin;
      T *u0 = U + (4 * a) * SU + o * Cin, *u1 = u0 + SU, *u2 = u1 + SU, *u3 = u2 + SU;
      for (Index c = 0; c < Cin; ++c) {
        u0[c] = r0[c];
        u1[c] = h * (r0[c] + r1[c] + r2[c]);
        u2[c] = h * (r0[c] - r1[c] + r2[c]);
        u3[c] = r2[c];
      }
    }
  });
}

/// dw[o][c] += Gᵀ·dU[·][o][c]·G, the adjoint of transform_weights (vectorised the same way).
template <typename T>
void weight_gradient_add(const T* dU, Index Cout, Index Cin, T* dw) {
  const Index OC = Cout * Cin, SU = xi_stride<T>(OC);
  parallel_items(Cout, OC * 60, [&](int64_t o) {
    const T h = T(0.5);
    T* z = thread_buffer<T, ThreadBufferSlot::winograd_weights>(21 * Cin);  // z = dU·G (12 rows: [a][k]), then g[k][c] (9 rows)
    T* g = z + 12 * Cin;
    for (int a = 0; a < 4; ++a) {
      const T* u0 = dU + (4 * a) * SU + o * Cin;
      const T *u1 = u0 + SU, *u2 = u1 + SU, *u3 = u2 + SU;
      T *z0 = z + (3 * a) * Cin, *z1 = z0 + Cin, *z2 = z1 + Cin;
      for (Index c = 0; c < Cin; ++c) {
        z0[c] = u0[c] + h * (u1[c] + u2[c]);
        z1[c] = h * (u1[c] - u2[c]);
        z2[c] = h * (u1[c] + u2[c]) + u3[c];
      }
    }
    for (int k = 0; k < 3; ++k) {  // Gᵀ·(dU·G)
      const T *z0 = z + k * Cin, *z1 = z + (3 + k) * Cin, *z2 = z + (6 + k) * Cin, *z3 = z + (9 + k) * Cin;
      T *g0 = g + k * Cin, *g1 = g + (3 + k) * Cin, *g2 = g + (6 + k) * Cin;
      for (Index c = 0; c < Cin; ++c) {
        g0[c] = z0[c] + h * (z1[c] + z2[c]);
        g1[c] = h * (z1[c] - z2[c]);
        g2[c] = h * (z1[c] + z2[c]) + z3[c];
      }
    }
    T* wo = dw + o * Cin * 9;
    for (Index c = 0; c < Cin; ++c)
      for (int k = 0; k < 9; ++k) wo[c * 9 + k] += g[k * Cin + c];
  });
}

// f(t) for every t in [0, n), in blocks of 16 (or, for 8 ≤ n < 16, of 8) consecutive t that the
// compiler vectorises whole; when n is not a multiple of the block the last block starts at
// n − block, overlapping the one before, so f must only store values that depend on t alone
// (running it twice for a t writes the same bits again: never for `+=`). Tile rows are short
// (⌈W/4⌉ = 13 or 26 at 416×128), and the scalar remainder a plain loop leaves was up to a third
// of a transform's time.
template <int kBlock, typename F>
inline void overlapping_blocks_of(Index n, F& f) {
  for (Index t0 = 0; t0 < n; t0 += kBlock) {
    const Index b = std::min(t0, n - kBlock);
#pragma GCC ivdep
    for (Index k = 0; k < kBlock; ++k) f(b + k);
  }
}
template <typename F>
inline void overlapping_blocks(Index n, F&& f) {
  if (n >= 16)
    overlapping_blocks_of<16>(n, f);
  else if (n >= 8)
    overlapping_blocks_of<8>(n, f);
  else
    for (Index t = 0; t < n; ++t) f(t);
}

// Source index of a coordinate of the 1-padded plane, as Conv2d::source_index: −1 for a zero.
inline Index padded_source(Index i, Index n, bool reflect) {
  if (i >= 0 && i < n) return i;
  if (i < -1 || i > n) return -1;  // beyond the padding: read only by dropped outputs
  if (!reflect) return -1;
  if (n == 1) return 0;
  return i < 0 ? 1 : n - 2;
}

// One input row as the padded row's even cells (padded column 2t = input column 2t − 1) and odd
// cells (2t + 1 = input column 2t), E of each; cells past the padding read 0.
template <typename T>
inline void split_row(const T* src, Index W, Index E, bool reflect, T* ev, T* od) {
  auto cell = [&](Index ix) {
    const Index s = padded_source(ix, W, reflect);
    return s < 0 ? T(0) : src[s];
  };
  auto edge = [&](Index t) {
    ev[t] = cell(2 * t - 1);
    od[t] = cell(2 * t);
  };
  // input columns 2t − 1 and 2t inside [0, W) for lo ≤ t < hi: both phases in one pass
  const Index lo = std::min<Index>(1, E), hi = std::max(lo, std::min(E, (W + 1) / 2));
  for (Index t = 0; t < lo; ++t) edge(t);
  overlapping_blocks(hi - lo, [&](Index k) {  // a copy: blocks may overlap
    const Index t = lo + k;
    ev[t] = src[2 * t - 1];
    od[t] = src[2 * t];
  });
  for (Index t = hi; t < E; ++t) edge(t);
}

/// Folds the PH rows of a padded plane's gradient into the H rows of dx: fold_row(py, add) for
/// each. Adding: in row order. Overwriting: the rows inside (py = 1 … H, one per input row) set
/// their row first, then the padding rows (reflected onto inside rows, or dropped) add.
template <typename Fold>
inline void fold_rows(Index PH, Index H, bool add, Fold&& fold_row) {
  if (add) {
    for (Index py = 0; py < PH; ++py) fold_row(py, true);
    return;
  }
  for (Index py = 1; py <= H; ++py) fold_row(py, false);
  for (Index py = 0; py < PH; ++py)
    if (py < 1 || py > H) fold_row(py, true);
}

/// V for items b0 … b0+m−1 of x [B, C, H, W] (see the layout above).
template <typename T>
void input_transform(const Tensor4<T>& x, Index b0, Index m, bool reflect, T* V) {
  const Index C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt, E = TX + 1;
  parallel_items(m * C, m * C * Tt * 64, [&](int64_t i) {
    const Index j = i / C, c = i % C;
    const T* plane = x.data() + ((b0 + j) * C + c) * H * W;
    // the padded plane (rows −1 … 2·TY, beyond the padding zeros), each row split once into even
    // cells (padded column 2t, input column 2t − 1) and odd cells (2t + 1, input column 2t),
    // E = TX + 1 of each; tile row ty reads padded rows 2ty … 2ty + 3
    const Index PH = 2 * TY + 2;
    T* split = thread_buffer<T, ThreadBufferSlot::winograd_plane>(PH * 2 * E);
    for (Index py = 0; py < PH; ++py) {
      T* ev = split + py * 2 * E;
      const Index sy = padded_source(py - 1, H, reflect);
      if (sy < 0)
        std::fill_n(ev, 2 * E, T(0));
      else
        split_row(plane + sy * W, W, E, reflect, ev, ev + E);
    }
    for (Index ty = 0; ty < TY; ++ty) {
      const T* rows = split + 2 * ty * 2 * E;
      // Bᵀ over the rows, then over the columns: v[a][0] = e[t] − e[t+1], v[a][1] = o[t] + e[t+1],
      // v[a][2] = e[t+1] − o[t], v[a][3] = o[t] − o[t+1] with (e, o) the row combination a.
      const T *e0 = rows, *o0 = rows + E, *e1 = rows + 2 * E, *o1 = rows + 3 * E;
      const T *e2 = rows + 4 * E, *o2 = rows + 5 * E, *e3 = rows + 6 * E, *o3 = rows + 7 * E;
      T* out = V + c * Ts + j * Tt + ty * TX;
      const Index S = xi_stride<T>(C * Ts);  // stride between ξ
      T *v0 = out, *v1 = out + S, *v2 = out + 2 * S, *v3 = out + 3 * S, *v4 = out + 4 * S, *v5 = out + 5 * S;
      T *v6 = out + 6 * S, *v7 = out + 7 * S, *v8 = out + 8 * S, *v9 = out + 9 * S, *v10 = out + 10 * S;
      T *v11 = out + 11 * S, *v12 = out + 12 * S, *v13 = out + 13 * S, *v14 = out + 14 * S, *v15 = out + 15 * S;
      overlapping_blocks(TX, [&](Index t) {
        // row combinations a = 0 … 3: r0 − r2, r1 + r2, r2 − r1, r1 − r3
        const T ae0 = e0[t] - e2[t], ae1 = e0[t + 1] - e2[t + 1], ao0 = o0[t] - o2[t], ao1 = o0[t + 1] - o2[t + 1];
        const T be0 = e1[t] + e2[t], be1 = e1[t + 1] + e2[t + 1], bo0 = o1[t] + o2[t], bo1 = o1[t + 1] + o2[t + 1];
        const T ce0 = e2[t] - e1[t], ce1 = e2[t + 1] - e1[t + 1], co0 = o2[t] - o1[t], co1 = o2[t + 1] - o1[t + 1];
        const T de0 = e1[t] - e3[t], de1 = e1[t + 1] - e3[t + 1], do0 = o1[t] - o3[t], do1 = o1[t + 1] - o3[t + 1];
        v0[t] = ae0 - ae1, v1[t] = ao0 + ae1, v2[t] = ae1 - ao0, v3[t] = ao0 - ao1;
        v4[t] = be0 - be1, v5[t] = bo0 + be1, v6[t] = be1 - bo0, v7[t] = bo0 - bo1;
        v8[t] = ce0 - ce1, v9[t] = co0 + ce1, v10[t] = ce1 - co0, v11[t] = co0 - co1;
        v12[t] = de0 - de1, v13[t] = do0 + de1, v14[t] = de1 - do0, v15[t] = do0 - do1;
      });
    }
  });
}

/// y[b0 + j] = Aᵀ·M·A (+ bias) for items b0 … b0+m−1 of y [B, Cout, H, W].
template <typename T>
void output_transform(const T* M, Index b0, Index m, const T* bias, Tensor4<T>& y) {
  const Index Cout = y.dimension(1), H = y.dimension(2), W = y.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt;
  parallel_items(m * Cout, m * Cout * Tt * 40, [&](int64_t i) {
    const Index j = i / Cout, o = i % Cout;
    T* plane = y.data() + ((b0 + j) * Cout + o) * H * W;
    const T add = bias ? bias[o] : T(0);
    T* rows = thread_buffer<T, ThreadBufferSlot::winograd_rows>(4 * TX);  // output rows 0/1, even/odd columns
    const Index S = xi_stride<T>(Cout * Ts);
    for (Index ty = 0; ty < TY; ++ty) {
      const T* p = M + o * Ts + j * Tt + ty * TX;
      T *ye0 = rows, *yo0 = rows + TX, *ye1 = rows + 2 * TX, *yo1 = rows + 3 * TX;
      overlapping_blocks(TX, [&](Index t) {
        T s0[4], s1[4];  // Aᵀ over the rows: m0 + m1 + m2, m1 − m2 − m3
        for (int b = 0; b < 4; ++b) {
          const T m0 = p[b * S + t], m1 = p[(4 + b) * S + t], m2 = p[(8 + b) * S + t], m3 = p[(12 + b) * S + t];
          s0[b] = m0 + m1 + m2;
          s1[b] = m1 - m2 - m3;
        }
        ye0[t] = s0[0] + s0[1] + s0[2] + add;
        yo0[t] = s0[1] - s0[2] - s0[3] + add;
        ye1[t] = s1[0] + s1[1] + s1[2] + add;
        yo1[t] = s1[1] - s1[2] - s1[3] + add;
      });
      for (int r = 0; r < 2; ++r) {
        const Index yy = 2 * ty + r;
        if (yy >= H) break;
        T* dst = plane + yy * W;
        const T *ev = rows + 2 * r * TX, *od = ev + TX;
        overlapping_blocks(W / 2, [&](Index t) {  // the phases interleaved (a copy)
          dst[2 * t] = ev[t];
          dst[2 * t + 1] = od[t];
        });
        if (W % 2) dst[W - 1] = ev[TX - 1];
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
  parallel_items(m * Cout, m * Cout * Tt * 40, [&](int64_t i) {
    const Index j = i / Cout, o = i % Cout;
    const T* plane = dy.data() + ((b0 + j) * Cout + o) * H * W;
    T* rows = thread_buffer<T, ThreadBufferSlot::winograd_rows>(4 * TX);
    const Index S = xi_stride<T>(Cout * Ts);
    for (Index ty = 0; ty < TY; ++ty) {
      for (int r = 0; r < 2; ++r) {
        T *ev = rows + 2 * r * TX, *od = ev + TX;
        const Index yy = 2 * ty + r;
        if (yy >= H) {
          std::fill_n(ev, 2 * TX, T(0));
          continue;
        }
        const T* src = plane + yy * W;
        overlapping_blocks(W / 2, [&](Index t) {  // the row split into its phases (a copy)
          ev[t] = src[2 * t];
          od[t] = src[2 * t + 1];
        });
        if (W % 2) {
          ev[TX - 1] = src[W - 1];
          od[TX - 1] = T(0);
        }
      }
      T* p = dM + o * Ts + j * Tt + ty * TX;
      const T *de0 = rows, *do0 = rows + TX, *de1 = rows + 2 * TX, *do1 = rows + 3 * TX;
      overlapping_blocks(TX, [&](Index t) {
        // Q_r = (e, e + o, e − o, −o) of output row r; dM[a] = (Q0, Q0 + Q1, Q0 − Q1, −Q1)
        const T q0[4] = {de0[t], de0[t] + do0[t], de0[t] - do0[t], -do0[t]};
        const T q1[4] = {de1[t], de1[t] + do1[t], de1[t] - do1[t], -do1[t]};
        for (int b = 0; b < 4; ++b) {
          p[b * S + t] = q0[b];
          p[(4 + b) * S + t] = q0[b] + q1[b];
          p[(8 + b) * S + t] = q0[b] - q1[b];
          p[(12 + b) * S + t] = -q1[b];
        }
      });
    }
  });
}

/// dx[b0 + j] += the adjoint of input_transform applied to dV (same layout as V); with `add`
/// false, dx[b0 + j] = it.
template <typename T>
void input_adjoint_add(const T* dV, Index b0, Index m, bool reflect, Tensor4<T>& dx, bool add = true) {
  const Index C = dx.dimension(1), H = dx.dimension(2), W = dx.dimension(3);
  const Tiling tl(H, W);
  const Index TX = tl.TX, TY = tl.TY, Tt = tl.tiles(), Ts = m * Tt, E = TX + 1, PH = 2 * TY + 2;
  parallel_items(m * C, m * C * Tt * 64, [&](int64_t i) {
    const Index j = i / C, c = i % C;
    T* plane = dx.data() + ((b0 + j) * C + c) * H * W;
    // the padded plane's gradient, each row split into even and odd cells as in input_transform
    T* pad = thread_buffer<T, ThreadBufferSlot::winograd_plane>(PH * 2 * E + 16 * TX);
    T* dd = pad + PH * 2 * E;  // dd[r][s][t] of one tile row
    std::fill_n(pad, PH * 2 * E, T(0));
    const Index S = xi_stride<T>(C * Ts);
    for (Index ty = 0; ty < TY; ++ty) {
      const T* p = dV + c * Ts + j * Tt + ty * TX;
      overlapping_blocks(TX, [&](Index t) {
        T w[4][4];  // dV·Bᵀ: (v0, v1 − v2 + v3, −v0 + v1 + v2, −v3) over b, per a
        for (int a = 0; a < 4; ++a) {
          const T u0 = p[(4 * a) * S + t], u1 = p[(4 * a + 1) * S + t], u2 = p[(4 * a + 2) * S + t],
                  u3 = p[(4 * a + 3) * S + t];
          w[a][0] = u0;
          w[a][1] = u1 - u2 + u3;
          w[a][2] = u1 + u2 - u0;
          w[a][3] = -u3;
        }
        for (int s = 0; s < 4; ++s) {  // B·(dV·Bᵀ): the same over a
          dd[(0 * 4 + s) * TX + t] = w[0][s];
          dd[(1 * 4 + s) * TX + t] = w[1][s] - w[2][s] + w[3][s];
          dd[(2 * 4 + s) * TX + t] = w[1][s] + w[2][s] - w[0][s];
          dd[(3 * 4 + s) * TX + t] = -w[3][s];
        }
      });
      for (int r = 0; r < 4; ++r) {  // tile columns 2t … 2t+3 = even t, odd t, even t+1, odd t+1
        T* ev = pad + (2 * ty + r) * 2 * E;
        T* od = ev + E;
        const T *s0 = dd + (r * 4) * TX, *s1 = s0 + TX, *s2 = s1 + TX, *s3 = s2 + TX;
        for (Index t = 0; t < TX; ++t) ev[t] += s0[t];
        for (Index t = 0; t < TX; ++t) od[t] += s1[t];
        for (Index t = 0; t < TX; ++t) ev[t + 1] += s2[t];
        for (Index t = 0; t < TX; ++t) od[t + 1] += s3[t];
      }
    }
    // fold the padded plane into dx: padded (py, q) is input (py − 1, q − 1)
    auto fold_row = [&](Index py, bool add_row) {
      const Index sy = padded_source(py - 1, H, reflect);
      if (sy < 0) return;
      T* dst = plane + sy * W;
      const T* ev = pad + py * 2 * E;
      const T* od = ev + E;
      // ev[t] is input column 2t − 1 (t ≥ 1), od[t] column 2t; one cell each, so in one pass for
      // 1 ≤ t < (W + 1)/2, then od[0] and, for an even W, ev[W/2]
      const Index both = (W + 1) / 2;
      if (add_row) {
        for (Index t = 1; t < both; ++t) {
          dst[2 * t - 1] += ev[t];
          dst[2 * t] += od[t];
        }
        dst[0] += od[0];
        if (W % 2 == 0) dst[W - 1] += ev[W / 2];
      } else {
        for (Index t = 1; t < both; ++t) {
          dst[2 * t - 1] = ev[t];
          dst[2 * t] = od[t];
        }
        dst[0] = od[0];
        if (W % 2 == 0) dst[W - 1] = ev[W / 2];
      }
      if (!reflect) return;
      const Index left = padded_source(-1, W, true), right = padded_source(W, W, true);
      dst[left] += ev[0];                                      // input column −1: padded 0
      dst[right] += (W + 1) % 2 == 0 ? ev[(W + 1) / 2] : od[W / 2];  // input column W: padded W + 1
    };
    fold_rows(PH, H, add, fold_row);
  });
}

}  // namespace winograd
}  // namespace nn
}  // namespace coprou
