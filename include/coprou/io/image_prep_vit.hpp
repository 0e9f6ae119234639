// Input preparation of the ViT DepthNet as the released loader does it (SPEC §4; parity folder
// depthnet-vits-s5, README §3) — not the (x/255 − 0.45)/0.225 rule of image_prep.hpp:
//   a = float32(p)/255 (in float32);  resize a (INTER_AREA) to the network size;
//   x[c] = float32((double(a) − mean[c]) / std[c]),  ImageNet mean (0.485, 0.456, 0.406),
//   std (0.229, 0.224, 0.225), RGB; CHW planes.
// Network size (Resize(keep_aspect_ratio, ensure_multiple_of=14, 'lower_bound')): for an image
// W0×H0 and a target S, scale = max(S/H0, S/W0); each side m(scale·n) with m(t) = 14·round(t/14)
// (round half to even), or 14·ceil(t/14) where that is below S.
#pragma once

#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/image.hpp"

namespace coprou {

/// The released network size [W, H] for an image W0×H0 and the target S (256 in the release).
inline std::pair<int, int> vit_net_size(int W0, int H0, int S, int multiple = 14) {
  check(W0 > 0 && H0 > 0 && S > 0 && multiple > 0, "vit_net_size: invalid sizes");
  const double scale = std::max(double(S) / H0, double(S) / W0);
  auto fit = [&](double t) {
    double y = multiple * std::nearbyint(t / multiple);  // default rounding: half to even
    if (y < S) y = multiple * std::ceil(t / multiple);
    return int(y);
  };
  return {fit(scale * W0), fit(scale * H0)};
}

/// OpenCV's INTER_AREA resize of interleaved float32 pixels (HWC, `channels` per pixel):
/// a copy at the same size; the coverage-weighted mean of the source area when both sides
/// shrink; otherwise a separable 2-tap interpolation with OpenCV's INTER_AREA coefficients
/// (f = (j+1) − (i0+1)/s, f ≤ 0 → 0, else its fractional part) in float32. The shrinking case
/// accumulates in float64. Written from the description in the parity folder's README §3.1;
/// not checked against OpenCV itself (the parity image is used at its own size).
inline void resize_area_f32(const float* src, int W0, int H0, int channels, int W, int H, float* dst) {
  check(W > 0 && H > 0, "resize_area: empty output size");
  if (W == W0 && H == H0) {
    std::copy(src, src + size_t(W0) * H0 * channels, dst);
    return;
  }
  const double sx = double(W0) / W, sy = double(H0) / H;
  if (sx >= 1 && sy >= 1) {  // shrinking both ways: the coverage-weighted mean of the source area
    struct Tap {
      int i;
      double w;
    };
    auto axis = [](int n_in, int n_out, double s) {
      std::vector<std::vector<Tap>> taps(static_cast<size_t>(n_out));
      for (int j = 0; j < n_out; ++j) {
        const double lo = j * s, hi = (j + 1) * s;
        for (int i = int(std::floor(lo)); i < n_in && i < hi; ++i) {
          const double cover = std::min(hi, double(i + 1)) - std::max(lo, double(i));
          if (cover > 0) taps[size_t(j)].push_back({i, cover / s});
        }
      }
      return taps;
    };
    const auto tx = axis(W0, W, sx), ty = axis(H0, H, sy);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        for (int c = 0; c < channels; ++c) {
          double acc = 0;
          for (const Tap& a : ty[size_t(y)])
            for (const Tap& b : tx[size_t(x)]) acc += a.w * b.w * src[(size_t(a.i) * W0 + b.i) * channels + c];
          dst[(size_t(y) * W + x) * channels + c] = float(acc);
        }
    return;
  }
  // a side grows: OpenCV's separable 2-tap pass with INTER_AREA coefficients in float32,
  // rows first (S[i0]·(1 − f) + S[i0+1]·f), then columns
  struct Lerp {
    int i0, i1;
    float f;
  };
  auto axis = [](int n_in, int n_out, double s) {
    std::vector<Lerp> taps(static_cast<size_t>(n_out));
    for (int j = 0; j < n_out; ++j) {
      int i0 = int(std::floor(j * s));
      float f = float((j + 1) - (i0 + 1) / s);
      f = f <= 0 ? 0.f : f - std::floor(f);
      if (i0 < 0) i0 = 0, f = 0;
      if (i0 >= n_in - 1) i0 = n_in - 1, f = 0;
      taps[size_t(j)] = {i0, std::min(i0 + 1, n_in - 1), f};
    }
    return taps;
  };
  const auto tx = axis(W0, W, sx), ty = axis(H0, H, sy);
  std::vector<float> rows(size_t(H0) * W * channels);
  for (int r = 0; r < H0; ++r)
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < channels; ++c) {
        const Lerp& t = tx[size_t(x)];
        const float* row = src + size_t(r) * W0 * channels;
        rows[(size_t(r) * W + x) * channels + c] = row[t.i0 * channels + c] * (1.f - t.f) + row[t.i1 * channels + c] * t.f;
      }
  for (int y = 0; y < H; ++y) {
    const Lerp& t = ty[size_t(y)];
    const float* r0 = rows.data() + size_t(t.i0) * W * channels;
    const float* r1 = rows.data() + size_t(t.i1) * W * channels;
    float* out = dst + size_t(y) * W * channels;
    for (int i = 0; i < W * channels; ++i) out[i] = r0[i] * (1.f - t.f) + r1[i] * t.f;
  }
}

/// The released ViT input of an RGB image resized to W×H: [3, H, W] planes at `out`, computed
/// in float32 as released and then converted to T (a float64 run feeds the float32 values).
template <typename T>
void prepare_vit_input(const Image8& img, int W, int H, T* out) {
  check(img.channels == 3, "prepare_vit_input: expected an RGB image, got ", img.channels, " channels");
  const size_t n0 = size_t(img.width) * img.height;
  std::vector<float> a(n0 * 3), r(size_t(W) * H * 3);
  for (size_t i = 0; i < n0 * 3; ++i) a[i] = float(img.pixels[i]) / 255.0f;
  resize_area_f32(a.data(), img.width, img.height, 3, W, H, r.data());
  static const double mean[3] = {0.485, 0.456, 0.406}, stdev[3] = {0.229, 0.224, 0.225};
  const size_t HW = size_t(W) * H;
  for (size_t i = 0; i < HW; ++i)
    for (int c = 0; c < 3; ++c) out[c * HW + i] = T(float((double(r[i * 3 + c]) - mean[c]) / stdev[c]));
}

}  // namespace coprou
