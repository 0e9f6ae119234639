// 16-bit greyscale PNG files (KITTI-style depth maps: uint16, metres × 256), which stb's writer
// cannot produce. The encoder is small: signature, IHDR (bit depth 16, colour type 0), one IDAT
// holding a zlib stream of the filtered scanlines, IEND; each chunk closed by a CRC-32 of its
// type and data. Samples are big-endian (PNG §7.1). The zlib stream is stb's deflate
// (`stbi_zlib_compress`, compiled by image.hpp) or, on request, stored blocks with our own
// Adler-32 — a path with no compressor at all. Reading goes through stb's 16-bit loader.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"

namespace coprou {

/// Row-major 16-bit greyscale pixels.
struct Image16 {
  int width = 0, height = 0;
  std::vector<uint16_t> pixels;
  uint16_t& at(int y, int x) { return pixels[static_cast<size_t>(y) * width + x]; }
  uint16_t at(int y, int x) const { return pixels[static_cast<size_t>(y) * width + x]; }
};

namespace png16_detail {

/// CRC-32 (ISO-HDLC, reflected polynomial 0xEDB88320), table-driven, as PNG §5.5 specifies.
inline uint32_t crc32(const uint8_t* data, size_t n, uint32_t crc = 0) {
  static const auto table = [] {
    std::vector<uint32_t> t(256);
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  crc = ~crc;
  for (size_t i = 0; i < n; ++i) crc = table[(crc ^ data[i]) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

/// Adler-32 (RFC 1950): a = 1 + Σ bytes, b = Σ a, both mod 65521; result b·65536 + a.
inline uint32_t adler32(const uint8_t* data, size_t n) {
  uint32_t a = 1, b = 0;
  while (n > 0) {
    const size_t block = n < 5552 ? n : 5552;  // the largest run that cannot overflow 32 bits
    for (size_t i = 0; i < block; ++i) {
      a += data[i];
      b += a;
    }
    a %= 65521;
    b %= 65521;
    data += block;
    n -= block;
  }
  return (b << 16) | a;
}

inline void put_u32_be(std::vector<uint8_t>& out, uint32_t v) {
  for (int s = 24; s >= 0; s -= 8) out.push_back(static_cast<uint8_t>(v >> s));
}

/// A zlib stream of stored (uncompressed) deflate blocks of at most 65535 bytes each.
inline std::vector<uint8_t> zlib_stored(const std::vector<uint8_t>& raw) {
  std::vector<uint8_t> z{0x78, 0x01};  // CM 8, 32 K window, no preset dictionary; FCHECK: 0x7801 % 31 == 0
  size_t pos = 0;
  do {
    const size_t len = std::min<size_t>(65535, raw.size() - pos);
    const bool final_block = pos + len == raw.size();
    z.push_back(final_block ? 1 : 0);  // BFINAL, BTYPE = 00
    z.push_back(static_cast<uint8_t>(len & 0xFF));
    z.push_back(static_cast<uint8_t>(len >> 8));
    z.push_back(static_cast<uint8_t>(~len & 0xFF));
    z.push_back(static_cast<uint8_t>((~len >> 8) & 0xFF));
    z.insert(z.end(), raw.begin() + static_cast<std::ptrdiff_t>(pos), raw.begin() + static_cast<std::ptrdiff_t>(pos + len));
    pos += len;
  } while (pos < raw.size());
  put_u32_be(z, adler32(raw.data(), raw.size()));
  return z;
}

inline void put_chunk(std::vector<uint8_t>& out, const char type[4], const std::vector<uint8_t>& data) {
  put_u32_be(out, static_cast<uint32_t>(data.size()));
  const size_t type_at = out.size();
  out.insert(out.end(), type, type + 4);
  out.insert(out.end(), data.begin(), data.end());
  put_u32_be(out, crc32(out.data() + type_at, 4 + data.size()));
}

inline int paeth(int a, int b, int c) {
  const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
  return (pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c);
}

}  // namespace png16_detail

/// Encodes a 16-bit greyscale PNG in memory. Each row takes the filter (None, Sub, Up, Paeth)
/// with the smallest sum of |signed bytes| — the usual heuristic, and deterministic.
inline std::vector<uint8_t> encode_png16(const Image16& img, bool compress = true) {
  using namespace png16_detail;
  check(img.width > 0 && img.height > 0, "png16: cannot encode an empty image");
  check(img.pixels.size() == static_cast<size_t>(img.width) * img.height, "png16: pixel count does not match ",
        img.width, "x", img.height);
  const size_t stride = static_cast<size_t>(img.width) * 2;
  std::vector<uint8_t> raw_row(stride), prev_row(stride, 0), filtered((stride + 1) * img.height);
  std::vector<uint8_t> candidate(stride), best(stride);
  for (int y = 0; y < img.height; ++y) {
    for (int x = 0; x < img.width; ++x) {
      const uint16_t v = img.at(y, x);
      raw_row[2 * x] = static_cast<uint8_t>(v >> 8);
      raw_row[2 * x + 1] = static_cast<uint8_t>(v & 0xFF);
    }
    long best_cost = -1;
    int best_filter = 0;
    for (int f : {0, 1, 2, 4}) {
      long cost = 0;
      for (size_t i = 0; i < stride; ++i) {
        const int a = i >= 2 ? raw_row[i - 2] : 0, b = prev_row[i], c = i >= 2 ? prev_row[i - 2] : 0;
        const int pred = f == 0 ? 0 : f == 1 ? a : f == 2 ? b : paeth(a, b, c);
        candidate[i] = static_cast<uint8_t>(raw_row[i] - pred);
        cost += std::abs(static_cast<int8_t>(candidate[i]));
      }
      if (best_cost < 0 || cost < best_cost) {
        best_cost = cost;
        best_filter = f;
        best.swap(candidate);
      }
    }
    uint8_t* dst = &filtered[(stride + 1) * y];
    dst[0] = static_cast<uint8_t>(best_filter);
    std::copy(best.begin(), best.end(), dst + 1);
    prev_row.swap(raw_row);
  }
  std::vector<uint8_t> zlib;
  if (compress) {
    int len = 0;
    unsigned char* z = stbi_zlib_compress(filtered.data(), static_cast<int>(filtered.size()), &len, 8);
    check(z != nullptr, "png16: deflate failed");
    zlib.assign(z, z + len);
    STBIW_FREE(z);
  } else {
    zlib = zlib_stored(filtered);
  }
  std::vector<uint8_t> out{0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  std::vector<uint8_t> ihdr;
  put_u32_be(ihdr, static_cast<uint32_t>(img.width));
  put_u32_be(ihdr, static_cast<uint32_t>(img.height));
  ihdr.insert(ihdr.end(), {16, 0, 0, 0, 0});  // bit depth 16, greyscale, deflate, adaptive filters, no interlace
  put_chunk(out, "IHDR", ihdr);
  put_chunk(out, "IDAT", zlib);
  put_chunk(out, "IEND", {});
  return out;
}

/// Writes a 16-bit greyscale PNG atomically.
inline void write_png16(const std::string& path, const Image16& img, bool compress = true) {
  const std::vector<uint8_t> bytes = encode_png16(img, compress);
  write_file_atomic(path, bytes.data(), bytes.size());
}

/// Decodes a PNG as 16-bit greyscale through stb (8-bit files are widened by stb as v·257), after
/// the signature and size checks of read_image (detail::checked_image_info).
inline Image16 decode_png16(const uint8_t* bytes, size_t size, const std::string& name) {
  Image16 img;
  int channels = 0;
  detail::checked_image_info(bytes, size, name, img.width, img.height, channels);
  stbi_us* data = stbi_load_16_from_memory(bytes, static_cast<int>(size), &img.width, &img.height, &channels, 1);
  if (!data) fail(name, ": cannot decode 16-bit PNG (", stbi_failure_reason(), ")");
  img.pixels.assign(data, data + static_cast<size_t>(img.width) * img.height);
  stbi_image_free(data);
  return img;
}

inline Image16 read_png16(const std::string& path) {
  const std::vector<char> bytes = read_file_bytes(path);
  return decode_png16(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), path);
}

}  // namespace coprou
