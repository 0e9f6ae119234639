// A serial GEMM on row-major buffers whose packing panels persist per thread: C (+)= op(A)·op(B).
// Eigen's product expressions allocate the packed panels of A and B (often hundreds of KiB, so
// glibc maps fresh pages for them) inside every product and free them again; a convolution that
// runs 16 products per call (nn/winograd.hpp) spent a fifth of its time in page faults. This
// calls Eigen's own blocked kernel (internal::general_matrix_matrix_product, the one the
// expressions run, same blocking sizes) with panels held in per-thread buffers that grow to the
// largest product seen and are then reused: no allocation in steady state.
// Serial: callers that want threads split the work themselves (the results then do not depend on
// the thread count). Uses Eigen internals that are the same in Eigen 3.3 and 3.4.
#pragma once

#include <algorithm>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"

namespace coprou {
namespace nn {
namespace detail {

// Eigen's blocking sizes for a (rows × depth)·(depth × cols) column-major product on one thread,
// with the panels in this thread's persistent buffers.
template <typename T>
class PersistentBlocking : public Eigen::internal::level3_blocking<T, T> {
 public:
  PersistentBlocking(Index rows, Index cols, Index depth) {
    this->m_mc = rows;
    this->m_nc = cols;
    this->m_kc = depth;
    Eigen::internal::computeProductBlockingSizes<T, T, 1, Index>(this->m_kc, this->m_mc, this->m_nc, Index(1));
    this->m_blockA = thread_buffer<T, ThreadBufferSlot::gemm_lhs>(this->m_kc * this->m_mc);
    this->m_blockB = thread_buffer<T, ThreadBufferSlot::gemm_rhs>(this->m_kc * this->m_nc);
  }
};

template <typename T, int OrderA, int OrderB>
void gemm_colmajor(Index rows, Index cols, Index depth, const T* A, Index lda, const T* B, Index ldb, T* C,
                   Index ldc) {
  PersistentBlocking<T> blocking(rows, cols, depth);
  Eigen::internal::general_matrix_matrix_product<Index, T, OrderA, false, T, OrderB, false, Eigen::ColMajor, 1>::run(
      rows, cols, depth, A, lda, B, ldb, C, 1, ldc, T(1), blocking, nullptr);
}

}  // namespace detail

/// C [M×N, row stride ldc] = (or += with `accumulate`) op(A)·op(B), all row-major: op(A) is
/// M×K (A stored K×M when transA), op(B) is K×N (B stored N×K when transB); lda/ldb are the
/// stored row strides. Serial.
template <typename T>
void gemm(bool accumulate, Index M, Index N, Index K, const T* A, Index lda, bool transA, const T* B, Index ldb,
          bool transB, T* C, Index ldc) {
  if (!accumulate)
    for (Index i = 0; i < M; ++i) std::fill_n(C + i * ldc, N, T(0));
  if (M == 0 || N == 0 || K == 0) return;
  // Row-major C = op(A)·op(B) is column-major Cᵀ = op(B)ᵀ·op(A)ᵀ: op(B)ᵀ is N×K, column-major
  // with stride ldb when B is stored row-major untransposed, row-major when transposed.
  using namespace Eigen;
  if (!transB && !transA) detail::gemm_colmajor<T, ColMajor, ColMajor>(N, M, K, B, ldb, A, lda, C, ldc);
  else if (!transB && transA) detail::gemm_colmajor<T, ColMajor, RowMajor>(N, M, K, B, ldb, A, lda, C, ldc);
  else if (transB && !transA) detail::gemm_colmajor<T, RowMajor, ColMajor>(N, M, K, B, ldb, A, lda, C, ldc);
  else detail::gemm_colmajor<T, RowMajor, RowMajor>(N, M, K, B, ldb, A, lda, C, ldc);
}

/// The same product (strides as gemm()), for callers that may run at the top level: inside a
/// running parallel region or with one thread it is gemm() (serial, persistent panels);
/// otherwise C is cut into tiles by its shape alone — column blocks when N ≥ M, else row
/// blocks, 8 or fewer, multiples of 48 columns or 16 rows — and the tiles run gemm() split over
/// the threads. Eigen's serial blocking of the inner
/// dimension depends on K alone, so a tile's values are those of the whole product
/// (tests/test_nn_layers.cpp checks the bytes): the result does not depend on the thread count,
/// and no panel is allocated (Eigen's threaded product expression allocated its panels on every
/// call: 16 % page faults in a B = 1 PoseNet forward).
template <typename T>
void product(bool accumulate, Index M, Index N, Index K, const T* A, Index lda, bool transA, const T* B, Index ldb,
             bool transB, T* C, Index ldc) {
  const bool serial = max_threads() == 1
#ifdef _OPENMP
                      || omp_in_parallel()
#endif
      ;
  if (serial) return gemm(accumulate, M, N, K, A, lda, transA, B, ldb, transB, C, ldc);
  const bool by_columns = N >= M;
  const Index extent = by_columns ? N : M, unit = by_columns ? 48 : 16;
  const Index step = std::max(unit, (extent + 8 * unit - 1) / (8 * unit) * unit);
  const Index tiles = (extent + step - 1) / step;
  parallel_for(tiles, [&](int64_t t) {
    const Index lo = t * step, n = std::min(step, extent - lo);
    if (by_columns)  // columns lo … lo+n of op(B) and of C
      gemm(accumulate, M, n, K, A, lda, transA, transB ? B + lo * ldb : B + lo, ldb, transB, C + lo, ldc);
    else  // rows lo … lo+n of op(A) and of C
      gemm(accumulate, n, N, K, transA ? A + lo : A + lo * lda, lda, transA, B, ldb, transB, C + lo * ldc, ldc);
  });
}

/// product() on contiguous buffers: the row strides are the stored column counts.
template <typename T>
void product(bool accumulate, Index M, Index N, Index K, const T* A, bool transA, const T* B, bool transB, T* C) {
  product(accumulate, M, N, K, A, transA ? M : K, transA, B, transB ? K : N, transB, C, N);
}

}  // namespace nn
}  // namespace coprou
