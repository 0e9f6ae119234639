// Colour-mapped pictures of per-pixel maps (depth, σ, residuals): a perceptually ordered map
// (magma, sampled at 9 points and interpolated linearly in sRGB) with a vertical scale bar.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/image.hpp"

namespace coprou {
namespace eval {

/// Magma at v ∈ [0, 1] (values outside are clamped).
inline std::array<uint8_t, 3> magma(double v) {
  static const double k[9][3] = {{0, 0, 4},       {28, 16, 68},   {79, 18, 123},  {129, 37, 129}, {181, 54, 122},
                                 {229, 80, 100},  {251, 135, 97}, {254, 194, 135}, {252, 253, 191}};
  if (!std::isfinite(v)) v = 0;
  v = std::min(1.0, std::max(0.0, v)) * 8.0;
  const int i = std::min(7, static_cast<int>(v));
  const double f = v - i;
  std::array<uint8_t, 3> c;
  for (int j = 0; j < 3; ++j) c[size_t(j)] = static_cast<uint8_t>(std::lround(k[i][j] * (1 - f) + k[i + 1][j] * f));
  return c;
}

/// The p-th percentile of finite values (for robust colour ranges).
inline double percentile(std::vector<float> v, double p) {
  v.erase(std::remove_if(v.begin(), v.end(), [](float x) { return !std::isfinite(x); }), v.end());
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * double(v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + long(k), v.end());
  return v[k];
}

/// map [H,W] → RGB picture, lo ↦ dark, hi ↦ bright, with a scale bar of `bar` columns on the
/// right (bright at the top).
inline Image8 colorize(const std::vector<float>& map, int width, int height, double lo, double hi, int bar = 6) {
  check(map.size() == size_t(width) * size_t(height), "colorize: map has ", map.size(), " values, expected ",
        size_t(width) * size_t(height));
  Image8 img;
  img.width = width + (bar > 0 ? bar + 2 : 0);
  img.height = height;
  img.channels = 3;
  img.pixels.assign(size_t(img.width) * size_t(height) * 3, 255);
  const double span = hi > lo ? hi - lo : 1.0;
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const auto c = magma((map[size_t(y) * size_t(width) + size_t(x)] - lo) / span);
      for (int j = 0; j < 3; ++j) img.at(y, x, j) = c[size_t(j)];
    }
    if (bar > 0) {
      const auto c = magma(height > 1 ? 1.0 - double(y) / double(height - 1) : 1.0);
      for (int x = width + 2; x < img.width; ++x)
        for (int j = 0; j < 3; ++j) img.at(y, x, j) = c[size_t(j)];
    }
  }
  return img;
}

/// Pictures stacked vertically (2 white rows between), padded to the widest.
inline Image8 stack_vertical(const std::vector<Image8>& parts) {
  Image8 out;
  out.channels = 3;
  for (const auto& p : parts) {
    out.width = std::max(out.width, p.width);
    out.height += p.height + (out.height ? 2 : 0);
  }
  out.pixels.assign(size_t(out.width) * size_t(out.height) * 3, 255);
  int y0 = 0;
  for (const auto& p : parts) {
    check(p.channels == 3, "stack_vertical: RGB pictures only");
    for (int y = 0; y < p.height; ++y)
      std::copy(p.pixels.begin() + long(size_t(y) * size_t(p.width) * 3),
                p.pixels.begin() + long(size_t(y + 1) * size_t(p.width) * 3),
                out.pixels.begin() + long((size_t(y0 + y) * size_t(out.width)) * 3));
    y0 += p.height + 2;
  }
  return out;
}

/// Nearest-neighbour enlargement by an integer factor (small maps become visible).
inline Image8 enlarge(const Image8& src, int factor) {
  if (factor <= 1) return src;
  Image8 out;
  out.width = src.width * factor, out.height = src.height * factor, out.channels = src.channels;
  out.pixels.resize(size_t(out.width) * size_t(out.height) * size_t(out.channels));
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x)
      for (int c = 0; c < src.channels; ++c) out.at(y, x, c) = src.at(y / factor, x / factor, c);
  return out;
}

/// A number in a 3×5 pixel font (digits, '.', '-', '+', 'e'), each font pixel `px`×`px`, drawn
/// into `img` at (x, y) (top left) in black; returns the width drawn.
inline int draw_number(Image8& img, int x, int y, const std::string& text, int px) {
  // rows of 3 bits, top to bottom
  static const char* glyphs = "0123456789.-+e";
  static const uint8_t rows[14][5] = {{7, 5, 5, 5, 7}, {2, 6, 2, 2, 7}, {7, 1, 7, 4, 7}, {7, 1, 7, 1, 7},
                                      {5, 5, 7, 1, 1}, {7, 4, 7, 1, 7}, {7, 4, 7, 5, 7}, {7, 1, 1, 1, 1},
                                      {7, 5, 7, 5, 7}, {7, 5, 7, 1, 7}, {0, 0, 0, 0, 2}, {0, 0, 7, 0, 0},
                                      {0, 2, 7, 2, 0}, {7, 5, 7, 4, 7}};
  int cx = x;
  for (char ch : text) {
    const char* at = std::strchr(glyphs, ch);
    if (ch == '\0' || !at) {
      cx += 2 * px;
      continue;
    }
    const uint8_t* g = rows[at - glyphs];
    for (int r = 0; r < 5; ++r)
      for (int c = 0; c < 3; ++c) {
        if (!((g[r] >> (2 - c)) & 1)) continue;
        for (int yy = 0; yy < px; ++yy)
          for (int xx = 0; xx < px; ++xx) {
            const int X = cx + c * px + xx, Y = y + r * px + yy;
            if (X < 0 || Y < 0 || X >= img.width || Y >= img.height) continue;
            for (int j = 0; j < img.channels; ++j) img.at(Y, X, j) = 0;
          }
      }
    cx += 4 * px;
  }
  return cx - x;
}

/// A compact label for a scale value: 3 significant digits, fixed or exponent notation.
inline std::string scale_label(double v) {
  char buf[32];
  const double a = std::abs(v);
  if (v == 0 || (a >= 1e-2 && a < 1e4)) std::snprintf(buf, sizeof buf, "%.3g", v);
  else std::snprintf(buf, sizeof buf, "%.1e", v);
  return buf;
}

/// `colorize` with the scale bar's values written beside it (hi at the top, lo at the bottom and
/// the middle value), so that the picture reads without a caption. `px`: font pixel size.
inline Image8 colorize_labeled(const std::vector<float>& map, int width, int height, double lo, double hi, int bar,
                               int px) {
  const Image8 core = colorize(map, width, height, lo, hi, bar);
  const std::string labels[3] = {scale_label(hi), scale_label(0.5 * (lo + hi)), scale_label(lo)};
  size_t longest = 0;
  for (const auto& l : labels) longest = std::max(longest, l.size());
  Image8 out;
  out.width = core.width + 2 * px + int(longest) * 4 * px;
  out.height = std::max(core.height, 5 * px * 3 + 4);
  out.channels = 3;
  out.pixels.assign(size_t(out.width) * size_t(out.height) * 3, 255);
  for (int y = 0; y < core.height; ++y)
    std::copy(core.pixels.begin() + long(size_t(y) * size_t(core.width) * 3),
              core.pixels.begin() + long(size_t(y + 1) * size_t(core.width) * 3),
              out.pixels.begin() + long(size_t(y) * size_t(out.width) * 3));
  const int x = core.width + 2 * px, h = 5 * px;
  draw_number(out, x, 0, labels[0], px);
  draw_number(out, x, std::max(0, core.height / 2 - h / 2), labels[1], px);
  draw_number(out, x, std::max(0, core.height - h), labels[2], px);
  return out;
}

}  // namespace eval
}  // namespace coprou
