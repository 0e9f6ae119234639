// Upsampling and channel concatenation.
//   nearest ×s:  y[b,c,i,j] = x[b,c,⌊i/s⌋,⌊j/s⌋]          dx[⌊i/s⌋,⌊j/s⌋] += dy[i,j]
//   nearest to Ho×Wo (PyTorch's F.interpolate(size=…, mode='nearest')):
//     src = min(⌊dst · s⌋, in − 1) with s = in/out and the product in float (PyTorch's rule;
//     out = in gives src = dst, out = 2·in gives ⌊dst/2⌋, the same as nearest ×2);
//     y[b,c,i,j] = x[b,c,src_y(i),src_x(j)],   dx[src_y(i),src_x(j)] += dy[i,j]
//   bilinear to Ho×Wo (PyTorch's F.interpolate):
//     align_corners = false: src = max(0, (dst + ½)·(in/out) − ½)
//     align_corners = true:  src = dst·(in − 1)/(out − 1)
//     i0 = ⌊src⌋, i1 = min(i0 + 1, in − 1), λ = src − i0,  y = Σ of the 4 corner weights · x
//     backward scatters dy with the same weights.
//   concat:      y = [a; b] along channels, backward splits dy.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

// x [B,C,H,W] → y [B,C,s·H,s·W]
template <typename T>
void upsample_nearest_forward(const Tensor4<T>& x, Tensor4<T>& y, Index scale = 2) {
  const Index B = x.dimension(0), C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  const Index Ho = H * scale, Wo = W * scale;
  ensure_shape(y, {B, C, Ho, Wo});
  parallel_items(B * C, y.size(), [&](int64_t bc) {
    const T* p = x.data() + bc * H * W;
    T* q = y.data() + bc * Ho * Wo;
    for (Index i = 0; i < Ho; ++i)
      for (Index j = 0; j < Wo; ++j) q[i * Wo + j] = p[(i / scale) * W + j / scale];
  });
}

template <typename T>
void upsample_nearest_backward(const Tensor4<T>& dy, Tensor4<T>& dx, Index scale = 2) {
  const Index H = dx.dimension(2), W = dx.dimension(3), Ho = H * scale, Wo = W * scale;
  expect_shape(dy, {dx.dimension(0), dx.dimension(1), Ho, Wo}, "upsample_nearest_backward: dy");
  parallel_items(dx.dimension(0) * dx.dimension(1), dy.size(), [&](int64_t bc) {
    const T* g = dy.data() + bc * Ho * Wo;
    T* d = dx.data() + bc * H * W;
    for (Index i = 0; i < Ho; ++i)
      for (Index j = 0; j < Wo; ++j) d[(i / scale) * W + j / scale] += g[i * Wo + j];
  });
}

namespace detail {
/// PyTorch's nearest source index (aten/src/ATen/native/UpSample.h, nearest_idx, size given):
/// the exact cases first, then floorf(dst · (float)in/out), clamped to in − 1.
inline Index nearest_source(Index dst, Index in, Index out) {
  if (out == in) return dst;
  if (out == 2 * in) return dst >> 1;
  const float scale = static_cast<float>(in) / static_cast<float>(out);
  return std::min<Index>(static_cast<Index>(std::floor(static_cast<float>(dst) * scale)), in - 1);
}
inline void nearest_table(Index in, Index out, std::vector<Index>& table) {
  table.resize(static_cast<size_t>(out));  // no allocation when the size is unchanged
  for (Index d = 0; d < out; ++d) table[d] = nearest_source(d, in, out);
}
}  // namespace detail

/// The source rows and columns of one nearest call site (recomputed only when the sizes change).
struct NearestCache {
  std::vector<Index> iy, ix;  // [Ho], [Wo]
  Index H = -1, W = -1, Ho = -1, Wo = -1;
  void update(Index h, Index w, Index ho, Index wo) {
    if (h == H && w == W && ho == Ho && wo == Wo) return;
    detail::nearest_table(h, ho, iy);
    detail::nearest_table(w, wo, ix);
    H = h, W = w, Ho = ho, Wo = wo;
  }
};

namespace detail {
// x [B,C,H,W] → channels 0 … C−1 of y [B,Cy,Ho,Wo] (Cy ≥ C), the cache updated
template <typename T>
void nearest_into(const Tensor4<T>& x, Tensor4<T>& y, NearestCache& cache) {
  const Index B = x.dimension(0), C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  const Index Cy = y.dimension(1), Ho = y.dimension(2), Wo = y.dimension(3);
  if (y.dimension(0) != B || Cy < C)  // the message only on failure: no allocation per call
    fail("upsample_nearest: output ", shape_string(shape_of(y)), " cannot hold input ", shape_string(shape_of(x)));
  cache.update(H, W, Ho, Wo);
  const Index* iy = cache.iy.data();
  const Index* ix = cache.ix.data();
  parallel_items(B * C, B * C * Ho * Wo, [&](int64_t bc) {
    const T* p = x.data() + bc * H * W;
    T* q = y.data() + ((bc / C) * Cy + bc % C) * Ho * Wo;
    for (Index i = 0; i < Ho; ++i) {
      const T* row = p + iy[i] * W;
      for (Index j = 0; j < Wo; ++j) q[i * Wo + j] = row[ix[j]];
    }
  });
}
}  // namespace detail

// x [B,C,H,W] → y [B,C,Ho,Wo]
template <typename T>
void upsample_nearest_to_forward(const Tensor4<T>& x, Tensor4<T>& y, Index Ho, Index Wo, NearestCache& cache) {
  check(Ho > 0 && Wo > 0, "upsample_nearest_to: empty output size");
  ensure_shape(y, {x.dimension(0), x.dimension(1), Ho, Wo});
  detail::nearest_into(x, y, cache);
}

namespace detail {
// Accumulates the adjoint of nearest_into: channels 0 … C−1 of dy [B,Cy,Ho,Wo] into dx [B,C,H,W].
template <typename T>
void nearest_adjoint_add(const Tensor4<T>& dy, Tensor4<T>& dx, NearestCache& cache) {
  const Index B = dx.dimension(0), C = dx.dimension(1), H = dx.dimension(2), W = dx.dimension(3);
  const Index Cy = dy.dimension(1), Ho = dy.dimension(2), Wo = dy.dimension(3);
  cache.update(H, W, Ho, Wo);
  const Index* iy = cache.iy.data();
  const Index* ix = cache.ix.data();
  parallel_items(B * C, B * C * Ho * Wo, [&](int64_t bc) {
    const T* g = dy.data() + ((bc / C) * Cy + bc % C) * Ho * Wo;
    T* d = dx.data() + bc * H * W;
    for (Index i = 0; i < Ho; ++i) {
      T* row = d + iy[i] * W;
      for (Index j = 0; j < Wo; ++j) row[ix[j]] += g[i * Wo + j];
    }
  });
}
}  // namespace detail

/// dy [B,C,Ho,Wo]; accumulates into dx [B,C,H,W] (the forward's input shape).
template <typename T>
void upsample_nearest_to_backward(const Tensor4<T>& dy, Tensor4<T>& dx, NearestCache& cache) {
  check(dy.dimension(0) == dx.dimension(0) && dy.dimension(1) == dx.dimension(1),
        "upsample_nearest_to_backward: batch/channel mismatch");
  detail::nearest_adjoint_add(dy, dx, cache);
}

/// Convenience forms that build the tables on each call (they allocate: use a cache in loops).
template <typename T>
void upsample_nearest_to_forward(const Tensor4<T>& x, Tensor4<T>& y, Index Ho, Index Wo) {
  NearestCache cache;
  upsample_nearest_to_forward(x, y, Ho, Wo, cache);
}
template <typename T>
void upsample_nearest_to_backward(const Tensor4<T>& dy, Tensor4<T>& dx) {
  NearestCache cache;
  upsample_nearest_to_backward(dy, dx, cache);
}

namespace detail {
struct LerpTap {
  Index i0, i1;
  double w1;  // weight of i1; i0 gets 1 − w1
};
inline std::vector<LerpTap> lerp_taps(Index in, Index out, bool align_corners) {
  std::vector<LerpTap> taps(static_cast<size_t>(out));
  for (Index d = 0; d < out; ++d) {
    double src;
    if (align_corners)
      src = out > 1 ? d * double(in - 1) / double(out - 1) : 0.0;
    else
      src = std::max(0.0, (d + 0.5) * double(in) / double(out) - 0.5);
    Index i0 = std::min<Index>(static_cast<Index>(std::floor(src)), in - 1);
    taps[d] = {i0, std::min<Index>(i0 + 1, in - 1), src - i0};
  }
  return taps;
}
}  // namespace detail

/// The interpolation taps of one bilinear call site (recomputed only when the sizes change).
struct BilinearCache {
  std::vector<detail::LerpTap> ty, tx;
  Index H = -1, W = -1, Ho = -1, Wo = -1;
  bool align = false;
  void update(Index h, Index w, Index ho, Index wo, bool align_corners) {
    if (h == H && w == W && ho == Ho && wo == Wo && align_corners == align) return;
    ty = detail::lerp_taps(h, ho, align_corners);
    tx = detail::lerp_taps(w, wo, align_corners);
    H = h, W = w, Ho = ho, Wo = wo, align = align_corners;
  }
};

// x [B,C,H,W] → y [B,C,Ho,Wo]
template <typename T>
void upsample_bilinear_forward(const Tensor4<T>& x, Tensor4<T>& y, Index Ho, Index Wo, bool align_corners,
                               BilinearCache& cache) {
  const Index B = x.dimension(0), C = x.dimension(1), H = x.dimension(2), W = x.dimension(3);
  check(Ho > 0 && Wo > 0, "upsample_bilinear: empty output size");
  ensure_shape(y, {B, C, Ho, Wo});
  cache.update(H, W, Ho, Wo, align_corners);
  const auto& ty = cache.ty;
  const auto& tx = cache.tx;
  parallel_items(B * C, y.size(), [&](int64_t bc) {
    const T* p = x.data() + bc * H * W;
    T* q = y.data() + bc * Ho * Wo;
    for (Index i = 0; i < Ho; ++i) {
      const T wy = T(ty[i].w1);
      const T* r0 = p + ty[i].i0 * W;
      const T* r1 = p + ty[i].i1 * W;
      for (Index j = 0; j < Wo; ++j) {
        const T wx = T(tx[j].w1);
        const T top = (T(1) - wx) * r0[tx[j].i0] + wx * r0[tx[j].i1];
        const T bot = (T(1) - wx) * r1[tx[j].i0] + wx * r1[tx[j].i1];
        q[i * Wo + j] = (T(1) - wy) * top + wy * bot;
      }
    }
  });
}

template <typename T>
void upsample_bilinear_backward(const Tensor4<T>& dy, Tensor4<T>& dx, bool align_corners, BilinearCache& cache) {
  const Index H = dx.dimension(2), W = dx.dimension(3), Ho = dy.dimension(2), Wo = dy.dimension(3);
  check(dy.dimension(0) == dx.dimension(0) && dy.dimension(1) == dx.dimension(1),
        "upsample_bilinear_backward: batch/channel mismatch");
  cache.update(H, W, Ho, Wo, align_corners);
  const auto& ty = cache.ty;
  const auto& tx = cache.tx;
  parallel_items(dx.dimension(0) * dx.dimension(1), dy.size(), [&](int64_t bc) {
    const T* g = dy.data() + bc * Ho * Wo;
    T* d = dx.data() + bc * H * W;
    for (Index i = 0; i < Ho; ++i) {
      const T wy = T(ty[i].w1);
      T* r0 = d + ty[i].i0 * W;
      T* r1 = d + ty[i].i1 * W;
      for (Index j = 0; j < Wo; ++j) {
        const T wx = T(tx[j].w1), v = g[i * Wo + j];
        r0[tx[j].i0] += (T(1) - wy) * (T(1) - wx) * v;
        r0[tx[j].i1] += (T(1) - wy) * wx * v;
        r1[tx[j].i0] += wy * (T(1) - wx) * v;
        r1[tx[j].i1] += wy * wx * v;
      }
    }
  });
}

/// Convenience forms that compute the taps on each call (they allocate: use a cache in loops).
template <typename T>
void upsample_bilinear_forward(const Tensor4<T>& x, Tensor4<T>& y, Index Ho, Index Wo, bool align_corners = false) {
  BilinearCache cache;
  upsample_bilinear_forward(x, y, Ho, Wo, align_corners, cache);
}
template <typename T>
void upsample_bilinear_backward(const Tensor4<T>& dy, Tensor4<T>& dx, bool align_corners = false) {
  BilinearCache cache;
  upsample_bilinear_backward(dy, dx, align_corners, cache);
}

// a [B,Ca,H,W], b [B,Cb,H,W] → y [B,Ca+Cb,H,W]
template <typename T>
void concat_channels_forward(const Tensor4<T>& a, const Tensor4<T>& b, Tensor4<T>& y) {
  const Index B = a.dimension(0), Ca = a.dimension(1), Cb = b.dimension(1);
  const Index HW = a.dimension(2) * a.dimension(3);
  if (b.dimension(0) != B || b.dimension(2) != a.dimension(2) || b.dimension(3) != a.dimension(3))
    fail("concat_channels: shapes ", shape_string(shape_of(a)), " and ", shape_string(shape_of(b)),
         " differ outside the channel axis");
  ensure_shape(y, {B, Ca + Cb, a.dimension(2), a.dimension(3)});
  for (Index n = 0; n < B; ++n) {
    std::copy(a.data() + n * Ca * HW, a.data() + (n + 1) * Ca * HW, y.data() + n * (Ca + Cb) * HW);
    std::copy(b.data() + n * Cb * HW, b.data() + (n + 1) * Cb * HW, y.data() + (n * (Ca + Cb) + Ca) * HW);
  }
}

/// Accumulates the two channel blocks of dy into da and (if given) db; with `da_add` false, da
/// is overwritten instead (resized to [B, Ca, H, W] if it differs).
template <typename T>
void concat_channels_backward(const Tensor4<T>& dy, typename same_type<Tensor4<T>*>::type da,
                              typename same_type<Tensor4<T>*>::type db, Index Ca, bool da_add = true) {
  const Index B = dy.dimension(0), C = dy.dimension(1), HW = dy.dimension(2) * dy.dimension(3);
  const Index Cb = C - Ca;
  if (da && !da_add) ensure_shape(*da, {B, Ca, dy.dimension(2), dy.dimension(3)});
  for (Index n = 0; n < B; ++n) {
    if (da) {
      const T* g = dy.data() + n * C * HW;
      T* d = da->data() + n * Ca * HW;
      if (da_add)
        for (Index i = 0; i < Ca * HW; ++i) d[i] += g[i];
      else
        std::copy_n(g, Ca * HW, d);
    }
    if (db) {
      const T* g = dy.data() + (n * C + Ca) * HW;
      T* d = db->data() + n * Cb * HW;
      for (Index i = 0; i < Cb * HW; ++i) d[i] += g[i];
    }
  }
}

/// nearest(x) [B,C,Ho,Wo] concatenated with skip [B,Cs,Ho,Wo] into y [B,C+Cs,Ho,Wo]: the same
/// values as upsample_nearest_to_forward then concat_channels_forward, without the upsampled
/// tensor between them (Ho, Wo: the skip's).
template <typename T>
void upsample_nearest_concat_forward(const Tensor4<T>& x, const Tensor4<T>& skip, Tensor4<T>& y, NearestCache& cache) {
  const Index B = x.dimension(0), C = x.dimension(1), Cs = skip.dimension(1);
  const Index Ho = skip.dimension(2), Wo = skip.dimension(3), HW = Ho * Wo;
  if (skip.dimension(0) != B) fail("upsample_nearest_concat: batch ", B, " and skip ", shape_string(shape_of(skip)));
  ensure_shape(y, {B, C + Cs, Ho, Wo});
  detail::nearest_into(x, y, cache);
  for (Index n = 0; n < B; ++n)
    std::copy(skip.data() + n * Cs * HW, skip.data() + (n + 1) * Cs * HW, y.data() + (n * (C + Cs) + C) * HW);
}

/// The adjoint of upsample_nearest_concat_forward: dy [B,C+Cs,Ho,Wo]; accumulates channels
/// 0 … C−1 into dx [B,C,H,W] (through nearest) and the rest into d_skip [B,Cs,Ho,Wo] if given.
template <typename T>
void upsample_nearest_concat_backward(const Tensor4<T>& dy, Tensor4<T>& dx,
                                      typename same_type<Tensor4<T>*>::type d_skip, NearestCache& cache) {
  const Index C = dx.dimension(1);
  const bool ok = dy.dimension(0) == dx.dimension(0) && dy.dimension(1) >= C &&
                  (!d_skip || (d_skip->dimension(0) == dy.dimension(0) && d_skip->dimension(1) == dy.dimension(1) - C &&
                               d_skip->dimension(2) == dy.dimension(2) && d_skip->dimension(3) == dy.dimension(3)));
  if (!ok)
    fail("upsample_nearest_concat_backward: shapes ", shape_string(shape_of(dy)), ", ", shape_string(shape_of(dx)),
         d_skip ? ", " + shape_string(shape_of(*d_skip)) : std::string());
  detail::nearest_adjoint_add(dy, dx, cache);
  if (d_skip) concat_channels_backward(dy, nullptr, d_skip, C);
}

}  // namespace nn
}  // namespace coprou
