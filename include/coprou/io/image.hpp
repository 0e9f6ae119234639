// 8-bit image files through Debian's stb (libstb-dev). To stay header-only, stb is compiled
// here with static linkage (STB_IMAGE_STATIC / STB_IMAGE_WRITE_STATIC), so every translation unit that
// includes this header has its own private copy and no symbols clash with a user's own stb.
#pragma once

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

/// Reads a PNG or JPEG, converted to `channels` channels (3 = RGB).
inline Image8 read_image(const std::string& path, int channels = 3) {
  const std::vector<char> bytes = read_file_bytes(path);
  Image8 img;
  int n = 0;
  unsigned char* data = stbi_load_from_memory(reinterpret_cast<const unsigned char*>(bytes.data()),
                                              static_cast<int>(bytes.size()), &img.width, &img.height, &n, channels);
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

}  // namespace coprou
