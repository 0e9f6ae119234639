// 8-bit image files through Debian's stb (libstb-dev). To stay header-only, stb is compiled
// here with static linkage (STB_IMAGE_STATIC / STB_IMAGE_WRITE_STATIC), so every translation unit that
// includes this header has its own private copy and no symbols clash with a user's own stb.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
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
// stb asserts on what corrupt input can reach (a JPEG Huffman code that its table does not match,
// found by fuzz_image), so a debug build would abort where a release build goes on to stb's own
// error checks; off in every build, a corrupt file is refused the same way.
#define STBI_ASSERT(x) ((void)0)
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

namespace detail {
inline uint32_t image_be32(const unsigned char* u) {
  return (uint32_t(u[0]) << 24) | (uint32_t(u[1]) << 16) | (uint32_t(u[2]) << 8) | u[3];
}

/// Walks the chunks of a PNG (PNG §5.3: length, type, data, CRC) as far as they lie inside the file
/// and refuses two IDAT chunks that stb 2.27 mishandles (found by fuzz_png16 and fuzz_image): an
/// empty one (stb copies it from a null buffer) and one longer than the rest of the file (stb
/// allocates its claimed length, up to 2 GiB, before it reads the data). The rest is stb's to report.
inline void check_png_chunks(const unsigned char* u, size_t size, const std::string& name) {
  for (size_t pos = 8; pos + 8 <= size;) {
    const uint32_t length = image_be32(u + pos);
    const bool past_end = length > size - pos - 8;  // the data; a missing CRC is stb's to report
    if (std::equal(u + pos + 4, u + pos + 8, "IDAT")) {
      if (length == 0) fail(name, ": PNG with an empty IDAT chunk (at byte ", pos, "), refused before decoding");
      if (past_end)
        fail(name, ": PNG IDAT chunk at byte ", pos, " claims ", length, " bytes, more than the ", size - pos - 8,
             " left in the file, refused before decoding");
    }
    if (std::equal(u + pos + 4, u + pos + 8, "IEND") || past_end || size - pos - 8 - length < 4) return;
    pos += 12 + size_t(length);
  }
}

/// Walks the marker segments of a JPEG (ITU T.81 §B.1: 0xFF, a marker, a 16-bit length counting
/// itself; after SOS the entropy-coded data up to the next marker) the way stb 2.27 finds them,
/// and refuses a Huffman table (DHT) whose 16 code counts add up to more than its 256 symbols or
/// that runs past its segment or the file: stb would write past its tables (CVE-2021-28021, found by
/// fuzz_image). It also refuses a scan that uses a Huffman or quantization table no earlier DHT or
/// DQT defined: stb would decode with whatever its uninitialised tables held (found by fuzz_image:
/// the result, and a debug build's assertions, depended on the inputs decoded before). The rest is
/// stb's to report.
inline void check_jpeg_segments(const unsigned char* u, size_t size, const std::string& name) {
  bool dc_defined[4] = {}, ac_defined[4] = {}, quant_defined[4] = {}, progressive = false;
  std::vector<std::pair<unsigned, unsigned>> frame_quant;  // (component id, quantization table) of the SOF
  size_t pos = 2;  // after SOI
  while (pos + 1 < size) {
    if (u[pos] != 0xff) {  // stb skips anything between segments
      ++pos;
      continue;
    }
    size_t at = pos + 1;
    while (at < size && u[at] == 0xff) ++at;  // fill bytes
    if (at >= size) return;
    const unsigned marker = u[at];
    pos = at + 1;
    if (marker == 0xd9) return;                                                  // EOI
    if (marker == 0x00 || marker == 0x01 || (marker >= 0xd0 && marker <= 0xd8)) continue;  // no length
    if (pos + 2 > size) return;
    const size_t end = pos + ((size_t(u[pos]) << 8) | u[pos + 1]);
    if (marker == 0xc4 && end > size)  // stb would still read the tables that are there
      fail(name, ": JPEG Huffman tables at byte ", pos, " run past the end of the file, refused before decoding");
    if (end > size) return;
    if (marker == 0xc4)
      for (size_t table = pos + 2; table < end;) {
        if (table + 17 > end)
          fail(name, ": JPEG Huffman table at byte ", table, " runs past its segment, refused before decoding");
        size_t codes = 0;
        for (int i = 1; i <= 16; ++i) codes += u[table + i];
        if (codes > 256 || table + 17 + codes > end)
          fail(name, ": JPEG Huffman table at byte ", table, " has ", codes, " codes",
               codes > 256 ? ", more than 256" : " that run past its segment", ", refused before decoding");
        if ((u[table] & 15) < 4) ((u[table] >> 4) == 0 ? dc_defined : ac_defined)[u[table] & 15] = true;
        table += 17 + codes;
      }
    if (marker == 0xdb)  // DQT: Pq/Tq, then 64 values of 1 or 2 bytes
      for (size_t table = pos + 2; table < end; table += 1 + 64 * ((u[table] >> 4) ? 2 : 1))
        if ((u[table] & 15) < 4) quant_defined[u[table] & 15] = true;
    if ((marker == 0xc0 || marker == 0xc1 || marker == 0xc2) && pos + 8 <= end) {  // the SOFs stb decodes
      progressive = marker == 0xc2;
      frame_quant.clear();
      for (size_t c = pos + 8; c + 3 <= end && frame_quant.size() < u[pos + 7]; c += 3) frame_quant.push_back({u[c], u[c + 2]});
    }
    if (marker == 0xda && pos + 3 <= end) {  // SOS: Ns, Ns × (Cs, Td/Ta), Ss, Se, Ah/Al
      const size_t ns = u[pos + 2], params = pos + 3 + 2 * ns;
      if (params + 3 > end) return;
      const bool dc = !progressive || (u[params] == 0 && (u[params + 2] >> 4) == 0);  // first DC scan
      const bool ac = !progressive || u[params] > 0;
      auto undefined = [&](const char* what, unsigned table) {
        fail(name, ": JPEG scan at byte ", pos, " uses ", what, " table ", table, ", which no earlier ",
             what[0] == 'q' ? "DQT" : "DHT", " defines, refused before decoding");
      };
      for (size_t i = 0; i < ns; ++i) {
        const unsigned id = u[pos + 3 + 2 * i], td = u[pos + 4 + 2 * i] >> 4, ta = u[pos + 4 + 2 * i] & 15;
        if (dc && td < 4 && !dc_defined[td]) undefined("DC Huffman", td);
        if (ac && ta < 4 && !ac_defined[ta]) undefined("AC Huffman", ta);
        for (const auto& [component, tq] : frame_quant)
          if (component == id && tq < 4 && !quant_defined[tq]) undefined("quantization", tq);
      }
    }
    pos = end;
    if (marker == 0xda)  // the entropy-coded data: up to a 0xFF that is neither stuffing (0xFF00) nor RSTn
      while (pos + 1 < size &&
             !(u[pos] == 0xff && u[pos + 1] != 0x00 && u[pos + 1] != 0xff && (u[pos + 1] < 0xd0 || u[pos + 1] > 0xd7)))
        ++pos;
  }
}

/// The checks before stb decodes anything: the bytes must start with the PNG or JPEG signature
/// (stb is compiled with those two formats only) and the size in the header must be within
/// kMaxImageSide and kMaxImagePixels. Returns the size and channel count stb reads from the
/// header. `name` (the file) starts every message. The PNG chunks and JPEG segments are walked
/// for what stb 2.27 itself mishandles (check_png_chunks, check_jpeg_segments).
inline void checked_image_info(const unsigned char* u, size_t size, const std::string& name, int& w, int& h, int& n) {
  if (size == 0) fail(name, ": empty file, not an image");
  if (size > size_t(1) << 30) fail(name, ": ", size, " bytes, too large for an image file");
  static const unsigned char png_magic[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  const bool png = size >= 8 && std::equal(png_magic, png_magic + 8, u);
  const bool jpeg = size >= 3 && u[0] == 0xff && u[1] == 0xd8 && u[2] == 0xff;
  if (!png && !jpeg) fail(name, ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
  auto check_size = [&](int64_t width, int64_t height) {
    if (width > kMaxImageSide || height > kMaxImageSide || width * height > kMaxImagePixels)
      fail(name, ": the image is ", width, "x", height, ", beyond the ", kMaxImageSide, " px a side and ",
           kMaxImagePixels, " pixels coprou reads");
  };
  if (png && size >= 24 && std::equal(u + 12, u + 16, "IHDR"))  // the size, before stb reads it
    check_size(image_be32(u + 16), image_be32(u + 20));
  if (png) check_png_chunks(u, size, name);
  if (jpeg) check_jpeg_segments(u, size, name);
  if (!stbi_info_from_memory(u, static_cast<int>(size), &w, &h, &n))
    fail(name, ": cannot decode image (", stbi_failure_reason(), ")");
  check_size(w, h);
}
}  // namespace detail

/// Decodes a PNG or JPEG held in memory, converted to `channels` channels (1 to 4; 3 = RGB),
/// after the checks of detail::checked_image_info. `name` (the file) starts every message.
inline Image8 decode_image(const unsigned char* bytes, size_t size, const std::string& name, int channels = 3) {
  check(channels >= 1 && channels <= 4, name, ": cannot convert an image to ", channels, " channels");
  int w = 0, h = 0, n = 0;
  detail::checked_image_info(bytes, size, name, w, h, n);
  Image8 img;
  unsigned char* data = stbi_load_from_memory(bytes, static_cast<int>(size), &img.width, &img.height, &n, channels);
  if (!data) fail(name, ": cannot decode image (", stbi_failure_reason(), ")");
  img.channels = channels;
  img.pixels.assign(data, data + static_cast<size_t>(img.width) * img.height * channels);
  stbi_image_free(data);
  return img;
}

/// Reads a PNG or JPEG file (decode_image on its bytes).
inline Image8 read_image(const std::string& path, int channels = 3) {
  const std::vector<char> bytes = read_file_bytes(path);
  return decode_image(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), path, channels);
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
