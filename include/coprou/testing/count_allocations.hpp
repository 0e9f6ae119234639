// Counting allocations for benchmarks and tests: this header replaces the executable's malloc
// family with wrappers of glibc's (every allocator above it — operator new, Eigen's
// aligned_malloc, libgomp — ends there). Include it in exactly one translation unit of an
// executable. Inside a window (count_allocations(fn)) it counts the calls, on every thread, and
// the bytes still held at the window's end (allocated minus freed, by malloc_usable_size).
// Not under AddressSanitizer, which has its own malloc: there (and without glibc)
// COPROU_COUNT_ALLOCATIONS stays undefined and count_allocations only runs fn.
#pragma once

#include <atomic>
#include <cstddef>

#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define COPROU_COUNT_ALLOCATIONS 1
#include <malloc.h>

namespace coprou {
namespace testing {
namespace detail {
inline std::atomic<bool> counting{false};
inline std::atomic<long> allocations{0};
inline std::atomic<long> bytes_kept{0};
inline void* counted_alloc(void* p) {
  if (p && counting.load(std::memory_order_relaxed)) {
    allocations.fetch_add(1, std::memory_order_relaxed);
    bytes_kept.fetch_add(long(malloc_usable_size(p)), std::memory_order_relaxed);
  }
  return p;
}
inline void counted_release(void* p) {
  if (p && counting.load(std::memory_order_relaxed))
    bytes_kept.fetch_sub(long(malloc_usable_size(p)), std::memory_order_relaxed);
}
}  // namespace detail
}  // namespace testing
}  // namespace coprou

extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void __libc_free(void*);
void* malloc(size_t n) { return coprou::testing::detail::counted_alloc(__libc_malloc(n)); }
void* calloc(size_t n, size_t s) { return coprou::testing::detail::counted_alloc(__libc_calloc(n, s)); }
void* realloc(void* p, size_t n) {
  coprou::testing::detail::counted_release(p);
  return coprou::testing::detail::counted_alloc(__libc_realloc(p, n));
}
void free(void* p) {
  coprou::testing::detail::counted_release(p);
  __libc_free(p);
}
}
#endif

namespace coprou {
namespace testing {

/// What a window of count_allocations saw.
struct AllocationCount {
  long allocations = 0;  ///< malloc, calloc and realloc calls
  long bytes_kept = 0;   ///< bytes they allocated and the window did not free
};

/// Runs fn() with the counters on (nothing counted without COPROU_COUNT_ALLOCATIONS).
template <typename Fn>
AllocationCount count_allocations(Fn&& fn) {
  AllocationCount c;
#ifdef COPROU_COUNT_ALLOCATIONS
  detail::allocations = 0;
  detail::bytes_kept = 0;
  detail::counting = true;
  fn();
  detail::counting = false;
  c.allocations = detail::allocations.load();
  c.bytes_kept = detail::bytes_kept.load();
#else
  fn();
#endif
  return c;
}

}  // namespace testing
}  // namespace coprou
