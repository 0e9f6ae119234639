// NumPy .npy files, format 1.0/2.0/3.0, little-endian float32 (`<f4`) and float64 (`<f8`) in
// C order; uint8 (`|u1`, `|b1`) and int64 (`<i8`) are read too (masks, counters). Anything else (Fortran order, other dtypes, big-endian, truncated data, a malformed
// header) is a coprou::Error that names the file and what is wrong.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/io/file.hpp"

namespace coprou {

/// A loaded array: its shape and its values widened to double (float32 → double is exact).
struct NpyArray {
  std::vector<int64_t> shape;
  std::vector<double> values;
  bool was_float32 = false;
  int64_t size() const {
    int64_t n = 1;
    for (int64_t s : shape) n *= s;
    return n;
  }
};

namespace detail {

inline std::string npy_header_value(const std::string& header, const std::string& key, const std::string& path) {
  const std::string quoted = "'" + key + "'";
  size_t pos = header.find(quoted);
  if (pos == std::string::npos) fail(path, ": .npy header has no '", key, "' key");
  pos = header.find(':', pos + quoted.size());
  if (pos == std::string::npos) fail(path, ": .npy header is malformed near '", key, "'");
  ++pos;
  while (pos < header.size() && header[pos] == ' ') ++pos;
  size_t end = pos;
  if (pos < header.size() && header[pos] == '(') {
    end = header.find(')', pos);
    if (end == std::string::npos) fail(path, ": .npy header has an unterminated shape tuple");
    return header.substr(pos, end - pos + 1);
  }
  if (pos < header.size() && header[pos] == '\'') {
    end = header.find('\'', pos + 1);
    if (end == std::string::npos) fail(path, ": .npy header has an unterminated string");
    return header.substr(pos + 1, end - pos - 1);
  }
  while (end < header.size() && header[end] != ',' && header[end] != '}') ++end;
  std::string v = header.substr(pos, end - pos);
  while (!v.empty() && v.back() == ' ') v.pop_back();
  return v;
}

inline std::vector<int64_t> parse_shape_tuple(const std::string& tuple, const std::string& path) {
  std::vector<int64_t> shape;
  std::string inner = tuple.substr(1, tuple.size() - 2);
  size_t i = 0;
  while (i < inner.size()) {
    while (i < inner.size() && (inner[i] == ' ' || inner[i] == ',')) ++i;
    if (i >= inner.size()) break;
    size_t j = i;
    while (j < inner.size() && inner[j] >= '0' && inner[j] <= '9') ++j;
    if (j == i) fail(path, ": .npy shape ", tuple, " is not a tuple of non-negative integers");
    if (j - i > 18) fail(path, ": .npy shape ", tuple, " has a dimension too large to be real");
    shape.push_back(std::stoll(inner.substr(i, j - i)));
    i = j;
  }
  return shape;
}

}  // namespace detail

/// Parses the bytes of a .npy file held in memory; `path` (the file) starts every message.
inline NpyArray parse_npy(const char* data, size_t size, const std::string& path) {
  static const char magic[] = "\x93NUMPY";
  if (size < 10 || std::memcmp(data, magic, 6) != 0) fail(path, ": not a .npy file (bad magic string)");
  const int major = static_cast<unsigned char>(data[6]);
  size_t header_len = 0, offset = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(data[8]) | (static_cast<unsigned char>(data[9]) << 8);
    offset = 10;
  } else if (major == 2 || major == 3) {
    if (size < 12) fail(path, ": truncated .npy header");
    header_len = 0;
    for (int i = 0; i < 4; ++i) header_len |= size_t(static_cast<unsigned char>(data[8 + i])) << (8 * i);
    offset = 12;
  } else {
    fail(path, ": unsupported .npy format version ", major);
  }
  if (offset + header_len > size) fail(path, ": truncated .npy header");
  const std::string header(data + offset, header_len);
  const std::string descr = detail::npy_header_value(header, "descr", path);
  const std::string order = detail::npy_header_value(header, "fortran_order", path);
  const std::string shape_str = detail::npy_header_value(header, "shape", path);
  if (order != "False") fail(path, ": Fortran-order .npy files are not supported (need C order)");
  size_t item = 0;
  NpyArray arr;
  enum { f8, f4, u1, i8 } kind;
  if (descr == "<f8") {
    item = 8, kind = f8;
  } else if (descr == "<f4") {
    item = 4, kind = f4;
    arr.was_float32 = true;
  } else if (descr == "|u1" || descr == "|b1") {
    item = 1, kind = u1;
  } else if (descr == "<i8") {
    item = 8, kind = i8;
  } else {
    fail(path, ": unsupported .npy dtype '", descr,
         "' (need little-endian float32 '<f4', float64 '<f8', int64 '<i8' or uint8 '|u1')");
  }
  if (shape_str.size() < 2 || shape_str.front() != '(') fail(path, ": .npy shape is not a tuple");
  arr.shape = detail::parse_shape_tuple(shape_str, path);
  const size_t data_offset = offset + header_len, data_bytes = size - data_offset;
  // The product of the non-zero dimensions, checked before each product so that an absurd shape
  // cannot overflow and wrap round to the file's size, nor overflow NpyArray::size() or a tensor's
  // size when a zero dimension makes the element count 0 (found by fuzz_npy).
  const uint64_t limit = uint64_t(std::numeric_limits<int64_t>::max()) / item;
  uint64_t nonzero = 1;
  bool empty = false;
  for (int64_t s : arr.shape) {
    if (s == 0) {
      empty = true;
      continue;
    }
    if (nonzero > limit / static_cast<uint64_t>(s))
      fail(path, ": .npy shape ", shape_string(arr.shape), " of ", descr, " is too large to be real");
    nonzero *= static_cast<uint64_t>(s);
  }
  const size_t n = empty ? 0 : static_cast<size_t>(nonzero);
  if (data_bytes != n * item)
    fail(path, ": .npy data size ", data_bytes, " bytes does not match shape ", shape_string(arr.shape), " of ", descr,
         " (", n * item, " bytes)");
  arr.values.resize(static_cast<size_t>(n));
  const char* p = data + data_offset;
  for (size_t i = 0; i < n; ++i) {
    if (kind == f8) {
      double v;
      std::memcpy(&v, p + 8 * i, 8);
      arr.values[i] = v;
    } else if (kind == f4) {
      float v;
      std::memcpy(&v, p + 4 * i, 4);
      arr.values[i] = v;
    } else if (kind == u1) {
      arr.values[i] = static_cast<unsigned char>(p[i]);
    } else {
      int64_t v;
      std::memcpy(&v, p + 8 * i, 8);
      arr.values[i] = static_cast<double>(v);
    }
  }
  return arr;
}

inline NpyArray read_npy(const std::string& path) {
  const std::vector<char> bytes = read_file_bytes(path);
  return parse_npy(bytes.data(), bytes.size(), path);
}

/// Converts to a tensor of a fixed rank; `expected` (-1 = any) is checked, naming `path`.
template <typename T, int Rank>
Tensor<T, Rank> npy_to_tensor(const NpyArray& arr, const std::string& path, std::array<Index, Rank> expected = {}) {
  if (arr.shape.size() != static_cast<size_t>(Rank))
    fail(path, ": expected a ", Rank, "-D array, got shape ", shape_string(arr.shape));
  std::array<Index, Rank> dims;
  for (int i = 0; i < Rank; ++i) {
    dims[i] = arr.shape[i];
    if (expected[i] > 0 && dims[i] != expected[i])
      fail(path, ": expected shape ", shape_string(expected), ", got ", shape_string(arr.shape));
  }
  Tensor<T, Rank> t(dims);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = static_cast<T>(arr.values[i]);
  return t;
}

template <typename T, int Rank>
Tensor<T, Rank> read_npy_tensor(const std::string& path, std::array<Index, Rank> expected = {}) {
  return npy_to_tensor<T, Rank>(read_npy(path), path, expected);
}

/// Writes `data` (C order) with the given shape as `<f4` (float) or `<f8` (double), atomically.
template <typename T>
void write_npy(const std::string& path, const T* data, const std::vector<int64_t>& shape) {
  static_assert(std::is_same<T, float>::value || std::is_same<T, double>::value, "write_npy writes float32 or float64");
  std::string header = "{'descr': '";
  header += std::is_same<T, float>::value ? "<f4" : "<f8";
  header += "', 'fortran_order': False, 'shape': (";
  int64_t n = 1;
  for (size_t i = 0; i < shape.size(); ++i) {
    header += std::to_string(shape[i]);
    if (shape.size() == 1 || i + 1 < shape.size()) header += ",";
    if (i + 1 < shape.size()) header += " ";
    n *= shape[i];
  }
  header += "), }";
  const size_t unpadded = 10 + header.size() + 1;
  header.append((64 - unpadded % 64) % 64, ' ');
  header += '\n';
  std::string out("\x93NUMPY\x01\x00", 8);
  out += static_cast<char>(header.size() & 0xff);
  out += static_cast<char>((header.size() >> 8) & 0xff);
  out += header;
  out.append(reinterpret_cast<const char*>(data), static_cast<size_t>(n) * sizeof(T));
  write_file_atomic(path, out);
}

template <typename T, int Rank>
void write_npy(const std::string& path, const Tensor<T, Rank>& t) {
  write_npy(path, t.data(), shape_of(t));
}

}  // namespace coprou
