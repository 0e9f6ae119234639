// Deterministic parallel loops: OpenMP with a static partition, so each index is always handled
// the same way whatever the scheduling. Reductions are never done across threads here; callers
// that reduce write per-index partial results and sum them in a fixed order.
#pragma once

#include <cstdint>
#include <exception>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace coprou {

inline int max_threads() {
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

/// Runs fn(i) for i in [0, n). Iterations must be independent (they write disjoint outputs).
/// Inside a running parallel region the loop runs serially (nested regions are not opened). An
/// exception thrown by fn is rethrown here once the loop has finished (it may not leave the
/// region); when several are thrown, the one of the lowest index wins.
template <typename Fn>
void parallel_for(int64_t n, Fn&& fn, int64_t min_parallel = 2) {
#ifdef _OPENMP
  if (n >= min_parallel && omp_get_max_threads() > 1 && !omp_in_parallel()) {
    std::exception_ptr error;
    int64_t error_index = n;
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      try {
        fn(i);
      } catch (...) {
#pragma omp critical(coprou_parallel_for_error)
        if (i < error_index) {
          error_index = i;
          error = std::current_exception();
        }
      }
    }
    if (error) std::rethrow_exception(error);
    return;
  }
#endif
  for (int64_t i = 0; i < n; ++i) fn(i);
}

/// Runs fn(begin, end) over [0, n) cut into fixed chunks of `grain` indices (the cut does not
/// depend on the thread count). For elementwise loops over flat buffers.
template <typename Fn>
void parallel_range(int64_t n, Fn&& fn, int64_t grain = 16384) {
  const int64_t chunks = (n + grain - 1) / grain;
  parallel_for(chunks, [&](int64_t c) { fn(c * grain, c + 1 < chunks ? (c + 1) * grain : n); });
}

}  // namespace coprou
