// The fused pairwise term (issue 16): the function of loss/pairwise.hpp's op-by-op term — warp,
// sampling, SSIM, residual, σ_eff, Laplace NLL, geometry, masks, masked means — in row passes
// over one image of the batch at a time, every switch of LossConfig honoured.
//
// forward, per image b, rows in order: warp row y and sample I_S, D_S (and Σ_S) there; then, as
// soon as its three SSIM rows exist, row y − 1 from the 3×3 window sums to the masked sums of the
// photometric and geometry maps (in double, in pixel order). Kept for backward and for
// inspection: the warp's ix, iy, valid and computed_depth, the sampled maps and the mask.
// backward, per image b: row y recomputes what forward computed there and takes every pixel's
// gradient back to the SSIM window moments (then their row adjoint) and to the sampled values;
// row y − 2 then takes the column adjoint, the bilinear backward (scattered into the reference
// depth and Σ, and to the sampling position) and the warp backward (target depth; per-row pose
// partials in four interleaved double sums of a fixed order, then rows in order).
// forward_backward, per image b: both in one pass, each row's backward right after its forward
// (the row's state not recomputed), with the masked means' 1/count applied by the caller.
// Every row pass is a loop over the pixels of the row with structure-of-arrays operands and no
// branches (selects, gathers at clamped indices), so that the compiler vectorises it (logarithms
// and square roots through Eigen's packet functions); only the double sums and the scatters run
// scalar. Everything runs serially inside the calling term, so the results do not depend on the
// thread count. The test oracle is the op-by-op term (tests/test_loss_fused.cpp: fused ==
// op-by-op to 1e-10 in double under every preset and switch).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <type_traits>
#include <vector>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "coprou/core/lanes.hpp"
#include "coprou/geometry/warp.hpp"
#include "coprou/loss/config.hpp"
#include "coprou/loss/geometry.hpp"
#include "coprou/loss/masks.hpp"
#include "coprou/loss/pair_io.hpp"
#include "coprou/loss/ssim.hpp"

// The four taps of pixel q's bilinear cell in `plane` (x0 = −2 marks an invalid pixel; taps
// outside the image read 0), gathered at clamped indices so that the loads are unconditional.
// A macro of locals, not a helper returning a struct: GCC vectorises the masks only so.
#define COPROU_FUSED_TAPS(plane, X0, Y0, q)                                             \
  const int32_t x0 = X0[q], y0 = Y0[q];                                                 \
  const bool ok = x0 != -2;                                                             \
  const bool inx0 = x0 >= 0, inx1 = x0 + 1 < Wi, iny0 = y0 >= 0, iny1 = y0 + 1 < Hi;     \
  const int32_t cx0 = inx0 ? x0 : 0, cx1 = inx1 ? x0 + 1 : Wi - 1;                      \
  const int32_t cy0 = (iny0 ? y0 : 0) * Wi, cy1 = (iny1 ? y0 + 1 : Hi - 1) * Wi;        \
  const T v00 = (ok && iny0 && inx0) ? plane[cy0 + cx0] : T(0);                         \
  const T v01 = (ok && iny0 && inx1) ? plane[cy0 + cx1] : T(0);                         \
  const T v10 = (ok && iny1 && inx0) ? plane[cy1 + cx0] : T(0);                         \
  const T v11 = (ok && iny1 && inx1) ? plane[cy1 + cx1] : T(0)

// The warp of pixel q of the row (camera `c`, ry0..2 = the row's part of K⁻¹p): the ray K⁻¹p,
// X = D·ray, X' = RX + t (p0..2) and (a, b, c) = KX' (a, bb, cc). A macro of locals, shared by
// the forward and the backward row loops, so that both compute the same bits and vectorise.
#define COPROU_FUSED_PROJECT(D, q)                                                       \
  const T xf = static_cast<T>(static_cast<int32_t>(q));                                  \
  const T ray0 = c.Ki[0] * xf + ry0, ray1 = c.Ki[3] * xf + ry1, ray2 = c.Ki[6] * xf + ry2; \
  const T X0f = D[q] * ray0, X1f = D[q] * ray1, X2f = D[q] * ray2;                       \
  const T p0 = c.R[0] * X0f + c.R[1] * X1f + c.R[2] * X2f + c.t[0];                      \
  const T p1 = c.R[3] * X0f + c.R[4] * X1f + c.R[5] * X2f + c.t[1];                      \
  const T p2 = c.R[6] * X0f + c.R[7] * X1f + c.R[8] * X2f + c.t[2];                      \
  const T a = c.K[0] * p0 + c.K[1] * p1 + c.K[2] * p2;                                   \
  const T bb = c.K[3] * p0 + c.K[4] * p1 + c.K[5] * p2;                                  \
  const T cc = c.K[6] * p0 + c.K[7] * p1 + c.K[8] * p2

namespace coprou {
namespace detail {

// COPROU_FUSED_BLOCKS: 1 where the AVX-512 block path below is compiled (tests/test_loss_fused.cpp).
#if defined(__AVX512F__)
#define COPROU_FUSED_BLOCKS 1
/// Blocks of 16 pixels (float, AVX-512) whose bilinear cells all lie inside the image, within
/// two adjacent rows and a window of 32 columns: their taps are permuted out of two 16-float
/// loads per row instead of gathered (an AVX-512 gather of 16 floats costs ~30 cycles on the
/// benchmark machine; issue 16). plan[3k..3k+2] of block k = its first column, its first row
/// and 1 or 2 rows; 0 rows: a block for the gathers (an invalid pixel, a tap outside, a wide
/// cell span). Which way a block goes changes only the last bit of its samples (FMA contraction).
inline void plan_blocks(const int32_t* X0, const int32_t* Y0, Index W, Index H, int32_t* plan) {
  for (Index k = 0; (k + 1) * 16 <= W; ++k) {
    const __m512i x0 = _mm512_loadu_si512(X0 + k * 16), y0 = _mm512_loadu_si512(Y0 + k * 16);
    const int32_t xmin = _mm512_reduce_min_epi32(x0), xmax = _mm512_reduce_max_epi32(x0);
    const int32_t ymin = _mm512_reduce_min_epi32(y0), ymax = _mm512_reduce_max_epi32(y0);
    // an invalid pixel (x0 = −2) or a tap left of / above the image makes a minimum negative
    const bool fast = xmin >= 0 && ymin >= 0 && xmax + 1 < W && ymax + 1 < H && xmax - xmin <= 30 && ymax - ymin <= 1;
    plan[3 * k] = xmin;
    plan[3 * k + 1] = ymin;
    plan[3 * k + 2] = fast ? 1 + (ymax - ymin) : 0;
  }
}

/// The four taps of the 16 pixels of a planned block (plan[2] ≠ 0) of row-major `plane`.
struct Taps16 {
  __m512 v00, v01, v10, v11;
};
inline Taps16 block_taps(const float* plane, Index W, const int32_t* X0, const int32_t* Y0, const int32_t* plan) {
  const int32_t xmin = plan[0], ymin = plan[1];
  const __m512i i0 = _mm512_sub_epi32(_mm512_loadu_si512(X0), _mm512_set1_epi32(xmin));
  const __m512i i1 = _mm512_add_epi32(i0, _mm512_set1_epi32(1));
  // 32 columns from xmin, masked at the row's end (the permutes pick columns ≤ xmax + 1 < W)
  const Index rem = W - xmin;
  const __mmask16 ma = rem >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << rem) - 1);
  const __mmask16 mb = rem >= 32 ? __mmask16(0xFFFF) : rem <= 16 ? __mmask16(0) : __mmask16((1u << (rem - 16)) - 1);
  const float* r0 = plane + static_cast<Index>(ymin) * W + xmin;
  auto pick = [&](const float* r, __m512& t0, __m512& t1) {
    const __m512 a = _mm512_maskz_loadu_ps(ma, r), b = _mm512_maskz_loadu_ps(mb, r + 16);
    t0 = _mm512_permutex2var_ps(a, i0, b);
    t1 = _mm512_permutex2var_ps(a, i1, b);
  };
  // the next target row's cells lie a row further down: fetch that row of the plane now
  _mm_prefetch(reinterpret_cast<const char*>(r0 + 2 * W), _MM_HINT_T0);
  _mm_prefetch(reinterpret_cast<const char*>(r0 + 2 * W + 16), _MM_HINT_T0);
  Taps16 t;
  pick(r0, t.v00, t.v01);
  pick(r0 + W, t.v10, t.v11);
  if (plan[2] == 1) return t;
  // two rows: lanes with y0 = ymin + 1 take rows ymin + 1 and ymin + 2
  __m512 t20, t21;
  pick(r0 + 2 * W, t20, t21);
  const __mmask16 up = _mm512_cmpgt_epi32_mask(_mm512_loadu_si512(Y0), _mm512_set1_epi32(ymin));
  t.v00 = _mm512_mask_blend_ps(up, t.v00, t.v10);
  t.v01 = _mm512_mask_blend_ps(up, t.v01, t.v11);
  t.v10 = _mm512_mask_blend_ps(up, t.v10, t20);
  t.v11 = _mm512_mask_blend_ps(up, t.v11, t21);
  return t;
}
#else
#define COPROU_FUSED_BLOCKS 0
#endif

/// A hint to bring the n values from p into the cache (a cache line at a time).
template <typename T>
inline void prefetch_row(const T* p, Index n) {
  constexpr Index kLine = 64 / static_cast<Index>(sizeof(T));
  for (Index q = 0; q < n; q += kLine) __builtin_prefetch(p + q);
}

}  // namespace detail

/// The maps the fused term writes (owned by the PairwiseTerm, so `term.warp` and `term.mask`
/// read the same in both paths).
template <typename T>
struct FusedMaps {
  WarpCache<T>* warp = nullptr;  ///< ix, iy, valid, computed_depth and the per-batch pose/K
  Tensor4<T>* warped_img = nullptr;
  Tensor4<T>* warped_depth = nullptr;
  Tensor4<T>* warped_sigma_raw = nullptr;  ///< combined only; before the clamp
  Tensor4<T>* mask = nullptr;
};

template <typename T>
class FusedPairwise {
 public:
  PairwiseStats forward(const LossConfig& cfg, const PairwiseInputs<T>& in, const FusedMaps<T>& m) {
    return pass(cfg, in, m, nullptr);
  }

  /// forward, and the gradients of d_photo·photometric + d_geo·geometry in the same pass over
  /// the rows: each row's state (SSIM windows, residuals, mask, σ_eff) is computed once, for its
  /// sums and for its gradients. The masked means' 1/count is known only after the last row, so
  /// the gradients are formed with d_photo/C and d_geo in place of d_photo/(C·count) and
  /// d_geo/count, and `scale` is set to what they must be multiplied by to be backward's:
  /// 1/count, or 0 where neither mean that has a weight is taken (g then holds no gradient and
  /// is to be left out, not multiplied: it may hold a NaN). The reference maps and the
  /// pose of `g` must be zero on entry; its target maps (tgt_depth, tgt_sigma) are overwritten
  /// (every row is written once), so they need not be. Where one mean is taken and the other
  /// not (the `count` rule), g is zeroed and backward runs: scale 1.
  PairwiseStats forward_backward(const LossConfig& cfg, const PairwiseInputs<T>& in, const FusedMaps<T>& m,
                                 double d_photo, double d_geo, const PairwiseGrads<T>& g, double& scale) {
    scale = 0;
    if (d_photo == 0.0 && d_geo == 0.0) {
      for (Tensor4<T>* t : {g.tgt_depth, g.tgt_sigma})
        if (t) t->setZero();
      return forward(cfg, in, m);
    }
    sp_ = static_cast<T>(d_photo / 3.0);  // C = 3 (checked in pass)
    sg_ = static_cast<T>(d_geo);
    overwrite_tgt_ = true;
    const PairwiseStats s = pass(cfg, in, m, &g);
    overwrite_tgt_ = false;
    const bool want_p = d_photo != 0.0 && s.photo_mean.taken, want_g = d_geo != 0.0 && s.geo_mean.taken;
    const bool miss_p = d_photo != 0.0 && !s.photo_mean.taken, miss_g = d_geo != 0.0 && !s.geo_mean.taken;
    if (!want_p && !want_g) return s;  // nothing taken: the gradients are 0
    if (!miss_p && !miss_g) {
      scale = 1.0 / s.photo_mean.mask_count;  // taken: count > 0
      return s;
    }
    for (Tensor4<T>* t : {g.tgt_depth, g.ref_depth, g.tgt_sigma, g.ref_sigma})
      if (t) t->setZero();
    if (g.pose) g.pose->setZero();
    backward(cfg, in, m, s, d_photo, d_geo, g);
    scale = 1.0;
    return s;
  }

  /// Accumulates the gradients of d_photo·photometric + d_geo·geometry into `g`.
  void backward(const LossConfig& cfg, const PairwiseInputs<T>& in, const FusedMaps<T>& m, const PairwiseStats& s,
                double d_photo, double d_geo, const PairwiseGrads<T>& g) {
    const Index B = m.warp->B, H = m.warp->H, W = m.warp->W;
    // masked_mean_backward: d map = d_mean / count · M (nothing when the rule failed)
    const T sp = s.photo_mean.taken && d_photo != 0.0 ? static_cast<T>(d_photo / s.photo_mean.expanded_count) : T(0);
    const T sg = s.geo_mean.taken && d_geo != 0.0 ? static_cast<T>(d_geo / s.geo_mean.expanded_count) : T(0);
    if (sp == T(0) && sg == T(0)) return;
    cfg_ = &cfg;
    combined_ = cfg.uncertainty == UncertaintyMode::combined;
    overwrite_tgt_ = false;
    sp_ = sp;
    sg_ = sg;
    start_backward(B, H, W, g);
    for (Index b = 0; b < B; ++b) {
      set_camera(m, b);
      for (Index y = 0; y <= H + 1; ++y) {
        if (y < H) backward_row(in, m, b, y, g, row_state(in, m, b, y));
        if (y >= 2) sample_backward_row(in, m, b, y - 2, g);
      }
    }
    if (g.pose) detail::add_row_partials(row_partials_, B, H, *g.pose);
  }

 private:
  static constexpr int kGradPlanes = 9 + 6;  // t: [c][moment] planes, then dI (3), dD̃, dΣ̃, dZ
  static constexpr int kRing = 4;           // rows of each gradient plane kept (row r at r mod 4)
  // row scratch, W each: window column sums (5), window sums [c][5] (15), SSIM [c] (3), moments'
  // gradients [c][3] (9), x0, y0 (int32 in T's slots), wx, wy (4), per-pixel temporaries (16), the
  // blocks' plan (1, int32)
  static constexpr int kRows = 5 + 15 + 3 + 9 + 4 + 16 + 1;

  /// One image's camera and pose as plain scalars (row-major).
  struct Camera {
    T K[9], Ki[9], R[9], t[3], dR[3][9];
  };

  /// The forward's row passes; with g, each row's backward right after its forward (sp_, sg_
  /// set by the caller) and the bilinear and warp backward two rows later, as in backward.
  PairwiseStats pass(const LossConfig& cfg, const PairwiseInputs<T>& in, const FusedMaps<T>& m,
                     const PairwiseGrads<T>* g) {
    const Tensor4<T>& I_T = *in.tgt_img;
    const Index B = I_T.dimension(0), C = I_T.dimension(1), H = I_T.dimension(2), W = I_T.dimension(3);
    check(C == 3, "fused loss: images must have 3 channels, got ", C);
    check_shape<T, 4>(*in.ref_img, {B, C, H, W}, "ref_img");
    check_shape<T, 4>(*in.tgt_depth, {B, 1, H, W}, "depth");
    check_shape<T, 4>(*in.ref_depth, {B, 1, H, W}, "ref_depth");
    check_shape<T, 2>(*in.pose, {B, 6}, "pose");
    check_shape<T, 3>(*in.intrinsics, {B, 3, 3}, "intrinsics");
    check(H >= 2 && W >= 2, "warp: images must be at least 2x2, got ", H, "x", W);
    setup(cfg, in, m, B, H, W);
    if (g) {
      start_backward(B, H, W, *g);
    } else {
      rows_ = thread_buffer<T, ThreadBufferSlot::fused_loss>(kRows * W);
    }
    double photo_sum = 0, geo_sum = 0, mask_count = 0, valid_count = 0;
    for (Index b = 0; b < B; ++b) {
      set_camera(m, b);
      for (Index y = 0; y <= H + (g ? 2 : 0); ++y) {
        if (y < H) warp_row(in, m, b, y);
        if (y >= 1 && y <= H) {
          const RowState st = forward_row(in, m, b, y - 1, photo_sum, geo_sum, mask_count, valid_count);
          if (g) backward_row(in, m, b, y - 1, *g, st);
        }
        if (g && y >= 3) sample_backward_row(in, m, b, y - 3, *g);
      }
    }
    if (g && g->pose) detail::add_row_partials(row_partials_, B, H, *g->pose);
    PairwiseStats s;
    s.photo_mean = masked_mean_of(photo_sum, mask_count, C, B * H * W, cfg.masked_mean);
    s.geo_mean = masked_mean_of(geo_sum, mask_count, 1, B * H * W, cfg.masked_mean);
    s.photometric = s.photo_mean.value;
    s.geometry = s.geo_mean.value;
    s.valid_inbounds = valid_count;
    return s;
  }

  /// The backward's per-thread scratch: the row adjoints of 3 moments × 3 channels, the
  /// gradients of the sampled values (3 image channels, depth, Σ) and of the computed depth,
  /// kRing rows of each (a ring: rows r − 1 … r + 2 are live while row r is taken back); then the
  /// rows. And the pose partials, zeroed.
  void start_backward(Index B, Index H, Index W, const PairwiseGrads<T>& g) {
    if (g.pose) row_partials_.assign(static_cast<size_t>(B * H * 6), 0.0);
    grad_ = thread_buffer<T, ThreadBufferSlot::fused_loss>(kGradPlanes * kRing * W + kRows * W);
    rows_ = grad_ + kGradPlanes * kRing * W;
  }

  void setup(const LossConfig& cfg, const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index B, Index H, Index W) {
    cfg_ = &cfg;
    combined_ = cfg.uncertainty == UncertaintyMode::combined;
    WarpCache<T>& w = *m.warp;
    detail::warp_setup(*in.pose, *in.intrinsics, cfg.warp, B, H, W, w);
    const std::array<Index, 3> d3{B, H, W};
    for (Tensor3<T>* t : {&w.ix, &w.iy, &w.valid, &w.computed_depth}) ensure_shape(*t, d3);
    ensure_shape(*m.warped_img, std::array<Index, 4>{B, 3, H, W});
    ensure_shape(*m.warped_depth, std::array<Index, 4>{B, 1, H, W});
    if (combined_) {
      check(in.ref_sigma != nullptr, "fused loss: combined mode needs the reference sigma");
      check_shape<T, 4>(*in.ref_sigma, {B, 1, H, W}, "ref_sigma");
      ensure_shape(*m.warped_sigma_raw, std::array<Index, 4>{B, 1, H, W});
    }
    if (cfg.uses_sigma()) {
      check(in.tgt_sigma != nullptr, "fused loss: the preset needs the target sigma");
      check_shape<T, 4>(*in.tgt_sigma, {B, 1, H, W}, "tgt_sigma");
    }
    ensure_shape(*m.mask, std::array<Index, 4>{B, 1, H, W});
  }

  void set_camera(const FusedMaps<T>& m, Index b) {
    const WarpCache<T>& w = *m.warp;
    for (int i = 0; i < 9; ++i) {
      cam_.K[i] = w.K[b](i / 3, i % 3);
      cam_.Ki[i] = w.K_inv[b](i / 3, i % 3);
      cam_.R[i] = w.pose[b].R(i / 3, i % 3);
      for (int k = 0; k < 3; ++k) cam_.dR[k][i] = w.pose[b].dR[k](i / 3, i % 3);
    }
    for (int i = 0; i < 3; ++i) cam_.t[i] = w.pose[b].t(i);
  }

  int32_t* ints(int k) { return reinterpret_cast<int32_t*>(rows_ + k * cur_W_); }
  T* row(int k) { return rows_ + k * cur_W_; }
  /// Row r of gradient plane k (in the ring).
  T* grad_row(int k, Index r) { return grad_ + (k * kRing + r % kRing) * cur_W_; }

  /// The warp of row y: X = D·K⁻¹p, X' = RX + t, (a, b, c) = KX', Z = max(c, min_depth) and the
  /// sampling position (SPEC §3.1–3.2, as warp_forward). Writes the cache's rows.
  void warp_math(Index y, const T* D, Index W, T* ix, T* iy, T* valid, T* Z) const {
    if (cfg_->warp.sampling == Sampling::official)
      warp_math<true>(y, D, W, ix, iy, valid, Z);
    else
      warp_math<false>(y, D, W, ix, iy, valid, Z);
  }
  template <bool official>
  void warp_math(Index y, const T* D, Index W, T* ix, T* iy, T* valid, T* Z) const {
    const Camera c = cam_;  // a local copy: the stores below cannot alias it
    const T min_depth = static_cast<T>(cfg_->warp.min_depth);
    const T Wm1 = T(W - 1), Hm1 = T(cur_H_ - 1), Wf = T(W), Hf = T(cur_H_);
    const T yf = T(y);
    const T ry0 = c.Ki[1] * yf + c.Ki[2], ry1 = c.Ki[4] * yf + c.Ki[5], ry2 = c.Ki[7] * yf + c.Ki[8];
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      COPROU_FUSED_PROJECT(D, q);
      const T z = cc >= min_depth ? cc : min_depth;  // NaN clamps too
      const T u = a / z, v = bb / z;
      T px, py;
      bool ok;
      if constexpr (official) {
        T un = T(2) * u / Wm1 - T(1), vn = T(2) * v / Hm1 - T(1);
        const bool okx = std::abs(un) <= T(1), oky = std::abs(vn) <= T(1);  // NaN is replaced as well
        un = okx ? un : T(2);
        vn = oky ? vn : T(2);
        ok = okx && oky;
        px = ((un + T(1)) * Wf - T(1)) / T(2);
        py = ((vn + T(1)) * Hf - T(1)) / T(2);
      } else {
        ok = u >= T(0) && u <= Wm1 && v >= T(0) && v <= Hm1;
        px = u;
        py = v;
      }
      ix[q] = px;
      iy[q] = py;
      valid[q] = ok ? T(1) : T(0);
      Z[q] = z;
    }
  }

  /// The bilinear cell of each pixel of a row from its sampling position: x0, y0 and the weights
  /// wx, wy of x0 + 1, y0 + 1; x0 = y0 = −2 and zero weights where the pixel is invalid.
  static void cell_row(const T* ix, const T* iy, const T* valid, Index W, Index H, int32_t* X0, int32_t* Y0, T* WX,
                       T* WY) {
    const T Wf = T(W), Hf = T(H);
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const T px = ix[q], py = iy[q];
      const bool ok = valid[q] != T(0);
      // floor as GCC vectorises it (std::floor does not under -ftrapping-math): truncate, step
      // down where that rounded up; the clamp (a no-op for valid pixels) keeps the int32 exact
      // and sends NaN (exact sampling of a NaN depth) to −1: no out-of-range conversion
      T sx = px >= T(-1) ? px : T(-1), sy = py >= T(-1) ? py : T(-1);
      sx = sx <= Wf ? sx : Wf;
      sy = sy <= Hf ? sy : Hf;
      T fx = T(static_cast<int32_t>(sx)), fy = T(static_cast<int32_t>(sy));
      fx = fx > sx ? fx - T(1) : fx;
      fy = fy > sy ? fy - T(1) : fy;
      const int32_t cx = static_cast<int32_t>(fx), cy = static_cast<int32_t>(fy);
      X0[q] = ok ? cx : int32_t(-2);
      Y0[q] = ok ? cy : int32_t(-2);
      WX[q] = ok ? sx - fx : T(0);
      WY[q] = ok ? sy - fy : T(0);
    }
  }

  /// After cell_row: the plan of the row's blocks of 16 (detail::plan_blocks) where they apply
  /// (float, AVX-512), else nullptr.
  const int32_t* plan_row(const int32_t* X0, const int32_t* Y0, Index W, Index H) {
#if COPROU_FUSED_BLOCKS
    if constexpr (std::is_same<T, float>::value) {
      int32_t* plan = ints(52);
      detail::plan_blocks(X0, Y0, W, H, plan);
      return plan;
    }
#endif
    (void)X0, (void)Y0, (void)W, (void)H;
    return nullptr;
  }

  /// out[q] = the bilinear sample of `plane` in the cell (X0, Y0, WX, WY) for q in [q0, q1) (taps
  /// outside read 0), 0 where X0 = −2 (invalid); gathers at clamped indices.
  COPROU_INLINE static void sample_range(const T* plane, Index H, Index W, const int32_t* X0, const int32_t* Y0,
                                         const T* WX, const T* WY, T* out, Index q0, Index q1) {
    const int32_t Wi = static_cast<int32_t>(W), Hi = static_cast<int32_t>(H);
    COPROU_SIMD
    for (Index q = q0; q < q1; ++q) {
      COPROU_FUSED_TAPS(plane, X0, Y0, q);
      const T wx = WX[q], wy = WY[q];
      const T s = (T(1) - wy) * ((T(1) - wx) * v00 + wx * v01) + wy * ((T(1) - wx) * v10 + wx * v11);
      out[q] = ok ? s : T(0);
    }
  }

  /// out[k] = the bilinear samples of planes[k] over the row, for the n planes that share the
  /// row's cells: a planned block's taps permuted out of loads, the other blocks and the tail
  /// gathered (sample_range); one pass over the blocks, the cell weights loaded once.
  template <int n>
  COPROU_INLINE static void sample_rows(const T* const* planes, T* const* out, Index H, Index W, const int32_t* X0,
                                        const int32_t* Y0, const T* WX, const T* WY, const int32_t* plan) {
    Index q0 = 0;
#if COPROU_FUSED_BLOCKS
    if constexpr (std::is_same<T, float>::value)
      if (plan) {
        const __m512 one = _mm512_set1_ps(1.0f);
        for (; q0 + 16 <= W; q0 += 16, plan += 3) {
          if (plan[2] == 0) {
            for (int k = 0; k < n; ++k) sample_range(planes[k], H, W, X0, Y0, WX, WY, out[k], q0, q0 + 16);
            continue;
          }
          const __m512 wx = _mm512_loadu_ps(WX + q0), wy = _mm512_loadu_ps(WY + q0);
          const __m512 ux = _mm512_sub_ps(one, wx), uy = _mm512_sub_ps(one, wy);
          for (int k = 0; k < n; ++k) {
            const detail::Taps16 t = detail::block_taps(planes[k], W, X0 + q0, Y0 + q0, plan);
            const __m512 top = _mm512_fmadd_ps(ux, t.v00, _mm512_mul_ps(wx, t.v01));
            const __m512 bot = _mm512_fmadd_ps(ux, t.v10, _mm512_mul_ps(wx, t.v11));
            _mm512_storeu_ps(out[k] + q0, _mm512_fmadd_ps(uy, top, _mm512_mul_ps(wy, bot)));
          }
        }
      }
#endif
    (void)plan;
    for (int k = 0; k < n; ++k) sample_range(planes[k], H, W, X0, Y0, WX, WY, out[k], q0, W);
  }

  /// gix, giy = the position gradient of the row's bilinear samples of n planes (go[k]: the
  /// gradient of plane k's sample): the first n_direct planes summed in order, then each further
  /// plane's part formed on its own (in gx2, gy2 on gathered blocks) and added, the op-by-op
  /// term's grouping. One pass over the blocks, as sample_rows.
  template <int n, int n_direct>
  COPROU_INLINE static void position_grad_rows(const T* const* planes, const T* const* go, Index H, Index W,
                                               const int32_t* X0, const int32_t* Y0, const T* WX, const T* WY,
                                               T* gix, T* giy, T* gx2, T* gy2, const int32_t* plan) {
    auto range = [&](Index a, Index b) {
      std::fill(gix + a, gix + b, T(0));
      std::fill(giy + a, giy + b, T(0));
      for (int k = 0; k < n_direct; ++k) sample_grad_range(planes[k], H, W, X0, Y0, WX, WY, go[k], gix, giy, a, b);
      for (int k = n_direct; k < n; ++k) {
        std::fill(gx2 + a, gx2 + b, T(0));
        std::fill(gy2 + a, gy2 + b, T(0));
        sample_grad_range(planes[k], H, W, X0, Y0, WX, WY, go[k], gx2, gy2, a, b);
        COPROU_SIMD
        for (Index q = a; q < b; ++q) {
          gix[q] += gx2[q];
          giy[q] += gy2[q];
        }
      }
    };
    Index q0 = 0;
#if COPROU_FUSED_BLOCKS
    if constexpr (std::is_same<T, float>::value)
      if (plan) {
        const __m512 one = _mm512_set1_ps(1.0f), zero = _mm512_setzero_ps();
        for (; q0 + 16 <= W; q0 += 16, plan += 3) {
          if (plan[2] == 0) {
            range(q0, q0 + 16);
            continue;
          }
          const __m512 wx = _mm512_loadu_ps(WX + q0), wy = _mm512_loadu_ps(WY + q0);
          const __m512 ux = _mm512_sub_ps(one, wx), uy = _mm512_sub_ps(one, wy);
          __m512 ax = zero, ay = zero;
          for (int k = 0; k < n; ++k) {
            const detail::Taps16 t = detail::block_taps(planes[k], W, X0 + q0, Y0 + q0, plan);
            const __m512 g = _mm512_loadu_ps(go[k] + q0);
            const __m512 dx =
                _mm512_fmadd_ps(uy, _mm512_sub_ps(t.v01, t.v00), _mm512_mul_ps(wy, _mm512_sub_ps(t.v11, t.v10)));
            const __m512 dy =
                _mm512_fmadd_ps(ux, _mm512_sub_ps(t.v10, t.v00), _mm512_mul_ps(wx, _mm512_sub_ps(t.v11, t.v01)));
            if (k < n_direct) {
              ax = _mm512_fmadd_ps(g, dx, ax);
              ay = _mm512_fmadd_ps(g, dy, ay);
            } else {  // a zeroed row of its own, then added
              ax = _mm512_add_ps(ax, _mm512_fmadd_ps(g, dx, zero));
              ay = _mm512_add_ps(ay, _mm512_fmadd_ps(g, dy, zero));
            }
          }
          _mm512_storeu_ps(gix + q0, ax);
          _mm512_storeu_ps(giy + q0, ay);
        }
      }
#endif
    (void)plan;
    range(q0, W);
  }

  /// gx, gy += go · ∂(bilinear sample)/∂(x, y) within the cell, for q in [q0, q1).
  COPROU_INLINE static void sample_grad_range(const T* plane, Index H, Index W, const int32_t* X0, const int32_t* Y0,
                                              const T* WX, const T* WY, const T* go, T* gx, T* gy, Index q0,
                                              Index q1) {
    const int32_t Wi = static_cast<int32_t>(W), Hi = static_cast<int32_t>(H);
    COPROU_SIMD
    for (Index q = q0; q < q1; ++q) {
      COPROU_FUSED_TAPS(plane, X0, Y0, q);
      const T wx = WX[q], wy = WY[q], g = ok ? go[q] : T(0);
      gx[q] += g * ((T(1) - wy) * (v01 - v00) + wy * (v11 - v10));
      gy[q] += g * ((T(1) - wx) * (v10 - v00) + wx * (v11 - v01));
    }
  }

  /// g[k] += the bilinear scatter of go[k][q] at each valid pixel's cell (the transpose of
  /// sample_range), for the n planes that share the row's cells (the reference depth and Σ), in
  /// one pass over the pixels. A cell inside the image is held in registers while the next pixel
  /// stays in it or steps one column right in the same rows, its left column then written:
  /// neighbours' shared taps are not read back from memory right after the store (a chain of
  /// store-to-load waits). The sums into a tap therefore group the pixels of a run; the set of
  /// terms is the same, and each plane's sums are those a pass of its own would make.
  template <int n>
  static void scatter_rows(T* const* g, const T* const* go, Index H, Index W, const int32_t* X0, const int32_t* Y0,
                           const T* WX, const T* WY) {
    T p00[n] = {}, p01[n] = {}, p10[n] = {}, p11[n] = {};  // the held cell's taps per plane
    Index at = -1;  // the held cell's offset cy·W + cx, −1 when none is held
    int32_t cx = 0, cy = 0;
    auto flush = [&]() {
      if (at < 0) return;
      for (int k = 0; k < n; ++k) {
        T* t = g[k] + at;
        t[0] += p00[k];
        t[1] += p01[k];
        t[W] += p10[k];
        t[W + 1] += p11[k];
      }
      at = -1;
    };
    for (Index q = 0; q < W; ++q) {
      const int32_t x0 = X0[q], y0 = Y0[q];
      if (x0 == -2) continue;
      const T wx = WX[q], wy = WY[q];
      if (!(x0 >= 0 && y0 >= 0 && x0 + 1 < W && y0 + 1 < H)) {  // a tap outside: checked taps
        for (int k = 0; k < n; ++k) detail::bilinear_scatter(g[k], H, W, x0, y0, wx, wy, go[k][q]);
        continue;
      }
      const T w00 = (T(1) - wy) * (T(1) - wx), w01 = (T(1) - wy) * wx;
      const T w10 = wy * (T(1) - wx), w11 = wy * wx;
      if (at >= 0 && y0 == cy && x0 == cx) {
        for (int k = 0; k < n; ++k) {
          const T v = go[k][q];
          p00[k] += w00 * v;
          p01[k] += w01 * v;
          p10[k] += w10 * v;
          p11[k] += w11 * v;
        }
      } else if (at >= 0 && y0 == cy && x0 == cx + 1) {
        for (int k = 0; k < n; ++k) {
          const T v = go[k][q];
          T* t = g[k] + at;
          t[0] += p00[k];
          t[W] += p10[k];
          p00[k] = p01[k] + w00 * v;
          p10[k] = p11[k] + w10 * v;
          p01[k] = w01 * v;
          p11[k] = w11 * v;
        }
        ++at;
        cx = x0;
      } else {
        flush();
        at = static_cast<Index>(y0) * W + x0;
        for (int k = 0; k < n; ++k) {
          const T v = go[k][q];
          p00[k] = w00 * v;
          p01[k] = w01 * v;
          p10[k] = w10 * v;
          p11[k] = w11 * v;
        }
        cx = x0;
        cy = y0;
      }
    }
    flush();
  }

  void warp_row(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index y) {
    WarpCache<T>& w = *m.warp;
    const Index H = w.H, W = w.W, N = H * W;
    cur_W_ = W;
    cur_H_ = H;
    int32_t *X0 = ints(32), *Y0 = ints(33);
    T *WX = row(34), *WY = row(35);
    T *ix = &w.ix(b, y, 0), *iy = &w.iy(b, y, 0), *valid = &w.valid(b, y, 0);
    warp_math(y, &(*in.tgt_depth)(b, 0, y, 0), W, ix, iy, valid, &w.computed_depth(b, y, 0));
    cell_row(ix, iy, valid, W, H, X0, Y0, WX, WY);
    const int32_t* plan = plan_row(X0, Y0, W, H);
    const T* img = &(*in.ref_img)(b, 0, 0, 0);
    T* wi = &(*m.warped_img)(b, 0, y, 0);
    const T* const planes[5] = {img, img + N, img + 2 * N, &(*in.ref_depth)(b, 0, 0, 0),
                                combined_ ? &(*in.ref_sigma)(b, 0, 0, 0) : nullptr};
    T* const out[5] = {wi, wi + N, wi + 2 * N, &(*m.warped_depth)(b, 0, y, 0),
                       combined_ ? &(*m.warped_sigma_raw)(b, 0, y, 0) : nullptr};
    if (combined_)
      sample_rows<5>(planes, out, H, W, X0, Y0, WX, WY, plan);
    else
      sample_rows<4>(planes, out, H, W, X0, Y0, WX, WY, plan);
  }

  /// What forward and backward both compute on row r: the SSIM windows (h, S), the residuals
  /// and the mask, the geometry difference and σ_eff. Per-pixel temporaries in the row scratch.
  struct RowState {
    const T *It, *Is, *Iw;  // planes of image b (channel c at + c·N)
    const T *valid, *Z, *Dw, *Sraw, *St;
    T *S, *M, *diff, *sigma, *ws, *root, *rr;  // rr: [c][W] residuals; root: sqrt(Σ_t² + Σ̃²)
  };

  RowState row_state(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index r) {
    const LossConfig& cfg = *cfg_;
    const WarpCache<T>& w = *m.warp;
    const Index H = w.H, W = w.W, N = H * W, o = r * W;
    cur_W_ = W;
    cur_H_ = H;
    RowState st;
    st.It = &(*in.tgt_img)(b, 0, 0, 0);
    st.Is = &(*in.ref_img)(b, 0, 0, 0);
    st.Iw = &(*m.warped_img)(b, 0, 0, 0);
    st.valid = &w.valid(b, r, 0);
    st.Z = &w.computed_depth(b, r, 0);
    st.Dw = &(*m.warped_depth)(b, 0, r, 0);
    // rows that a switch leaves unused point at a readable row (the loops load unconditionally)
    st.Sraw = combined_ ? &(*m.warped_sigma_raw)(b, 0, r, 0) : st.valid;
    st.St = cfg.uses_sigma() ? &(*in.tgt_sigma)(b, 0, r, 0) : st.valid;
    st.S = row(20);
    st.M = row(36);
    st.diff = row(37);
    st.sigma = row(38);
    st.ws = row(39);
    st.rr = row(40);  // 40, 41, 42
    st.root = row(51);
    const Index r0 = detail::reflect_index(r - 1, H), r2 = detail::reflect_index(r + 1, H);
    const T C1 = static_cast<T>(cfg.ssim.C1), C2 = static_cast<T>(cfg.ssim.C2), ninth = T(1) / T(9);
    const T alpha = static_cast<T>(cfg.alpha);
    T* h = row(5);  // [c][5][W] window sums
    if (cfg.with_ssim)
      for (int c = 0; c < 3; ++c) {
        const T *a = st.It + c * N, *bb = st.Iw + c * N;
        if (r + 2 < H) {  // the rows the next row's windows add: ask for them now (many streams)
          detail::prefetch_row(a + (r + 2) * W, W);
          detail::prefetch_row(bb + (r + 2) * W, W);
        }
        detail::ssim_window_sums(a + r0 * W, a + o, a + r2 * W, bb + r0 * W, bb + o, bb + r2 * W, W, row(0),
                                 h + c * 5 * W);
        const T* hc = h + c * 5 * W;
        T* S = st.S + c * W;
        COPROU_SIMD
        for (Index q = 0; q < W; ++q)
          S[q] = detail::ssim_index(hc[q] * ninth, hc[W + q] * ninth, hc[2 * W + q] * ninth, hc[3 * W + q] * ninth,
                                    hc[4 * W + q] * ninth, C1, C2);
      }
    if (!cfg.with_ssim) std::fill_n(st.S, 3 * W, T(1));  // read (and ignored) below: unconditional loads
    const bool clamp_l1 = cfg.clamp_l1, with_ssim = cfg.with_ssim, auto_mask = cfg.auto_mask;
    const T *It = st.It + o, *Is = st.Is + o, *Iw = st.Iw + o;
    const T *S = st.S, *valid = st.valid;
    T *M = st.M, *rr = st.rr;
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      T warped_l1 = 0, identity = 0;
#pragma GCC unroll 3
      for (int c = 0; c < 3; ++c) {
        T d = std::abs(It[c * N + q] - Iw[c * N + q]);
        d = (clamp_l1 && d > T(1)) ? T(1) : d;
        warped_l1 += d;
        identity += std::abs(It[c * N + q] - Is[c * N + q]);
        rr[c * W + q] = with_ssim ? (T(1) - alpha) * d + alpha * detail::ssim_loss_of(S[c * W + q]) : d;
      }
      const T v = valid[q];
      M[q] = (auto_mask && v != T(0)) ? ((warped_l1 / T(3) < identity / T(3)) ? T(1) : T(0)) : v;
    }
    const bool uses_sigma = cfg.uses_sigma(), combined = combined_;
    const T lo = static_cast<T>(cfg.sigma_min), hi = static_cast<T>(cfg.sigma_max);
    const T floor = static_cast<T>(cfg.sigma_eff_min);
    const T *Z = st.Z, *Dw = st.Dw, *Sraw = st.Sraw, *St = st.St;
    T *diff = st.diff, *sigma = st.sigma, *ws = st.ws;
    T* root = st.root;
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      diff[q] = detail::geometry_diff(Z[q], Dw[q]);
      const T a = St[q], s = combined ? std::min(hi, std::max(lo, Sraw[q])) : T(0);
      ws[q] = s;
      root[q] = a * a + s * s;
    }
    // σ_eff = sqrt(Σ_t² + Σ̃²) through Eigen's packet sqrt (IEEE-rounded, the bits of std::sqrt,
    // which GCC does not vectorise: it branches to set errno)
    if (combined) {
      Eigen::Map<Eigen::Array<T, Eigen::Dynamic, 1>> r(root, W);
      r = r.sqrt();
    }
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const T raw = combined ? root[q] : St[q];
      sigma[q] = uses_sigma ? (raw < floor ? floor : raw) : T(1);
    }
    return st;
  }

  /// Row r's state (row_state) and its masked sums added to the totals; the state returned.
  RowState forward_row(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index r, double& photo_sum,
                       double& geo_sum, double& mask_count, double& valid_count) {
    const LossConfig& cfg = *cfg_;
    const RowState st = row_state(in, m, b, r);
    const Index W = cur_W_;
    const bool uses_sigma = cfg.uses_sigma(), self_off = cfg.self_mask == SelfMask::off;
    const bool sigma_weight = cfg.geometry_weighting == GeometryWeighting::sigma && uses_sigma;
    // GCC vectorises these loops only if no select on a loop-invariant switch guards arithmetic
    // (it would sink the arithmetic into a branch); switches become exact identities instead:
    // σ = 1 and log σ = 0 without uncertainty, self weight 1 when off, gw = 1 − k·σ.
    T* lg = row(43);
    if (uses_sigma) {
      // log σ through Eigen's packet log (vectorised; within an ulp or two of std::log, which
      // GCC leaves scalar), 0 outside the mask
      Eigen::Map<Eigen::Array<T, Eigen::Dynamic, 1>>(lg, W) =
          Eigen::Map<const Eigen::Array<T, Eigen::Dynamic, 1>>(st.sigma, W).log();
      const T* M = st.M;
      COPROU_SIMD
      for (Index q = 0; q < W; ++q) lg[q] = M[q] != T(0) ? lg[q] : T(0);
    } else {
      std::fill_n(lg, W, T(0));
    }
    T* PM = row(44);  // [c][W] photometric map values, 0 outside the mask (44, 45, 46)
    T* GE = row(47);  // geometry map values, 0 outside the mask
    const T *M = st.M, *diff = st.diff, *sigma = st.sigma, *rr = st.rr;
    const T k_gw = sigma_weight ? T(1) : T(0);
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const bool on = M[q] != T(0);
      const T sw = self_off ? T(1) : T(1) - diff[q];
#pragma GCC unroll 3
      for (int c = 0; c < 3; ++c) {
        const T pm = rr[c * W + q] * sw / sigma[q] + lg[q];
        PM[c * W + q] = on ? pm : T(0);
      }
      const T geo = diff[q] * (T(1) - k_gw * sigma[q]);
      GE[q] = on ? geo : T(0);
    }
    T* mask = &(*m.mask)(b, 0, r, 0);
    std::copy(M, M + W, mask);
    // in double, eight interleaved sums per row (core/lanes.hpp), rows in order: fixed sums
    detail::Lanes ps, gs, mc, vc;
    const T* V = st.valid;
    detail::lane_sums(W, ps, [PM, M, W](Index q) {
      const double Mq = static_cast<double>(M[q]);
      return static_cast<double>(PM[q]) * Mq + static_cast<double>(PM[W + q]) * Mq +
             static_cast<double>(PM[2 * W + q]) * Mq;
    });
    detail::lane_sums(W, gs, [GE, M](Index q) { return static_cast<double>(GE[q]) * static_cast<double>(M[q]); });
    detail::lane_sums(W, mc, [M](Index q) { return static_cast<double>(M[q]); });
    detail::lane_sums(W, vc, [V](Index q) { return static_cast<double>(V[q]); });
    photo_sum += ps.total();
    geo_sum += gs.total();
    mask_count += mc.total();
    valid_count += vc.total();
    return st;
  }

  /// Row r of image b from its state `st` (row_state, its rows still in the scratch): every
  /// pixel's gradient back to the window moments (then their row adjoint into the t planes), the
  /// sampled values, Z and Σ_t, in the op-by-op term's order.
  void backward_row(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index r, const PairwiseGrads<T>& g,
                    const RowState& st) {
    if (cfg_->with_ssim)
      backward_row<true>(in, m, b, r, g, st);
    else
      backward_row<false>(in, m, b, r, g, st);
  }
  template <bool with_ssim>
  void backward_row(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index r, const PairwiseGrads<T>& g,
                    const RowState& st) {
    const LossConfig& cfg = *cfg_;
    const Index H = cur_H_, W = cur_W_, N = H * W, o = r * W;
    const T C1 = static_cast<T>(cfg.ssim.C1), C2 = static_cast<T>(cfg.ssim.C2), ninth = T(1) / T(9);
    const T alpha = static_cast<T>(cfg.alpha);
    const T w_l1 = cfg.with_ssim ? T(1) - alpha : T(1);
    const T lo = static_cast<T>(cfg.sigma_min), hi = static_cast<T>(cfg.sigma_max);
    const T floor = static_cast<T>(cfg.sigma_eff_min);
    const bool uses_sigma = cfg.uses_sigma();
    const bool combined = combined_, clamp_l1 = cfg.clamp_l1;
    const bool sigma_weight = cfg.geometry_weighting == GeometryWeighting::sigma && uses_sigma;
    const bool self_off = cfg.self_mask == SelfMask::off, self_grad = cfg.self_mask == SelfMask::with_gradient;
    const T sp = sp_, sg = sg_;
    T* dDw = grad_row(12, r);
    T* dSraw = grad_row(13, r);
    T* dZ = grad_row(14, r);
    T* Gm = row(23);  // [c][3][W] moment gradients of this row
    T* dSt = g.tgt_sigma && uses_sigma ? &(*g.tgt_sigma)(b, 0, r, 0) : nullptr;
    if (dSt && r + 1 < H) detail::prefetch_row(dSt + W, W);  // accumulated into below: cold
    // d σ_eff's target-sigma part: written into dSt in one pass (its rows are written once),
    // else into a row added to dSt below
    T* dS = overwrite_tgt_ && dSt ? dSt : row(44);
    const T* h = row(5);
    const T *It = st.It + o, *Iw = st.Iw + o;
    const T *M = st.M, *diff = st.diff, *sigma = st.sigma, *ws = st.ws, *root = st.root, *rr = st.rr, *S = st.S;
    const T *Z = st.Z, *Dw = st.Dw, *Sraw = st.Sraw, *St = st.St;
    // Small loops, switches as exact identities or as row pointers chosen outside the loop: GCC
    // does not vectorise a loop whose select on a loop-invariant switch guards a load or
    // arithmetic (it sinks them into a branch).
    const T k_sigma = uses_sigma ? T(1) : T(0), k_self_grad = self_grad ? T(1) : T(0);
    const T k_self = self_off ? T(0) : T(1), k_gw = sigma_weight ? T(1) : T(0);
    const T clamp_bound = clamp_l1 ? T(1) : std::numeric_limits<T>::infinity();
    T* d_r = row(45);     // [c][W] (45, 46, 47)
    T* d_sig = row(48);   // ∂/∂σ_eff
    T* d_diff = row(49);  // ∂/∂diff
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const T Mq = M[q];
      const T gp = sp * Mq, gg = sg * Mq;
      const T sw = T(1) - k_self * diff[q];
      const T sig = sigma[q];
      T ds = 0, dd = 0;
#pragma GCC unroll 3
      for (int c = 0; c < 3; ++c) {
        const T rc = rr[c * W + q];
        const T rw = rc * sw;
        // photo = rw/σ + log σ → ∂/∂rw = 1/σ, ∂/∂σ = 1/σ − rw/σ² (σ = 1 without uncertainty)
        const T d_rw = gp / sig;
        ds += k_sigma * (gp * (T(1) / sig - rw / (sig * sig)));
        d_r[c * W + q] = d_rw * sw;
        dd -= k_self_grad * (d_rw * rc);
      }
      d_sig[q] = ds;
      d_diff[q] = dd + gg * (T(1) - k_gw * sig);
    }
    // residual: the L1 part to Ĩ (none above the clamp), the SSIM part to its window moments
    for (int c = 0; c < 3; ++c) {
      const T* dr = d_r + c * W;
      const T *Itc = It + c * N, *Iwc = Iw + c * N;
      T* dIc = grad_row(9 + c, r);
      COPROU_SIMD
      for (Index q = 0; q < W; ++q) {
        const T e = Itc[q] - Iwc[q];
        const T sgn = e > T(0) ? T(1) : (e < T(0) ? T(-1) : T(0));
        const T passes = std::abs(e) > clamp_bound ? T(0) : T(1);
        dIc[q] = -(w_l1 * dr[q] * sgn) * passes;
      }
      if constexpr (with_ssim) {
        const T* hc = h + c * 5 * W;
        const T* Sc = S + c * W;
        T *g0 = Gm + (c * 3) * W, *g1 = g0 + W, *g2 = g1 + W;
        COPROU_SIMD
        for (Index q = 0; q < W; ++q) {
          T d_mx;  // ∂/∂μx: x is the target image, which has no gradient
          detail::ssim_moment_grads(alpha * dr[q], Sc[q], hc[q] * ninth, hc[W + q] * ninth, hc[2 * W + q] * ninth,
                                    hc[3 * W + q] * ninth, hc[4 * W + q] * ninth, C1, C2, d_mx, g0[q], g1[q], g2[q]);
          // g0: ∂/∂μy, g1: ∂/∂E[x²] = ∂/∂E[y²], g2: ∂/∂E[xy]
        }
      }
    }
    // geometry: diff = clamp(|Z − D̃|/(Z + D̃), 0, 1)
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      T gz = 0, gd = 0;
      detail::geometry_diff_grad(Z[q], Dw[q], d_diff[q], gz, gd);
      dZ[q] = gz;
      dDw[q] = gd;
    }
    // σ_eff = sqrt(Σ_t² + Σ̃²) (combined: ∂/∂Σ_t = Σ_t/σ, ∂/∂Σ̃ = Σ̃/σ) or Σ_t (single: 1/1);
    // no gradient where the floor holds or outside the mask
    T* ones = row(50);
    std::fill_n(ones, W, T(1));
    const T* s_floor = combined ? root : St;
    const T* num = combined ? St : ones;
    const T* den = combined ? root : ones;
    const T k_combined = combined ? T(1) : T(0);
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const T above = (M[q] != T(0)) & !(s_floor[q] < floor) ? k_sigma : T(0);
      const T clamp_ok = (Sraw[q] >= lo) & (Sraw[q] <= hi) ? k_combined : T(0);
      dS[q] = above * (d_sig[q] * num[q] / den[q]);
      dSraw[q] = above * clamp_ok * (d_sig[q] * ws[q] / den[q]);
    }
    if (dSt && dS != dSt)
      for (Index q = 0; q < W; ++q) dSt[q] += dS[q];
    if constexpr (with_ssim)
      for (int k = 0; k < 9; ++k) {
        T* tr = grad_row(k, r);
        std::fill_n(tr, W, T(0));
        detail::box3_row_adjoint(Gm + k * W, tr, W);
      }
  }

  /// Row r of image b: the column adjoint of the SSIM windows into dĨ, then the bilinear and
  /// warp backward of every valid pixel.
  void sample_backward_row(const PairwiseInputs<T>& in, const FusedMaps<T>& m, Index b, Index r,
                           const PairwiseGrads<T>& g) {
    const LossConfig& cfg = *cfg_;
    const WarpCache<T>& w = *m.warp;
    const Index H = w.H, W = w.W, N = H * W, o = r * W;
    cur_W_ = W;
    cur_H_ = H;
    const T ninth = T(1) / T(9);
    const T* It = &(*in.tgt_img)(b, 0, 0, 0);
    const T* Is = &(*in.ref_img)(b, 0, 0, 0);
    const T* Iw = &(*m.warped_img)(b, 0, 0, 0);
    if (cfg.with_ssim) {
      T* acc = row(0);  // [3 moments][W]
      for (int c = 0; c < 3; ++c) {
        detail::column_adjoint_row(grad_row(c * 3, 0), kRing * W, H, W, r, 3, acc, kRing);
        const T *s_my = acc, *s_e2 = acc + W, *s_xy = acc + 2 * W;
        const T *px = It + c * N + o, *py = Iw + c * N + o;
        T* gy = grad_row(9 + c, r);
        COPROU_SIMD
        for (Index q = 0; q < W; ++q) gy[q] += ninth * (s_my[q] + T(2) * py[q] * s_e2[q] + px[q] * s_xy[q]);
      }
    }
    const T* dDw = grad_row(12, r);
    const T* dSraw = grad_row(13, r);
    const T* dZ = grad_row(14, r);
    const T* D = &(*in.tgt_depth)(b, 0, r, 0);
    // the cell of each pixel from the positions forward stored
    int32_t *X0 = ints(32), *Y0 = ints(33);
    T *WX = row(34), *WY = row(35), *gix = row(3), *giy = row(4);
    const T* valid = &w.valid(b, r, 0);
    cell_row(&w.ix(b, r, 0), &w.iy(b, r, 0), valid, W, H, X0, Y0, WX, WY);
    const int32_t* plan = plan_row(X0, Y0, W, H);
    // images, then depth, then Σ: the op-by-op term's order of the position gradients
    const T* const planes[5] = {Is, Is + N, Is + 2 * N, &(*in.ref_depth)(b, 0, 0, 0),
                                combined_ ? &(*in.ref_sigma)(b, 0, 0, 0) : nullptr};
    const T* const gos[5] = {grad_row(9, r), grad_row(10, r), grad_row(11, r), dDw, dSraw};
    T *gx2 = row(40), *gy2 = row(41);
    if (combined_)
      position_grad_rows<5, 3>(planes, gos, H, W, X0, Y0, WX, WY, gix, giy, gx2, gy2, plan);
    else
      position_grad_rows<4, 3>(planes, gos, H, W, X0, Y0, WX, WY, gix, giy, gx2, gy2, plan);
    // scatters into the reference depth and Σ (scalar: taps of neighbours collide)
    T* gdep = g.ref_depth ? &(*g.ref_depth)(b, 0, 0, 0) : nullptr;
    T* gsig = combined_ && g.ref_sigma ? &(*g.ref_sigma)(b, 0, 0, 0) : nullptr;
    T* const into[2] = {gdep ? gdep : gsig, gsig};
    const T* const from[2] = {gdep ? dDw : dSraw, dSraw};
    if (gdep && gsig)
      scatter_rows<2>(into, from, H, W, X0, Y0, WX, WY);
    else if (gdep || gsig)
      scatter_rows<1>(into, from, H, W, X0, Y0, WX, WY);
    // the warp's backward (as warp_pixel_backward)
    T* gD = g.tgt_depth ? &(*g.tgt_depth)(b, 0, r, 0) : nullptr;
    if (gD && r + 1 < H) detail::prefetch_row(gD + W, W);  // accumulated into below: cold
    if (!gD && !g.pose) return;
    const Camera c = cam_;  // a local copy: the stores below cannot alias it
    const T min_depth = static_cast<T>(cfg.warp.min_depth);
    const bool official = cfg.warp.sampling == Sampling::official;
    const T sx = official ? T(W) / T(W - 1) : T(1), sy = official ? T(H) / T(H - 1) : T(1);
    const T yf = T(r);
    const T ry0 = c.Ki[1] * yf + c.Ki[2], ry1 = c.Ki[4] * yf + c.Ki[5], ry2 = c.Ki[7] * yf + c.Ki[8];
    T* dd = overwrite_tgt_ && gD ? gD : row(42);  // as dS in backward_row
    T* pr = row(45);  // 6 rows: pose partials per pixel
    COPROU_SIMD
    for (Index q = 0; q < W; ++q) {
      const bool ok = valid[q] != T(0);
      const T gxq = ok ? gix[q] : T(0), gyq = ok ? giy[q] : T(0), gZ = ok ? dZ[q] : T(0);
      COPROU_FUSED_PROJECT(D, q);
      const bool clamped = !(cc >= min_depth);
      const T z = clamped ? min_depth : cc;
      // u = a/Z, v = b/Z: ∂u/∂X' = K₀/Z − a/Z²·∂Z/∂X', ∂Z/∂X' = K₂ (0 when clamped)
      const T dz0 = clamped ? T(0) : c.K[6], dz1 = clamped ? T(0) : c.K[7], dz2 = clamped ? T(0) : c.K[8];
      const T au = a / (z * z), bv = bb / (z * z);
      const T fx = gxq * sx, fy = gyq * sy;
      const T g0 = fx * (c.K[0] / z - au * dz0) + fy * (c.K[3] / z - bv * dz0) + gZ * dz0;
      const T g1 = fx * (c.K[1] / z - au * dz1) + fy * (c.K[4] / z - bv * dz1) + gZ * dz1;
      const T g2 = fx * (c.K[2] / z - au * dz2) + fy * (c.K[5] / z - bv * dz2) + gZ * dz2;
      // X' = R(D·ray) + t
      const T Rr0 = c.R[0] * ray0 + c.R[1] * ray1 + c.R[2] * ray2;
      const T Rr1 = c.R[3] * ray0 + c.R[4] * ray1 + c.R[5] * ray2;
      const T Rr2 = c.R[6] * ray0 + c.R[7] * ray1 + c.R[8] * ray2;
      dd[q] = g0 * Rr0 + g1 * Rr1 + g2 * Rr2;
      pr[q] = g0;
      pr[W + q] = g1;
      pr[2 * W + q] = g2;
#pragma GCC unroll 3
      for (int k = 0; k < 3; ++k) {
        const T* d = c.dR[k];
        pr[(3 + k) * W + q] = g0 * (d[0] * X0f + d[1] * X1f + d[2] * X2f) + g1 * (d[3] * X0f + d[4] * X1f + d[5] * X2f) +
                              g2 * (d[6] * X0f + d[7] * X1f + d[8] * X2f);
      }
    }
    if (gD && dd != gD)
      for (Index q = 0; q < W; ++q) gD[q] += dd[q];
    if (g.pose) {
      double* partial = &row_partials_[static_cast<size_t>(b * H + r) * 6];
      for (int k = 0; k < 6; ++k) {
        // eight interleaved double sums (a fixed order: thread-count independent), not one chain
        detail::Lanes acc;
        const T* p = pr + k * W;
        detail::lane_sums(W, acc, [p](Index q) { return static_cast<double>(p[q]); });
        partial[k] += acc.total();
      }
    }
  }

  const LossConfig* cfg_ = nullptr;
  bool combined_ = false;
  bool overwrite_tgt_ = false;  // forward_backward: the target maps' rows are set, not added to
  T sp_ = 0, sg_ = 0;
  T* grad_ = nullptr;
  T* rows_ = nullptr;
  Index cur_W_ = 0, cur_H_ = 0;
  Camera cam_{};
  std::vector<double> row_partials_;
};

}  // namespace coprou

#undef COPROU_FUSED_TAPS
#undef COPROU_FUSED_PROJECT
