// AdamW (Loshchilov & Hutter: decoupled weight decay) with bias correction, exactly as
// PyTorch's torch.optim.AdamW, a step learning-rate schedule (StepLR) and gradient-norm
// clipping (clip_grad_norm_). All of them walk the parameters through a module's visitor.
//   step t ← t + 1;   θ ← θ·(1 − lr·λ)
//   m ← β₁m + (1 − β₁)g,   v ← β₂v + (1 − β₂)g²
//   θ ← θ − (lr/(1 − β₁ᵗ)) · m / (sqrt(v)/sqrt(1 − β₂ᵗ) + ε)
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

struct AdamWOptions {
  double lr = 1e-3;
  double beta1 = 0.9, beta2 = 0.999;
  double eps = 1e-8;
  double weight_decay = 1e-2;  ///< λ (PyTorch's default); 0 gives Adam
};

template <typename T>
class AdamW {
 public:
  AdamWOptions opts;
  explicit AdamW(AdamWOptions o = {}) : opts(o) {}

  int64_t steps() const { return t_; }

  /// One update of every parameter of `module` from its accumulated gradient. The first call
  /// fixes the parameter list; a later module with other parameters is an error.
  template <typename Module>
  void step(Module& module) {
    ++t_;
    const double bc1 = 1 - std::pow(opts.beta1, double(t_)), bc2 = 1 - std::pow(opts.beta2, double(t_));
    const double step_size = opts.lr / bc1, sqrt_bc2 = std::sqrt(bc2);
    size_t k = 0;
    module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
      if (r.kind != ParamKind::parameter) return;
      if (t_ == 1) {
        names_.push_back(r.name);
        m_.emplace_back(static_cast<size_t>(r.size), 0.0);
        v_.emplace_back(static_cast<size_t>(r.size), 0.0);
      }
      check(k < names_.size() && names_[k] == r.name && m_[k].size() == static_cast<size_t>(r.size),
            "AdamW: parameter '", r.name, "' does not match the optimiser state");
      double* m = m_[k].data();
      double* v = v_[k].data();
      const double decay = 1 - opts.lr * opts.weight_decay;
      for (int64_t i = 0; i < r.size; ++i) {
        const double g = r.grad[i];
        m[i] = opts.beta1 * m[i] + (1 - opts.beta1) * g;
        v[i] = opts.beta2 * v[i] + (1 - opts.beta2) * g * g;
        const double theta = double(r.value[i]) * decay;
        r.value[i] = T(theta - step_size * m[i] / (std::sqrt(v[i]) / sqrt_bc2 + opts.eps));
      }
      ++k;
    }));
    check(k == names_.size(), "AdamW: the module has ", k, " parameter tensors, the state ", names_.size());
  }

 private:
  int64_t t_ = 0;
  std::vector<std::string> names_;
  std::vector<std::vector<double>> m_, v_;  // moments kept in double for float parameters too
};

/// StepLR: lr(epoch) = base_lr · γ^⌊epoch / step_size⌋ (step_size 0: constant).
struct StepLR {
  double base_lr = 1e-4;
  int64_t step_size = 0;
  double gamma = 0.1;
  double lr(int64_t epoch) const {
    if (step_size <= 0) return base_lr;
    return base_lr * std::pow(gamma, double(epoch / step_size));
  }
};

/// The global L2 norm of all parameter gradients; if max_norm > 0 and the norm exceeds it, every
/// gradient is scaled by max_norm/(norm + 1e-6) (PyTorch's clip_grad_norm_). Returns the norm
/// before clipping.
template <typename T, typename Module>
double clip_grad_norm(Module& module, double max_norm) {
  double sq = 0;
  module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
    if (r.kind != ParamKind::parameter) return;
    for (int64_t i = 0; i < r.size; ++i) sq += double(r.grad[i]) * r.grad[i];
  }));
  const double norm = std::sqrt(sq);
  if (max_norm > 0 && norm > max_norm) {
    const T scale = T(max_norm / (norm + 1e-6));
    module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
      if (r.kind != ParamKind::parameter) return;
      for (int64_t i = 0; i < r.size; ++i) r.grad[i] *= scale;
    }));
  }
  return norm;
}

}  // namespace nn
}  // namespace coprou
