// safetensors files: an 8-byte little-endian header length N, N bytes of JSON
// {"name": {"dtype": "F32", "shape": [...], "data_offsets": [begin, end]}, ..., "__metadata__": {...}}
// (offsets relative to the first data byte, end exclusive), then the raw little-endian data.
// Read: F32, F64, F16, BF16 (widened) and I64. Write: F32, F64, I64.
// Validation on read: N ≤ 100 MB and 8 + N ≤ file size, the JSON is an object of well-formed
// entries, every data_offsets range lies inside the data, matches dtype × shape, and no two overlap.
// Every error is one line naming the file and (where there is one) the tensor.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"

namespace coprou {

enum class StDtype { F32, F64, F16, BF16, I64 };

inline const char* st_dtype_name(StDtype d) {
  switch (d) {
    case StDtype::F32: return "F32";
    case StDtype::F64: return "F64";
    case StDtype::F16: return "F16";
    case StDtype::BF16: return "BF16";
    case StDtype::I64: return "I64";
  }
  return "?";
}
inline size_t st_dtype_size(StDtype d) {
  return d == StDtype::F64 || d == StDtype::I64 ? 8 : d == StDtype::F32 ? 4 : 2;
}

namespace detail {
// IEEE binary16 → float (exact).
inline float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16, exp = (h >> 10) & 0x1f, mant = h & 0x3ffu;
  uint32_t bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal: mant · 2^-24
      float f = std::ldexp(float(mant), -24);
      return (h & 0x8000u) ? -f : f;
    }
  } else if (exp == 31) {
    bits = sign | 0x7f800000u | (mant << 13);
  } else {
    bits = sign | ((exp + 112) << 23) | (mant << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}
inline float bf16_to_float(uint16_t h) {
  const uint32_t bits = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}
}  // namespace detail

/// One tensor of a loaded file: a view into the file's bytes.
struct StTensorInfo {
  std::string name;
  StDtype dtype = StDtype::F32;
  std::vector<int64_t> shape;
  size_t begin = 0, end = 0;  // absolute byte offsets in the file
  int64_t numel() const {
    int64_t n = 1;
    for (int64_t s : shape) n *= s;
    return n;
  }
};

class SafeTensorsFile {
 public:
  std::string path;
  std::vector<StTensorInfo> tensors;  // in header order
  std::map<std::string, std::string> metadata;

  const StTensorInfo* find(const std::string& name) const {
    auto it = index_.find(name);
    return it == index_.end() ? nullptr : &tensors[it->second];
  }
  const StTensorInfo& get(const std::string& name) const {
    const StTensorInfo* t = find(name);
    if (!t) fail(path, ": tensor '", name, "' is missing");
    return *t;
  }

  /// Floating-point values (any float dtype) converted to T; I64 is rejected.
  template <typename T>
  void copy_values(const StTensorInfo& t, T* out) const {
    const char* p = bytes_.data() + t.begin;
    const int64_t n = t.numel();
    switch (t.dtype) {
      case StDtype::F32:
        for (int64_t i = 0; i < n; ++i) {
          float v;
          std::memcpy(&v, p + 4 * i, 4);
          out[i] = static_cast<T>(v);
        }
        return;
      case StDtype::F64:
        for (int64_t i = 0; i < n; ++i) {
          double v;
          std::memcpy(&v, p + 8 * i, 8);
          out[i] = static_cast<T>(v);
        }
        return;
      case StDtype::F16:
      case StDtype::BF16:
        for (int64_t i = 0; i < n; ++i) {
          uint16_t h;
          std::memcpy(&h, p + 2 * i, 2);
          out[i] = static_cast<T>(t.dtype == StDtype::F16 ? detail::half_to_float(h) : detail::bf16_to_float(h));
        }
        return;
      case StDtype::I64:
        fail(path, ": tensor '", t.name, "' is I64, expected a floating-point tensor");
    }
  }
  std::vector<int64_t> int_values(const StTensorInfo& t) const {
    if (t.dtype != StDtype::I64) fail(path, ": tensor '", t.name, "' is ", st_dtype_name(t.dtype), ", expected I64");
    std::vector<int64_t> v(static_cast<size_t>(t.numel()));
    if (!v.empty()) std::memcpy(v.data(), bytes_.data() + t.begin, v.size() * 8);
    return v;
  }

  /// Parses the bytes of a file held in memory; `path` (the file) starts every message.
  static SafeTensorsFile from_bytes(std::vector<char> bytes, const std::string& path) {
    SafeTensorsFile f;
    f.path = path;
    f.bytes_ = std::move(bytes);
    f.parse();
    return f;
  }
  static SafeTensorsFile read(const std::string& path) { return from_bytes(read_file_bytes(path), path); }

 private:
  std::vector<char> bytes_;
  std::map<std::string, size_t> index_;

  void parse() {
    using json = nlohmann::ordered_json;  // keeps the header order (state_dict order)
    if (bytes_.size() < 8) fail(path, ": not a safetensors file (", bytes_.size(), " bytes, no header length)");
    uint64_t n = 0;
    for (int i = 0; i < 8; ++i) n |= uint64_t(static_cast<unsigned char>(bytes_[i])) << (8 * i);
    if (n > 100000000ull) fail(path, ": safetensors header length ", n, " exceeds 100 MB");
    if (8 + n > bytes_.size())
      fail(path, ": safetensors header length ", n, " runs past the end of the file (", bytes_.size(), " bytes)");
    json header;
    try {
      header = json::parse(bytes_.begin() + 8, bytes_.begin() + 8 + static_cast<std::ptrdiff_t>(n));
    } catch (const json::exception& e) {
      fail(path, ": safetensors header is not valid JSON (", e.what(), ")");
    }
    if (!header.is_object()) fail(path, ": safetensors header is not a JSON object");
    const size_t data_start = 8 + n, data_size = bytes_.size() - data_start;
    for (auto it = header.begin(); it != header.end(); ++it) {
      const std::string& name = it.key();
      const json& e = it.value();
      if (name == "__metadata__") {
        if (!e.is_object()) fail(path, ": __metadata__ is not an object");
        for (auto m = e.begin(); m != e.end(); ++m) {
          if (!m.value().is_string()) fail(path, ": __metadata__ entry '", m.key(), "' is not a string");
          metadata[m.key()] = m.value().get<std::string>();
        }
        continue;
      }
      if (!e.is_object() || !e.contains("dtype") || !e.contains("shape") || !e.contains("data_offsets"))
        fail(path, ": tensor '", name, "': entry needs dtype, shape and data_offsets");
      StTensorInfo t;
      t.name = name;
      if (!e["dtype"].is_string()) fail(path, ": tensor '", name, "': dtype is not a string");
      const std::string d = e["dtype"].get<std::string>();
      if (d == "F32") t.dtype = StDtype::F32;
      else if (d == "F64") t.dtype = StDtype::F64;
      else if (d == "F16") t.dtype = StDtype::F16;
      else if (d == "BF16") t.dtype = StDtype::BF16;
      else if (d == "I64") t.dtype = StDtype::I64;
      else fail(path, ": tensor '", name, "': unsupported dtype '", d, "' (need F32, F64, F16, BF16 or I64)");
      if (!e["shape"].is_array()) fail(path, ": tensor '", name, "': shape is not an array");
      uint64_t numel = 1;
      for (const json& s : e["shape"]) {
        if (!s.is_number_unsigned()) fail(path, ": tensor '", name, "': shape entries must be non-negative integers");
        const uint64_t v = s.get<uint64_t>();
        // numel ≤ 2^60, so numel × the dtype's size (≤ 8) below cannot wrap round
        if (v != 0 && numel > (uint64_t(1) << 60) / v) fail(path, ": tensor '", name, "': shape is too large");
        numel *= v;
        t.shape.push_back(static_cast<int64_t>(v));
      }
      const json& off = e["data_offsets"];
      if (!off.is_array() || off.size() != 2 || !off[0].is_number_unsigned() || !off[1].is_number_unsigned())
        fail(path, ": tensor '", name, "': data_offsets must be two non-negative integers");
      const uint64_t b = off[0].get<uint64_t>(), en = off[1].get<uint64_t>();
      if (b > en || en > data_size)
        fail(path, ": tensor '", name, "': data_offsets [", b, ",", en, "] lie outside the data (", data_size, " bytes)");
      if (en - b != numel * st_dtype_size(t.dtype))
        fail(path, ": tensor '", name, "': data_offsets span ", en - b, " bytes but ", d, " ",
             shape_str(t.shape), " needs ", numel * st_dtype_size(t.dtype));
      t.begin = data_start + b;
      t.end = data_start + en;
      index_[name] = tensors.size();
      tensors.push_back(std::move(t));
    }
    std::vector<const StTensorInfo*> by_start;
    for (const auto& t : tensors) by_start.push_back(&t);
    std::sort(by_start.begin(), by_start.end(), [](const StTensorInfo* a, const StTensorInfo* b) {
      return a->begin != b->begin ? a->begin < b->begin : a->end < b->end;
    });
    for (size_t i = 1; i < by_start.size(); ++i)
      if (by_start[i]->begin < by_start[i - 1]->end)
        fail(path, ": tensors '", by_start[i - 1]->name, "' and '", by_start[i]->name, "' overlap in the data");
  }

 public:
  static std::string shape_str(const std::vector<int64_t>& s) {
    std::string out = "[";
    for (size_t i = 0; i < s.size(); ++i) out += (i ? "," : "") + std::to_string(s[i]);
    return out + "]";
  }
};

inline SafeTensorsFile read_safetensors(const std::string& path) { return SafeTensorsFile::read(path); }

/// One tensor to write: its dtype (F32, F64 or I64) and values (floats as double, or ints).
struct StTensorOut {
  std::string name;
  StDtype dtype = StDtype::F32;
  std::vector<int64_t> shape;
  std::vector<double> values;  // F32 / F64
  std::vector<int64_t> ints;   // I64
};

/// Writes atomically. The header lists the tensors in the given order; the data holds the 8-byte
/// dtypes first, then F32, so every tensor is naturally aligned (header padded to 8 bytes).
inline void write_safetensors(const std::string& path, const std::vector<StTensorOut>& tensors,
                              const std::map<std::string, std::string>& metadata = {}) {
  using nlohmann::ordered_json;
  std::vector<size_t> begin(tensors.size()), bytes(tensors.size());
  size_t offset = 0;
  for (int pass = 0; pass < 2; ++pass)
    for (size_t i = 0; i < tensors.size(); ++i) {
      const StTensorOut& t = tensors[i];
      check(t.dtype == StDtype::F32 || t.dtype == StDtype::F64 || t.dtype == StDtype::I64, path,
            ": tensor '", t.name, "': can only write F32, F64 or I64");
      if ((st_dtype_size(t.dtype) == 8) != (pass == 0)) continue;
      int64_t n = 1;
      for (int64_t s : t.shape) n *= s;
      const size_t have = t.dtype == StDtype::I64 ? t.ints.size() : t.values.size();
      check(static_cast<int64_t>(have) == n, path, ": tensor '", t.name, "' has ", have, " values for shape ",
            SafeTensorsFile::shape_str(t.shape));
      begin[i] = offset;
      bytes[i] = static_cast<size_t>(n) * st_dtype_size(t.dtype);
      offset += bytes[i];
    }
  ordered_json header = ordered_json::object();
  if (!metadata.empty()) {
    ordered_json m = ordered_json::object();
    for (const auto& kv : metadata) m[kv.first] = kv.second;
    header["__metadata__"] = m;
  }
  for (size_t i = 0; i < tensors.size(); ++i) {
    check(header.find(tensors[i].name) == header.end(), path, ": tensor '", tensors[i].name, "' appears twice");
    header[tensors[i].name] = {{"dtype", st_dtype_name(tensors[i].dtype)},
                               {"shape", tensors[i].shape},
                               {"data_offsets", {begin[i], begin[i] + bytes[i]}}};
  }
  std::string h = header.dump();
  h.append((8 - h.size() % 8) % 8, ' ');
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[i] = static_cast<char>((uint64_t(h.size()) >> (8 * i)) & 0xff);
  out += h;
  const size_t data_start = out.size();
  out.resize(data_start + offset);
  for (size_t i = 0; i < tensors.size(); ++i) {
    char* p = &out[data_start + begin[i]];
    const StTensorOut& t = tensors[i];
    if (t.dtype == StDtype::I64) {
      if (!t.ints.empty()) std::memcpy(p, t.ints.data(), bytes[i]);
    } else if (t.dtype == StDtype::F64) {
      if (!t.values.empty()) std::memcpy(p, t.values.data(), bytes[i]);
    } else {
      for (size_t k = 0; k < t.values.size(); ++k) {
        const float v = static_cast<float>(t.values[k]);
        std::memcpy(p + 4 * k, &v, 4);
      }
    }
  }
  write_file_atomic(path, out);
}

}  // namespace coprou
