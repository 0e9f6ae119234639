// Preparing 8-bit images for the networks (SPEC §2): normalisation to CHW planes, resizing
// (bilinear for images, nearest for label maps), horizontal flip and crop. Images are HWC
// (`Image8`, interleaved); network inputs are CHW planes of T, normalised per channel as the
// released loaders do: (x/255 − 0.45)/0.225.
// The `_into` forms write into a caller-owned image whose buffer is reused when it is large
// enough, so a data loader can run them every step without allocating.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

#include "coprou/core/error.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/png16.hpp"

namespace coprou {

/// The normalised value of an 8-bit pixel, each step rounded to T as the float32 reference does:
/// a = v/255, b = a − 0.45, c = b/0.225 (true divisions).
template <typename T>
T normalize_pixel(uint8_t v) {
  const T a = T(v) / T(255);
  const T b = a - T(0.45);
  return b / T(0.225);
}

/// normalize_pixel for all 256 values (identical results, one table lookup per pixel).
template <typename T>
std::array<T, 256> normalization_lut() {
  std::array<T, 256> lut;
  for (int v = 0; v < 256; ++v) lut[static_cast<size_t>(v)] = normalize_pixel<T>(static_cast<uint8_t>(v));
  return lut;
}

/// Writes the RGB image as three CHW planes at `out` ([3,H,W]), plane c holding lut[channel c].
template <typename T>
void image_to_chw(const Image8& img, const std::array<T, 256>& lut, T* out) {
  check(img.channels == 3, "image_to_chw: expected an RGB image, got ", img.channels, " channels");
  const size_t HW = static_cast<size_t>(img.width) * img.height;
  const uint8_t* px = img.pixels.data();
  for (size_t i = 0; i < HW; ++i)
    for (int c = 0; c < 3; ++c) out[c * HW + i] = lut[px[i * 3 + c]];
}

/// Writes the RGB image as three normalised CHW planes at `out` ([3,H,W]).
template <typename T>
void normalize_image(const Image8& img, T* out) {
  check(img.channels == 3, "normalize_image: expected an RGB image");
  image_to_chw(img, normalization_lut<T>(), out);
}

namespace image_prep_detail {
/// Sets dst's header and sizes its buffer (no reallocation when the capacity suffices).
inline void shape_like(Image8& dst, int width, int height, int channels) {
  dst.width = width;
  dst.height = height;
  dst.channels = channels;
  dst.pixels.resize(static_cast<size_t>(width) * height * channels);
}
/// Nearest source index of output index d for half-pixel centres: floor((d + 0.5)·in/out).
inline int nearest_tap(int d, int in, int out) {
  return std::min(in - 1, static_cast<int>((d + 0.5) * double(in) / double(out)));
}
}  // namespace image_prep_detail

/// Bilinear resize of an 8-bit image (half-pixel centres, like OpenCV's INTER_LINEAR), rounded
/// to 8 bits. The released loader uses PIL's Lanczos instead; resized inputs therefore differ
/// slightly from the reference (images already at the network size are used unchanged).
/// At the same size it is the identity. `dst` must not be `src`.
inline void resize_image_bilinear_into(const Image8& src, int width, int height, Image8& dst) {
  check(width > 0 && height > 0, "resize_image_bilinear: invalid size ", width, "x", height);
  check(src.width > 0 && src.height > 0, "resize_image_bilinear: empty source image");
  check(&src != &dst, "resize_image_bilinear: source and destination must differ");
  image_prep_detail::shape_like(dst, width, height, src.channels);
  auto tap = [](int d, int in, int out, int& i0, int& i1, double& w) {
    double s = (d + 0.5) * double(in) / double(out) - 0.5;
    if (s < 0) s = 0;
    i0 = std::min(static_cast<int>(s), in - 1);
    i1 = std::min(i0 + 1, in - 1);
    w = s - i0;
  };
  for (int y = 0; y < height; ++y) {
    int y0, y1;
    double wy;
    tap(y, src.height, height, y0, y1, wy);
    for (int x = 0; x < width; ++x) {
      int x0, x1;
      double wx;
      tap(x, src.width, width, x0, x1, wx);
      for (int c = 0; c < src.channels; ++c) {
        const double v = (1 - wy) * ((1 - wx) * src.at(y0, x0, c) + wx * src.at(y0, x1, c)) +
                         wy * ((1 - wx) * src.at(y1, x0, c) + wx * src.at(y1, x1, c));
        dst.at(y, x, c) = static_cast<uint8_t>(std::min(255.0, std::max(0.0, std::round(v))));
      }
    }
  }
}

inline Image8 resize_image_bilinear(const Image8& src, int width, int height) {
  Image8 dst;
  resize_image_bilinear_into(src, width, height, dst);
  return dst;
}

/// Nearest-neighbour resize (half-pixel centres) for label maps that must not be blended:
/// moving-object masks, and below depth maps.
inline Image8 resize_image_nearest(const Image8& src, int width, int height) {
  check(width > 0 && height > 0, "resize_image_nearest: invalid size ", width, "x", height);
  Image8 dst;
  image_prep_detail::shape_like(dst, width, height, src.channels);
  for (int y = 0; y < height; ++y) {
    const int sy = image_prep_detail::nearest_tap(y, src.height, height);
    for (int x = 0; x < width; ++x) {
      const int sx = image_prep_detail::nearest_tap(x, src.width, width);
      for (int c = 0; c < src.channels; ++c) dst.at(y, x, c) = src.at(sy, sx, c);
    }
  }
  return dst;
}

/// Nearest-neighbour resize of a 16-bit map (KITTI-style depth: averaging a valid depth with a
/// 0 = "none" neighbour would invent depths).
inline Image16 resize_image16_nearest(const Image16& src, int width, int height) {
  check(width > 0 && height > 0, "resize_image16_nearest: invalid size ", width, "x", height);
  Image16 dst;
  dst.width = width;
  dst.height = height;
  dst.pixels.resize(static_cast<size_t>(width) * height);
  for (int y = 0; y < height; ++y) {
    const int sy = image_prep_detail::nearest_tap(y, src.height, height);
    for (int x = 0; x < width; ++x) dst.at(y, x) = src.at(sy, image_prep_detail::nearest_tap(x, src.width, width));
  }
  return dst;
}

/// Mirror image about the vertical axis: dst(y, x) = src(y, W−1−x). `dst` must not be `src`.
inline void flip_horizontal_into(const Image8& src, Image8& dst) {
  check(&src != &dst, "flip_horizontal: source and destination must differ");
  image_prep_detail::shape_like(dst, src.width, src.height, src.channels);
  const int C = src.channels;
  for (int y = 0; y < src.height; ++y)
    for (int x = 0; x < src.width; ++x)
      for (int c = 0; c < C; ++c) dst.at(y, x, c) = src.at(y, src.width - 1 - x, c);
}

inline Image8 flip_horizontal(const Image8& src) {
  Image8 dst;
  flip_horizontal_into(src, dst);
  return dst;
}

/// The width×height window of `src` whose top-left pixel is (x0, y0); it must lie inside.
inline void crop_image_into(const Image8& src, int x0, int y0, int width, int height, Image8& dst) {
  check(&src != &dst, "crop_image: source and destination must differ");
  check(width > 0 && height > 0 && x0 >= 0 && y0 >= 0 && x0 + width <= src.width && y0 + height <= src.height,
        "crop_image: window ", width, "x", height, " at (", x0, ", ", y0, ") does not fit in ", src.width, "x",
        src.height);
  image_prep_detail::shape_like(dst, width, height, src.channels);
  const size_t row = static_cast<size_t>(width) * src.channels;
  for (int y = 0; y < height; ++y)
    std::copy_n(&src.pixels[(static_cast<size_t>(y0 + y) * src.width + x0) * src.channels], row,
                &dst.pixels[static_cast<size_t>(y) * row]);
}

inline Image8 crop_image(const Image8& src, int x0, int y0, int width, int height) {
  Image8 dst;
  crop_image_into(src, x0, y0, width, height, dst);
  return dst;
}

}  // namespace coprou
