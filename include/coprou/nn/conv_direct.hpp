// The direct 3×3, stride-1, padding-1 convolution for few output channels (at most
// kDirectMaxOutChannels): the DepthNet's output heads above all (16 → 2 channels at full
// resolution), where im2col writes 9·Cin column entries per output pixel for a GEMM of 2 rows
// and Winograd's GEMMs would be 2 × Cin slivers. Every sum runs over padded rows (the row with
// its left and right padding cell, zero or reflected), vectorised along the row:
//   forward:  y[b,o,r,q] = bias[o] + Σ_c Σ_ky Σ_kx w[o,c,ky,kx]·xp[b,c,r+ky−1][q+kx]
//             (xp: the padded row; rows of zero padding add nothing), c, then ky, then kx;
//   weight gradient: dw[o,c,ky,kx] += Σ_b Σ_r Σ_q dy[b,o,r,q]·xp[b,c,r+ky−1][q+kx], each column q
//             summed in its own float lane over (b, r) in order, the lanes then added in double;
//   input gradient: dxp[b,c] = Σ_r Σ_o Σ_ky Σ_kx w·dy[b,o,r,·] scattered into the padded plane,
//             which the padding's adjoint then folds into dx (a reflected cell adds into the
//             cell it copies; zero padding drops it).
// Threads: forward over (item, row), the weight gradient over input channels, the input gradient
// over (item, channel) planes; each value is computed by one thread in a fixed order, so the
// results do not depend on the thread count.
#pragma once

#include <algorithm>

#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"
#include "coprou/nn/winograd.hpp"

namespace coprou {
namespace nn {
namespace direct {

constexpr Index kMaxOutChannels = 4;

// One input row with its padding cells: out[0] = padded column −1, out[1 … W] = src,
// out[W + 1] = padded column W (winograd::padded_source's rule: reflection, or replication of
// the only cell when W = 1, or zero).
template <typename T>
inline void pad_row(const T* src, Index W, bool reflect, T* out) {
  const Index l = winograd::padded_source(-1, W, reflect), r = winograd::padded_source(W, W, reflect);
  out[0] = l < 0 ? T(0) : src[l];
  std::copy_n(src, W, out + 1);
  out[W + 1] = r < 0 ? T(0) : src[r];
}

// Row r + ky − 1 of plane (b, c) of x [B,C,H,W], padded by pad_row, into out (W + 2 values);
// false, and out untouched, for a row of zero padding.
template <typename T>
inline bool padded_row(const Tensor4<T>& x, Index b, Index c, Index r, Index ky, bool reflect, T* out) {
  const Index C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  const Index sy = winograd::padded_source(r + ky - 1, H, reflect);
  if (sy < 0) return false;
  pad_row(x.data() + ((b * C + c) * H + sy) * W, W, reflect, out);
  return true;
}

/// y [B,Co,H,W] = the convolution of x [B,Ci,H,W] with w [Co,Ci,3,3] (+ bias when not null).
template <typename T>
void forward(const Tensor4<T>& x, const T* w, const T* bias, Index Co, bool reflect, Tensor4<T>& y) {
  const Index B = x.dimension(0), Ci = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  parallel_items(B * H, B * H * W * Ci * Co * 9, [&](int64_t i) {
    const Index b = i / H, r = i % H;
    T* acc = thread_buffer<T, ThreadBufferSlot::conv_direct>(Co * W + W + 2);
    T* prow = acc + Co * W;
    for (Index o = 0; o < Co; ++o) std::fill_n(acc + o * W, W, bias ? bias[o] : T(0));
    for (Index c = 0; c < Ci; ++c)
      for (Index ky = 0; ky < 3; ++ky) {
        if (!padded_row(x, b, c, r, ky, reflect, prow)) continue;
        for (Index o = 0; o < Co; ++o) {
          const T* k = w + ((o * Ci + c) * 3 + ky) * 3;
          const T w0 = k[0], w1 = k[1], w2 = k[2];
          T* a = acc + o * W;
#pragma GCC ivdep
          for (Index q = 0; q < W; ++q) a[q] += w0 * prow[q] + w1 * prow[q + 1] + w2 * prow[q + 2];
        }
      }
    for (Index o = 0; o < Co; ++o) std::copy_n(acc + o * W, W, y.data() + ((b * Co + o) * H + r) * W);
  });
}

/// dw [Co,Ci,3,3] += the weight gradient for dy [B,Co,H,W].
template <typename T>
void weight_gradient_add(const Tensor4<T>& x, const Tensor4<T>& dy, bool reflect, T* dw) {
  const Index B = x.dimension(0), Ci = x.dimension(1), H = x.dimension(2), W = x.dimension(3), Co = dy.dimension(1);
  parallel_items(Ci, B * H * W * Ci * Co * 9, [&](int64_t c) {
    // lanes[(o·3 + ky)·3 + kx][q]: column q's sum over (b, r) in float, then the row in double
    T* lanes = thread_buffer<T, ThreadBufferSlot::conv_direct>(Co * 9 * W + W + 2);
    T* prow = lanes + Co * 9 * W;
    std::fill_n(lanes, Co * 9 * W, T(0));
    for (Index b = 0; b < B; ++b)
      for (Index r = 0; r < H; ++r)
        for (Index ky = 0; ky < 3; ++ky) {
          if (!padded_row(x, b, c, r, ky, reflect, prow)) continue;
          for (Index o = 0; o < Co; ++o) {
            const T* d = dy.data() + ((b * Co + o) * H + r) * W;
            T* l0 = lanes + ((o * 3 + ky) * 3) * W;
            T *l1 = l0 + W, *l2 = l1 + W;
#pragma GCC ivdep
            for (Index q = 0; q < W; ++q) {
              l0[q] += d[q] * prow[q];
              l1[q] += d[q] * prow[q + 1];
              l2[q] += d[q] * prow[q + 2];
            }
          }
        }
    for (Index o = 0; o < Co; ++o)
      for (Index k = 0; k < 9; ++k) {
        const T* l = lanes + (o * 9 + k) * W;
        double s = 0;
        for (Index q = 0; q < W; ++q) s += static_cast<double>(l[q]);
        dw[(o * Ci + c) * 9 + k] += static_cast<T>(s);
      }
  });
}

/// dx [B,Ci,H,W] (+)= the input gradient for dy [B,Co,H,W] (added when `add`, else written).
template <typename T>
void input_gradient(const Tensor4<T>& dy, const T* w, Index Ci, bool reflect, Tensor4<T>& dx, bool add) {
  const Index B = dy.dimension(0), Co = dy.dimension(1), H = dy.dimension(2), W = dy.dimension(3), R = W + 2;
  parallel_items(B * Ci, B * H * W * Ci * Co * 9, [&](int64_t i) {
    const Index b = i / Ci, c = i % Ci;
    T* dxp = thread_buffer<T, ThreadBufferSlot::conv_direct>((H + 2) * R);  // padded rows −1 … H
    std::fill_n(dxp, (H + 2) * R, T(0));
    for (Index r = 0; r < H; ++r)
      for (Index o = 0; o < Co; ++o) {
        const T* d = dy.data() + ((b * Co + o) * H + r) * W;
        for (Index ky = 0; ky < 3; ++ky) {
          const T* k = w + ((o * Ci + c) * 3 + ky) * 3;
          const T w0 = k[0], w1 = k[1], w2 = k[2];
          T* p = dxp + (r + ky) * R;  // padded column j gets Σ_kx w[kx]·d[j − kx] over 0 ≤ j − kx < W
          if (W == 1) {
            p[0] += w0 * d[0], p[1] += w1 * d[0], p[2] += w2 * d[0];
            continue;
          }
          p[0] += w0 * d[0];
          p[1] += w0 * d[1] + w1 * d[0];
#pragma GCC ivdep
          for (Index j = 2; j < W; ++j) p[j] += w0 * d[j] + w1 * d[j - 1] + w2 * d[j - 2];
          p[W] += w1 * d[W - 1] + w2 * d[W - 2];
          p[W + 1] += w2 * d[W - 1];
        }
      }
    T* plane = dx.data() + (b * Ci + c) * H * W;
    if (!add) std::fill_n(plane, H * W, T(0));
    const Index l = winograd::padded_source(-1, W, reflect), rr = winograd::padded_source(W, W, reflect);
    for (Index py = 0; py < H + 2; ++py) {  // the padding's adjoint, padded rows in order
      const Index sy = winograd::padded_source(py - 1, H, reflect);
      if (sy < 0) continue;
      const T* p = dxp + py * R;
      T* dst = plane + sy * W;
      for (Index q = 0; q < W; ++q) dst[q] += p[q + 1];
      if (l >= 0) dst[l] += p[0];
      if (rr >= 0) dst[rr] += p[W + 1];
    }
  });
}

}  // namespace direct
}  // namespace nn
}  // namespace coprou
