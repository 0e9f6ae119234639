// coprou::testing — the public gradient checker. Central differences in double against an
// analytic gradient, with a relative error that has a floor (so near-zero components do not
// dominate), a random cotangent for vector-valued functions, and a hard failure when the analytic
// gradient is all zero. It returns a printable report rather than asserting, so it works in any
// test framework:
//
//   auto report = coprou::testing::check_gradient("my_term d/dx", x.data(), x.size(),
//                                                 grad.data(), [&] { return my_term(x); });
//   REQUIRE(report.ok);   // on failure: INFO(report.str())
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <sstream>
#include <string>
#include <vector>

#include "coprou/core/rng.hpp"

namespace coprou {
namespace testing {

struct GradCheckOptions {
  double step = 1e-6;            ///< central-difference step h: (f(x+h) − f(x−h)) / 2h
  double tolerance = 1e-5;       ///< maximum allowed error (see GradCheckReport::max_error)
  double floor_fraction = 1e-3;  ///< the error's denominator is at least this × max|numeric|
  double abs_floor = 1e-12;      ///< ... and at least this
  int64_t max_elements = 0;      ///< check at most this many entries (0 = all); the largest
                                 ///< analytic entries are always among them
  uint64_t seed = 1;             ///< for the subsample and the cotangent
  bool allow_zero = false;       ///< accept an all-zero analytic gradient (normally a failure)
};

struct GradCheckReport {
  std::string name;
  bool ok = false;
  bool all_zero = false;  ///< every checked analytic entry was exactly zero
  int64_t checked = 0;    ///< entries compared
  int64_t total = 0;      ///< entries in the input
  double max_error = 0;   ///< max_i |a_i − n_i| / max(|a_i|, |n_i|, floor)
  int64_t worst_index = -1;
  double analytic_at_worst = 0, numeric_at_worst = 0;
  double max_abs_analytic = 0, max_abs_numeric = 0;
  double tolerance = 0;
  struct Entry {
    int64_t index;
    double analytic, numeric, error;
  };
  std::vector<Entry> wrong;  ///< every checked entry whose error exceeds the tolerance, by index

  std::string str() const {
    std::ostringstream os;
    os.precision(6);
    os << name << ": " << (ok ? "ok" : "FAILED") << ", " << checked << "/" << total << " entries, max error "
       << max_error << " (tolerance " << tolerance << ")";
    if (worst_index >= 0)
      os << ", worst at [" << worst_index << "] analytic " << analytic_at_worst << " numeric " << numeric_at_worst;
    os << ", max|analytic| " << max_abs_analytic << ", max|numeric| " << max_abs_numeric;
    if (all_zero) os << " — the analytic gradient is all zero";
    if (!wrong.empty()) {
      os << "; " << wrong.size() << " wrong entr" << (wrong.size() == 1 ? "y" : "ies") << ":";
      const size_t shown = std::min<size_t>(wrong.size(), 10);
      for (size_t k = 0; k < shown; ++k)
        os << " [" << wrong[k].index << "] analytic " << wrong[k].analytic << " numeric " << wrong[k].numeric;
      if (shown < wrong.size()) os << " ...";
    }
    return os.str();
  }
};

namespace detail {
inline std::vector<int64_t> pick_entries(const double* analytic, int64_t n, const GradCheckOptions& o) {
  std::vector<int64_t> idx(static_cast<size_t>(n));
  std::iota(idx.begin(), idx.end(), 0);
  if (o.max_elements <= 0 || n <= o.max_elements) return idx;
  // Half the budget: the largest |analytic| entries; the rest: a seeded random sample.
  std::vector<int64_t> by_size = idx;
  const int64_t top = o.max_elements / 2;
  std::partial_sort(by_size.begin(), by_size.begin() + top, by_size.end(),
                    [&](int64_t a, int64_t b) { return std::abs(analytic[a]) > std::abs(analytic[b]); });
  std::vector<char> taken(static_cast<size_t>(n), 0);
  std::vector<int64_t> chosen;
  for (int64_t i = 0; i < top; ++i) {
    chosen.push_back(by_size[i]);
    taken[by_size[i]] = 1;
  }
  Rng rng(o.seed);
  while (static_cast<int64_t>(chosen.size()) < o.max_elements) {
    const int64_t j = static_cast<int64_t>(rng.below(static_cast<uint64_t>(n)));
    if (!taken[j]) {
      taken[j] = 1;
      chosen.push_back(j);
    }
  }
  std::sort(chosen.begin(), chosen.end());
  return chosen;
}
}  // namespace detail

/// Compares `analytic` (n entries) with central differences of the scalar function `f`, which
/// must read the current values of `x` (n entries, perturbed in place and restored).
template <typename F>
GradCheckReport check_gradient(const std::string& name, double* x, int64_t n, const double* analytic, F&& f,
                               const GradCheckOptions& opts = {}) {
  GradCheckReport r;
  r.name = name;
  r.total = n;
  r.tolerance = opts.tolerance;
  const std::vector<int64_t> entries = detail::pick_entries(analytic, n, opts);
  std::vector<double> numeric(entries.size());
  for (size_t k = 0; k < entries.size(); ++k) {
    const int64_t i = entries[k];
    const double saved = x[i];
    x[i] = saved + opts.step;
    const double fp = f();
    x[i] = saved - opts.step;
    const double fm = f();
    x[i] = saved;
    numeric[k] = (fp - fm) / (2 * opts.step);
    r.max_abs_numeric = std::max(r.max_abs_numeric, std::abs(numeric[k]));
    r.max_abs_analytic = std::max(r.max_abs_analytic, std::abs(analytic[i]));
  }
  r.checked = static_cast<int64_t>(entries.size());
  r.all_zero = r.max_abs_analytic == 0.0;
  const double floor = std::max(opts.abs_floor, opts.floor_fraction * r.max_abs_numeric);
  for (size_t k = 0; k < entries.size(); ++k) {
    const double a = analytic[entries[k]], nu = numeric[k];
    const double err = std::abs(a - nu) / std::max({std::abs(a), std::abs(nu), floor});
    if (!(err <= opts.tolerance)) r.wrong.push_back({entries[k], a, nu, err});
    if (err > r.max_error || r.worst_index < 0) {
      if (err >= r.max_error) {
        r.max_error = err;
        r.worst_index = entries[k];
        r.analytic_at_worst = a;
        r.numeric_at_worst = nu;
      }
    }
  }
  r.ok = r.max_error <= opts.tolerance && !(r.all_zero && !opts.allow_zero) && std::isfinite(r.max_error);
  return r;
}

/// Vector-valued functions: forms the scalar <w, y(x)> with a seeded random cotangent w
/// (entries uniform in [−1, 1]) and checks the vector–Jacobian product.
///   forward(y)         writes y(x) into `y` (m entries) from the current x;
///   vjp(w, grad)       writes (accumulates into a zeroed) grad = Jᵀw (n entries).
template <typename Forward, typename Vjp>
GradCheckReport check_vjp(const std::string& name, double* x, int64_t n, int64_t m, Forward&& forward, Vjp&& vjp,
                          const GradCheckOptions& opts = {}) {
  std::vector<double> w(static_cast<size_t>(m)), y(static_cast<size_t>(m)), grad(static_cast<size_t>(n), 0.0);
  Rng rng(opts.seed ^ 0x5bd1e995ull);
  for (auto& v : w) v = rng.uniform(-1.0, 1.0);
  forward(y.data());
  vjp(static_cast<const double*>(w.data()), grad.data());
  auto scalar = [&] {
    forward(y.data());
    double s = 0;
    for (int64_t j = 0; j < m; ++j) s += w[j] * y[j];
    return s;
  };
  return check_gradient(name, x, n, grad.data(), scalar, opts);
}

}  // namespace testing
}  // namespace coprou
