// AdamW (Loshchilov & Hutter: decoupled weight decay) with bias correction, exactly as
// PyTorch's torch.optim.AdamW, a step learning-rate schedule (StepLR / MultiStepLR) and
// gradient-norm clipping (clip_grad_norm_). All of them walk the parameters through a module's
// visitor.
//   step t ← t + 1;   θ ← θ·(1 − lr·λ)
//   m ← β₁m + (1 − β₁)g,   v ← β₂v + (1 − β₂)g²
//   θ ← θ − (lr/(1 − β₁ᵗ)) · (m / (sqrt(v)/sqrt(1 − β₂ᵗ) + ε))      (PyTorch's addcdiv order)
// Parameter groups: a parameter whose name starts with a group's prefix uses that group's lr and
// λ (first matching group wins; the others use `opts`), so one optimiser can train the DepthNet and
// the PoseNet at different rates. `lr_scale` multiplies every group's lr (the schedule's factor).
// The state (the step count and the moments m, v, kept in T like PyTorch's) is visible through
// `visit_state`, named `<param>.exp_avg` / `<param>.exp_avg_sq` and `step`, so a checkpoint can
// save and restore it with the same visitor machinery as the weights.
// Threads: elementwise over fixed chunks (core/parallel.hpp), so results do not depend on the
// thread count.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

struct AdamWOptions {
  double lr = 1e-3;
  double beta1 = 0.9, beta2 = 0.999;
  double eps = 1e-8;
  double weight_decay = 1e-2;  ///< λ (PyTorch's default); 0 gives Adam
};

struct ParamGroup {
  std::string prefix;  ///< parameters whose name starts with this
  double lr = 1e-3;
  double weight_decay = 0;
};

template <typename T>
class AdamW {
 public:
  AdamWOptions opts;
  std::vector<ParamGroup> groups;
  double lr_scale = 1.0;  ///< multiplies every lr (set by a schedule each step)

  explicit AdamW(AdamWOptions o = {}, std::vector<ParamGroup> g = {}) : opts(o), groups(std::move(g)) {}

  int64_t steps() const { return t_; }

  /// Creates zero moments for every parameter of `module` (done by the first step; call it
  /// before loading saved state into `visit_state`).
  template <typename Module>
  void init(Module& module) {
    if (!names_.empty()) return;
    module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
      if (r.kind != ParamKind::parameter) return;
      names_.push_back(r.name);
      shapes_.push_back(r.shape);
      m_.emplace_back(static_cast<size_t>(r.size), T(0));
      v_.emplace_back(static_cast<size_t>(r.size), T(0));
      group_.push_back(group_index(r.name));
    }));
  }

  /// One update of every parameter of `module` from its accumulated gradient. The first call
  /// fixes the parameter list; a later module with other parameters is an error.
  template <typename Module>
  void step(Module& module) {
    init(module);
    ++t_;
    const double bc1 = 1 - std::pow(opts.beta1, double(t_)), bc2 = 1 - std::pow(opts.beta2, double(t_));
    const double sqrt_bc2 = std::sqrt(bc2);
    const double b1 = opts.beta1, b2 = opts.beta2, eps = opts.eps;
    size_t k = 0;
    module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
      if (r.kind != ParamKind::parameter) return;
      check(k < names_.size() && names_[k] == r.name && m_[k].size() == static_cast<size_t>(r.size),
            "AdamW: parameter '", r.name, "' does not match the optimiser state");
      const double lr = lr_of(k), step_size = lr / bc1;
      const double decay = 1 - lr * wd_of(k);
      T* m = m_[k].data();
      T* v = v_[k].data();
      // In T, as PyTorch computes for a tensor of that dtype (the scalars rounded to T once).
      const Coefficients c{T(b1), T(1 - b1), T(b2), T(1 - b2), T(decay), T(step_size), T(sqrt_bc2), T(eps)};
      T* value = r.value;
      const T* grad = r.grad;
      parallel_range(r.size, [=](int64_t lo, int64_t hi) { update(c, value + lo, m + lo, v + lo, grad + lo, hi - lo); });
      ++k;
    }));
    check(k == names_.size(), "AdamW: the module has ", k, " parameter tensors, the state ", names_.size());
  }

  /// The state as named tensors: `<param>.exp_avg`, `<param>.exp_avg_sq` (buffers, the
  /// parameter's shape) and the counter `step`. Call `init` first when loading.
  void visit_state(const std::string& prefix, const ParamVisitor<T>& fn) {
    for (size_t k = 0; k < names_.size(); ++k) {
      for (int which = 0; which < 2; ++which) {
        std::vector<T>& buf = which == 0 ? m_[k] : v_[k];
        ParamRef<T> r;
        r.name = prefix + names_[k] + (which == 0 ? ".exp_avg" : ".exp_avg_sq");
        r.kind = ParamKind::buffer;
        r.shape = shapes_[k];
        r.size = static_cast<int64_t>(buf.size());
        r.value = buf.data();
        fn(r);
      }
    }
    visit_counter<T>(prefix + "step", t_, fn);
  }

  /// The lr of the parameter called `name` (its group's, times lr_scale).
  double lr_for(const std::string& name) const {
    const int g = group_index(name);
    return (g < 0 ? opts.lr : groups[size_t(g)].lr) * lr_scale;
  }

 private:
  struct Coefficients {
    T b1, b1c, b2, b2c, decay, step, sqrt_bc2, eps;
  };
  // The update of n elements, as Eigen array expressions (vectorised, sqrt included).
  static void update(const Coefficients c, T* value, T* m, T* v, const T* grad, int64_t n) {
    using Array = Eigen::Array<T, Eigen::Dynamic, 1>;
    Eigen::Map<Array> theta(value, n), mm(m, n), vv(v, n);
    Eigen::Map<const Array> g(grad, n);
    mm = mm * c.b1 + g * c.b1c;
    vv = vv * c.b2 + g * g * c.b2c;
    theta = theta * c.decay - c.step * (mm / (vv.sqrt() / c.sqrt_bc2 + c.eps));
  }

  int group_index(const std::string& name) const {
    for (size_t g = 0; g < groups.size(); ++g)
      if (name.rfind(groups[g].prefix, 0) == 0) return static_cast<int>(g);
    return -1;
  }
  double lr_of(size_t k) const { return (group_[k] < 0 ? opts.lr : groups[size_t(group_[k])].lr) * lr_scale; }
  double wd_of(size_t k) const { return group_[k] < 0 ? opts.weight_decay : groups[size_t(group_[k])].weight_decay; }

  int64_t t_ = 0;
  std::vector<std::string> names_;
  std::vector<std::vector<int64_t>> shapes_;
  std::vector<int> group_;
  std::vector<std::vector<T>> m_, v_;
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

/// MultiStepLR as a factor: γ^(number of milestones ≤ step).
struct MultiStepFactor {
  std::vector<int64_t> milestones;
  double gamma = 0.5;
  double factor(int64_t step) const {
    int n = 0;
    for (int64_t m : milestones)
      if (step >= m) ++n;
    return std::pow(gamma, double(n));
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

/// Whether every parameter gradient is finite (no NaN, no ±Inf): the check before an update.
template <typename T, typename Module>
bool gradients_finite(Module& module) {
  bool ok = true;
  module.visit("", ParamVisitor<T>([&](ParamRef<T>& r) {
    if (r.kind != ParamKind::parameter || !ok) return;
    ok = Eigen::Map<const Eigen::Array<T, Eigen::Dynamic, 1>>(r.grad, r.size).allFinite();
  }));
  return ok;
}

}  // namespace nn
}  // namespace coprou
