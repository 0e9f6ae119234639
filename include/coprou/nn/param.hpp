// Parameters and the visitor. Every layer owns its values and gradients and exposes
// `visit(prefix, fn)`, calling fn(ParamRef<T>&) once per tensor with its PyTorch state_dict name.
// One mechanism serves the optimiser (kind == parameter), weight files (every kind) and zeroing.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {
namespace nn {

enum class ParamKind {
  parameter,  ///< trained: value and gradient
  buffer,     ///< floating-point state without gradient (BatchNorm running statistics)
  counter     ///< int64 state (BatchNorm num_batches_tracked)
};

/// A view of one named tensor owned by a layer.
template <typename T>
struct ParamRef {
  std::string name;
  ParamKind kind = ParamKind::parameter;
  std::vector<int64_t> shape;
  int64_t size = 0;
  T* value = nullptr;        ///< parameter / buffer values (size entries); null while borrowed
  T* grad = nullptr;         ///< parameter gradient (size entries), null otherwise
  int64_t* count = nullptr;  ///< counter value (one entry), null otherwise
  /// Parameters: lend(source) makes the layer read its values at `source` (size entries, kept
  /// alive and unchanged by the caller while the layer runs) and frees its own (Param::borrowed).
  std::function<void(const T*)> lend;
};

template <typename T>
using ParamVisitor = std::function<void(ParamRef<T>&)>;

template <typename X>
struct same_type {  // a non-deduced context, so R comes from the tensor alone
  using type = X;
};

/// check_shape (core/tensor.hpp) that builds its message only on a mismatch: no allocation on
/// the hot path (a std::string built from the name on every call would be one).
template <typename T, int Rank>
void expect_shape(const Tensor<T, Rank>& t, const ShapeOf<Rank>& expected, const char* name) {
  for (int i = 0; i < Rank; ++i)
    if (expected[i] >= 0 && t.dimension(i) != expected[i]) check_shape(t, expected, name);
}

/// ensure_shape / resize_zero (core/tensor.hpp) with the shape given as a braced list:
/// no allocation when the shape is unchanged.
/// A trainable tensor and its gradient, same shape.
template <typename T, int Rank>
struct Param {
  Tensor<T, Rank> value;
  Tensor<T, Rank> grad;
  /// Set by ParamRef::lend: the values are read there and `value` is empty (a network copy that
  /// reads its source's weights, train/replica.hpp). Layers read through values().
  const T* borrowed = nullptr;
  const T* values() const { return borrowed ? borrowed : value.data(); }
  void resize(const std::array<Index, Rank>& dims) {
    borrowed = nullptr;
    resize_zero(value, dims);
    resize_zero(grad, dims);
  }
  void visit(const std::string& name, const ParamVisitor<T>& fn) {
    ParamRef<T> r;
    r.name = name;
    r.kind = ParamKind::parameter;
    r.shape = borrowed ? shape_of(grad) : shape_of(value);  // borrowed: `value` is empty
    r.size = borrowed ? grad.size() : value.size();
    r.value = borrowed ? nullptr : value.data();
    r.grad = grad.data();
    r.lend = [this](const T* source) {
      borrowed = source;
      value = Tensor<T, Rank>();
    };
    fn(r);
  }
};

template <typename T, int Rank>
void visit_buffer(const std::string& name, Tensor<T, Rank>& t, const ParamVisitor<T>& fn) {
  ParamRef<T> r;
  r.name = name;
  r.kind = ParamKind::buffer;
  r.shape = shape_of(t);
  r.size = t.size();
  r.value = t.data();
  fn(r);
}

template <typename T>
void visit_counter(const std::string& name, int64_t& c, const ParamVisitor<T>& fn) {
  ParamRef<T> r;
  r.name = name;
  r.kind = ParamKind::counter;
  r.size = 1;  // shape [] : a scalar
  r.count = &c;
  fn(r);
}

/// Sets every parameter gradient of `module` to zero (call at the start of a step).
template <typename T, typename Module>
void zero_grad(Module& module) {
  module.visit("", ParamVisitor<T>([](ParamRef<T>& r) {
    if (r.grad)
      for (int64_t i = 0; i < r.size; ++i) r.grad[i] = T(0);
  }));
}

/// Number of trainable scalars.
template <typename T, typename Module>
int64_t count_parameters(Module& module) {
  int64_t n = 0;
  module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
    if (r.kind == ParamKind::parameter) n += r.size;
  }));
  return n;
}

/// parallel_for over n independent items that together touch about `work` values: small jobs
/// run on the calling thread (a thread team costs more than it saves there).
template <typename Fn>
void parallel_items(int64_t n, int64_t work, Fn&& fn) {
  if (work < (int64_t(1) << 15)) {
    for (int64_t i = 0; i < n; ++i) fn(i);
    return;
  }
  parallel_for(n, std::forward<Fn>(fn));
}

/// Scratch a module owns and shares between its calls (calls run one at a time, and a call's
/// backward never overlaps another call's): it is not state, so copying or assigning the module
/// leaves the copy's scratch empty instead of duplicating its buffers.
template <typename W>
struct Scratch : W {
  Scratch() = default;
  Scratch(const Scratch&) : W() {}
  Scratch& operator=(const Scratch&) { return *this; }
};

/// A module's link to scratch it uses instead of its own while set (SharedNetScratch): not
/// state either, so a copy of the module starts unlinked.
template <typename W>
struct ScratchLink {
  W* ptr = nullptr;
  ScratchLink() = default;
  ScratchLink(const ScratchLink&) {}
  ScratchLink& operator=(const ScratchLink&) { return *this; }
};

/// Scales a channel count by the width multiplier (at least 1 channel).
inline Index scaled_channels(Index c, double width) {
  const Index s = static_cast<Index>(c * width + 0.5);
  return s < 1 ? 1 : s;
}

}  // namespace nn
}  // namespace coprou
