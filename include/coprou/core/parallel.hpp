// Deterministic parallel loops: OpenMP with a static partition, so each index is always handled
// the same way whatever the scheduling. Reductions are never done across threads here; callers
// that reduce write per-index partial results and sum them in a fixed order.
#pragma once

#include <cstdint>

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
template <typename Fn>
void parallel_for(int64_t n, Fn&& fn, int64_t min_parallel = 2) {
#ifdef _OPENMP
  if (n >= min_parallel && omp_get_max_threads() > 1 && !omp_in_parallel()) {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; ++i) fn(i);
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
