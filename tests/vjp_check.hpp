// VJP check of a tensor-valued op y = f(x), shared by the layer tests: `fwd()` recomputes and
// returns y from the current values of x; `bwd(dy, grad)` writes Jᵀdy into `grad` (n entries,
// zeroed by the caller). The cotangent is testing::check_vjp's seeded random one.
#pragma once

#include <algorithm>
#include <functional>
#include <string>

#include "coprou/core/tensor.hpp"
#include "coprou/testing/gradcheck.hpp"

namespace vjp_check {

template <int R>
coprou::testing::GradCheckReport tensor_vjp(const std::string& name, double* x, int64_t n,
                                            const std::function<const coprou::Tensor<double, R>&()>& fwd,
                                            const std::function<void(const coprou::Tensor<double, R>&, double*)>& bwd,
                                            const coprou::testing::GradCheckOptions& opts) {
  const coprou::Tensor<double, R> y0 = fwd();
  coprou::Tensor<double, R> dy(coprou::dims_of(y0));
  return coprou::testing::check_vjp(
      name, x, n, y0.size(),
      [&](double* y) {
        const auto& out = fwd();
        std::copy(out.data(), out.data() + out.size(), y);
      },
      [&](const double* w, double* grad) {
        fwd();
        std::copy(w, w + dy.size(), dy.data());
        bwd(dy, grad);
      },
      opts);
}

}  // namespace vjp_check
