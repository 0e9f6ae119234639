// 8-bit image files through Debian's stb (libstb-dev). To stay header-only, stb is compiled
// here with static linkage (STB_IMAGE_STATIC / STB_IMAGE_WRITE_STATIC), so every translation unit that
// includes this header has its own private copy and no symbols clash with a user's own stb.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"

#ifndef COPROU_STB_INCLUDED
#define COPROU_STB_INCLUDED
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wsign-compare"
#endif
#define STB_IMAGE_STATIC
#define STB_IMAGE_IMPLEMENTATION
#define STBI_ONLY_PNG
#define STBI_ONLY_JPEG
#define STBI_FAILURE_USERMSG
#define STBI_MAX_DIMENSIONS 16384  // stb's own limit too, behind the checks of read_image
#include <stb/stb_image.h>
#define STB_IMAGE_WRITE_STATIC
#define STB_IMAGE_WRITE_IMPLEMENTATION
#include <stb/stb_image_write.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#endif

namespace coprou {

/// Interleaved 8-bit pixels, row-major, `channels` values per pixel (HWC).
struct Image8 {
  int width = 0, height = 0, channels = 0;
  std::vector<uint8_t> pixels;
  uint8_t& at(int y, int x, int c) { return pixels[(static_cast<size_t>(y) * width + x) * channels + c]; }
  uint8_t at(int y, int x, int c) const { return pixels[(static_cast<size_t>(y) * width + x) * channels + c]; }
};

/// The largest image read_image decodes: 16384 px a side and 2^27 pixels (384 MiB as RGB).
constexpr int kMaxImageSide = 16384;
constexpr int64_t kMaxImagePixels = int64_t(1) << 27;

/// Reads a PNG or JPEG, converted to `channels` channels (3 = RGB). Before stb decodes anything,
/// the file must start with the PNG or JPEG signature (stb is compiled with those two formats
/// only) and its header's size must be within kMaxImageSide and kMaxImagePixels.
inline Image8 read_image(const std::string& path, int channels = 3) {
  const std::vector<char> bytes = read_file_bytes(path);
  if (bytes.empty()) fail(path, ": empty file, not an image");
  if (bytes.size() > size_t(1) << 30) fail(path, ": ", bytes.size(), " bytes, too large for an image file");
  const auto* u = reinterpret_cast<const unsigned char*>(bytes.data());
  static const unsigned char png_magic[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  const bool png = bytes.size() >= 8 && std::equal(png_magic, png_magic + 8, u);
  const bool jpeg = bytes.size() >= 3 && u[0] == 0xff && u[1] == 0xd8 && u[2] == 0xff;
  if (!png && !jpeg) fail(path, ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
  auto check_size = [&](int64_t w, int64_t h) {
    if (w > kMaxImageSide || h > kMaxImageSide || w * h > kMaxImagePixels)
      fail(path, ": the image is ", w, "x", h, ", beyond the ", kMaxImageSide, " px a side and ", kMaxImagePixels,
           " pixels coprou reads");
  };
  if (png && bytes.size() >= 24 && std::equal(u + 12, u + 16, "IHDR")) {  // the size, before stb reads it
    auto be32 = [&](size_t at) { return (int64_t(u[at]) << 24) | (u[at + 1] << 16) | (u[at + 2] << 8) | u[at + 3]; };
    check_size(be32(16), be32(20));
  }
  int w = 0, h = 0, n = 0;
  const int len = static_cast<int>(bytes.size());
  if (!stbi_info_from_memory(u, len, &w, &h, &n)) fail(path, ": cannot decode image (", stbi_failure_reason(), ")");
  check_size(w, h);
  Image8 img;
  unsigned char* data = stbi_load_from_memory(u, len, &img.width, &img.height, &n, channels);
  if (!data) fail(path, ": cannot decode image (", stbi_failure_reason(), ")");
  img.channels = channels;
  img.pixels.assign(data, data + static_cast<size_t>(img.width) * img.height * channels);
  stbi_image_free(data);
  return img;
}

namespace detail {
inline void append_to_vector(void* context, void* data, int size) {
  auto* v = static_cast<std::vector<char>*>(context);
  v->insert(v->end(), static_cast<char*>(data), static_cast<char*>(data) + size);
}
}  // namespace detail

/// Writes an 8-bit PNG (1, 3 or 4 channels) atomically.
inline void write_png(const std::string& path, const Image8& img) {
  check(img.width > 0 && img.height > 0 && img.channels >= 1 && img.channels <= 4, path,
        ": cannot write an empty image or one with ", img.channels, " channels");
  std::vector<char> out;
  if (!stbi_write_png_to_func(detail::append_to_vector, &out, img.width, img.height, img.channels,
                              img.pixels.data(), img.width * img.channels))
    fail(path, ": PNG encoding failed");
  write_file_atomic(path, out.data(), out.size());
}

/// Writes an 8-bit JPEG (1 or 3 channels, quality 1..100) atomically.
inline void write_jpeg(const std::string& path, const Image8& img, int quality = 90) {
  check(img.width > 0 && img.height > 0 && (img.channels == 1 || img.channels == 3), path,
        ": cannot write an empty image or one with ", img.channels, " channels as JPEG");
  check(quality >= 1 && quality <= 100, path, ": JPEG quality must be between 1 and 100 (got ", quality, ")");
  std::vector<char> out;
  if (!stbi_write_jpg_to_func(detail::append_to_vector, &out, img.width, img.height, img.channels, img.pixels.data(),
                              quality))
    fail(path, ": JPEG encoding failed");
  write_file_atomic(path, out.data(), out.size());
}

}  // namespace coprou
