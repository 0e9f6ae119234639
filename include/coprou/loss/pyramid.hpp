// The image pyramid of `loss.scales` (SPEC §3.13, SfMLearner style): every level halves the
// resolution by 2×2 area averaging (images, depths, uncertainties), and K follows so that pixel
// centres stay exact: a coarse pixel x' covers fine pixels 2x' and 2x'+1, centred at 2x' + ½, so
//   fx' = fx/2, cx' = (cx + ½)/2 − ½   (and likewise fy, cy).
// This is coprou's option (the released code upsamples coarse depths instead); the plain row
// scaling of SPEC §2 would misplace every coarse pixel by ¼ px per level.
#pragma once

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {

/// out[b,c,y,x] = mean of in[b,c,2y..2y+1, 2x..2x+1]; an odd last row/column is dropped.
template <typename T>
void area_downsample2_forward(const Tensor4<T>& in, Tensor4<T>& out) {
  const Index B = in.dimension(0), C = in.dimension(1), H = in.dimension(2) / 2, W = in.dimension(3) / 2;
  check(H >= 2 && W >= 2, "pyramid: a ", in.dimension(2), "x", in.dimension(3),
        " image is too small for another level (need at least 4x4)");
  ensure_shape(out, std::array<Index, 4>{B, C, H, W});
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < C; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x)
          out(b, c, y, x) = (in(b, c, 2 * y, 2 * x) + in(b, c, 2 * y, 2 * x + 1) + in(b, c, 2 * y + 1, 2 * x) +
                             in(b, c, 2 * y + 1, 2 * x + 1)) /
                            T(4);
}

/// Accumulates d_in += ¼ d_out on each 2×2 block.
template <typename T>
void area_downsample2_backward(const Tensor4<T>& d_out, Tensor4<T>& d_in) {
  const Index B = d_out.dimension(0), C = d_out.dimension(1), H = d_out.dimension(2), W = d_out.dimension(3);
  for (Index b = 0; b < B; ++b)
    for (Index c = 0; c < C; ++c)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          const T g = d_out(b, c, y, x) / T(4);
          d_in(b, c, 2 * y, 2 * x) += g;
          d_in(b, c, 2 * y, 2 * x + 1) += g;
          d_in(b, c, 2 * y + 1, 2 * x) += g;
          d_in(b, c, 2 * y + 1, 2 * x + 1) += g;
        }
}

/// K [B,3,3] of the next coarser level.
template <typename T>
void pyramid_intrinsics(const Tensor3<T>& K, Tensor3<T>& out) {
  ensure_shape(out, dims_of(K));
  out = K;
  for (Index b = 0; b < K.dimension(0); ++b)
    for (int r = 0; r < 2; ++r) {
      out(b, r, 0) = K(b, r, 0) / T(2);
      out(b, r, 1) = K(b, r, 1) / T(2);
      out(b, r, 2) = (K(b, r, 2) + T(0.5)) / T(2) - T(0.5);
    }
}

}  // namespace coprou
