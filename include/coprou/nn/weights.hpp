// Weights of any module with a visitor ↔ safetensors files, under PyTorch state_dict names.
// Loading: every parameter and buffer must be present with its exact shape (a one-line error
// names the file and the tensor otherwise); `num_batches_tracked` counters are read when present
// (I64, shape []) and left unchanged when absent (older checkpoints). Tensors the module does not
// have are an error, except the unused ImageNet classifier `encoder.encoder.fc.*`
// (and anything when `allow_unused`).
#pragma once

#include <set>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/safetensors.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

struct LoadOptions {
  bool allow_unused = false;
  std::string ignore_prefix = "encoder.encoder.fc.";
};

template <typename T, typename Module>
void load_weights(Module& module, const SafeTensorsFile& file, const LoadOptions& opts = {}) {
  std::set<std::string> used;
  module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
    const StTensorInfo* t = file.find(r.name);
    if (r.kind == ParamKind::counter) {
      if (!t) return;
      used.insert(r.name);
      if (t->numel() != 1)
        fail(file.path, ": tensor '", r.name, "' has shape ", SafeTensorsFile::shape_str(t->shape),
             ", expected []");
      *r.count = file.int_values(*t)[0];
      return;
    }
    if (!t) fail(file.path, ": tensor '", r.name, "' is missing (expected shape ", SafeTensorsFile::shape_str(r.shape), ")");
    used.insert(r.name);
    if (t->shape != r.shape)
      fail(file.path, ": tensor '", r.name, "' has shape ", SafeTensorsFile::shape_str(t->shape), ", expected ",
           SafeTensorsFile::shape_str(r.shape));
    if (t->dtype == StDtype::I64)
      fail(file.path, ": tensor '", r.name, "' is I64, expected a floating-point tensor");
    file.copy_values(*t, r.value);
  }));
  if (opts.allow_unused) return;
  for (const auto& t : file.tensors) {
    if (used.count(t.name)) continue;
    if (!opts.ignore_prefix.empty() && t.name.rfind(opts.ignore_prefix, 0) == 0) continue;
    fail(file.path, ": unexpected tensor '", t.name, "' (not part of this network)");
  }
}

template <typename T, typename Module>
void load_weights(Module& module, const std::string& path, const LoadOptions& opts = {}) {
  load_weights<T>(module, read_safetensors(path), opts);
}

/// The width multiplier of a ResNet-18 encoder in a weights file (stem channels / 64).
inline double infer_resnet_width(const SafeTensorsFile& file, const std::string& prefix = "encoder.encoder.") {
  const StTensorInfo& t = file.get(prefix + "conv1.weight");
  if (t.shape.size() != 4) fail(file.path, ": tensor '", t.name, "' is not 4-D");
  return double(t.shape[0]) / 64.0;
}

/// The number of DepthNet output scales in a weights file (dispconvs decoder.decoder.10 … 13).
inline int infer_depthnet_scales(const SafeTensorsFile& file) {
  int n = 0;
  while (n < 4 && file.find("decoder.decoder." + std::to_string(10 + n) + ".conv.weight")) ++n;
  if (n == 0) fail(file.path, ": no DepthNet output conv 'decoder.decoder.10.conv.weight'");
  return n;
}

/// Writes parameters and buffers as `dtype` (F32 or F64) and counters as I64, in visit order.
template <typename T, typename Module>
void save_weights(Module& module, const std::string& path, StDtype dtype = StDtype::F32,
                  const std::map<std::string, std::string>& metadata = {{"format", "pt"}}) {
  check(dtype == StDtype::F32 || dtype == StDtype::F64, path, ": weights are written as F32 or F64");
  std::vector<StTensorOut> out;
  module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
    StTensorOut t;
    t.name = r.name;
    t.shape = r.shape;
    if (r.kind == ParamKind::counter) {
      t.dtype = StDtype::I64;
      t.ints = {*r.count};
    } else {
      t.dtype = dtype;
      t.values.assign(r.value, r.value + r.size);
    }
    out.push_back(std::move(t));
  }));
  write_safetensors(path, out, metadata);
}

}  // namespace nn
}  // namespace coprou
