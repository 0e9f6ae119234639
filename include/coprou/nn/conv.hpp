// Conv2d as im2col + GEMM (Eigen::Map over the row-major buffers).
//   forward:  cols_b = im2col(x_b)        // [Cin·k·k, Ho·Wo]
//             y_b = W · cols_b + bias     // W viewed as [Cout, Cin·k·k]
//   backward: dW += dy_b · cols_bᵀ,  dbias += Σ_{Ho·Wo} dy_b,  dx_b += col2im(Wᵀ · dy_b)
// Padding: zeros, or reflection (PyTorch's ReflectionPad2d: index −i ↦ i, n−1+i ↦ n−1−i).
// Reflection along a dimension of size 1 is undefined in PyTorch (it raises); coprou defines it
// as replication: every padded cell repeats the only cell (a 32-row DepthNet input gives a
// 1-row layer4, which the decoder's reflection-padded 3×3 conv then reads).
// Scratch: the im2col columns live in a ConvScratch owned by the network and shared by every
// call of every conv in it (calls run one at a time); backward recomputes them from x, so a
// Conv2d call keeps nothing for backward but its input, which the caller holds anyway.
// Threads: im2col/col2im are split over input channels (static partition); the GEMM is Eigen's,
// which uses OpenMP itself; its blocking may depend on the thread count, so float results can
// differ in the last bits between thread counts (never between runs with the same count).
#pragma once

#include <string>

#include <Eigen/Core>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

enum class Padding { zeros, reflect };

template <typename T>
using RowMatrix = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <typename T>
using MatMap = Eigen::Map<RowMatrix<T>>;
template <typename T>
using ConstMatMap = Eigen::Map<const RowMatrix<T>>;

/// The im2col buffer of a network: one [Cin·k·k, Ho·Wo] matrix of one batch item at a time,
/// grown to the largest conv that used it and never shrunk (no allocation once every conv has
/// run). Backward reuses it for Wᵀ·dy after dW is formed. Copying a ConvScratch copies nothing
/// (scratch is not state): a copied network starts with an empty buffer.
template <typename T>
class ConvScratch {
 public:
  ConvScratch() = default;
  ConvScratch(const ConvScratch&) {}
  ConvScratch& operator=(const ConvScratch&) { return *this; }

  /// A rows×cols row-major view of the buffer (contents unspecified).
  MatMap<T> matrix(Index rows, Index cols) {
    if (rows * cols > buffer_.size()) {
      buffer_.resize(0);  // free first: the peak is the new size, not old + new
      buffer_.resize(rows * cols);
    }
    return MatMap<T>(buffer_.data(), rows, cols);
  }
  /// Scalars held (the largest rows·cols requested so far).
  Index capacity() const { return buffer_.size(); }

 private:
  Eigen::Matrix<T, Eigen::Dynamic, 1> buffer_;
};

/// The former name of a Conv2d call's "cache": it only ever held the im2col scratch.
template <typename T>
using Conv2dCache = ConvScratch<T>;

template <typename T>
class Conv2d {
 public:
  Index in_channels = 0, out_channels = 0, kernel = 1, stride = 1, padding = 0;
  Padding pad_mode = Padding::zeros;
  bool has_bias = false;
  Param<T, 4> weight;  // [Cout, Cin, k, k]
  Param<T, 1> bias;    // [Cout] (only with has_bias)

  Conv2d() = default;
  Conv2d(Index in, Index out, Index k, Index stride_ = 1, Index pad = 0, bool with_bias = false,
         Padding mode = Padding::zeros)
      : in_channels(in), out_channels(out), kernel(k), stride(stride_), padding(pad), pad_mode(mode),
        has_bias(with_bias) {
    check(in > 0 && out > 0 && k > 0 && stride_ > 0 && pad >= 0, "Conv2d: invalid configuration");
    weight.resize({out, in, k, k});
    if (has_bias) bias.resize({out});
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    weight.visit(prefix + "weight", fn);
    if (has_bias) bias.visit(prefix + "bias", fn);
  }

  Index out_size(Index n) const { return (n + 2 * padding - kernel) / stride + 1; }
  bool is_pointwise() const { return kernel == 1 && stride == 1 && padding == 0; }

  // x [B,Cin,H,W] → y [B,Cout,Ho,Wo]
  void forward(const Tensor4<T>& x, Tensor4<T>& y, ConvScratch<T>& scratch) const {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3);
    check(x.dimension(1) == in_channels, "Conv2d: input has ", x.dimension(1), " channels, expected ",
          in_channels);
    check(H + 2 * padding >= kernel && W + 2 * padding >= kernel, "Conv2d: input ", H, "x", W,
          " is smaller than the kernel");
    check(pad_mode == Padding::zeros || ((padding < H || H == 1) && (padding < W || W == 1)),
          "Conv2d: reflection padding ", padding, " needs an input larger than ", H, "x", W);
    const Index Ho = out_size(H), Wo = out_size(W), K = in_channels * kernel * kernel, P = Ho * Wo;
    ensure_shape(y, {B, out_channels, Ho, Wo});
    ConstMatMap<T> Wm(weight.value.data(), out_channels, K);
    for (Index b = 0; b < B; ++b) {
      MatMap<T> Y(y.data() + b * out_channels * P, out_channels, P);
      if (is_pointwise()) {
        Y.noalias() = Wm * ConstMatMap<T>(x.data() + b * in_channels * P, in_channels, P);
      } else {
        MatMap<T> cols = scratch.matrix(K, P);
        im2col(x, b, cols.data());
        Y.noalias() = Wm * cols;
      }
      if (has_bias)
        for (Index o = 0; o < out_channels; ++o) Y.row(o).array() += bias.value(o);
    }
  }

  // dy [B,Cout,Ho,Wo]; accumulates into weight.grad, bias.grad and (if dx) dx [B,Cin,H,W].
  void backward(const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, ConvScratch<T>& scratch) {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3);
    const Index Ho = out_size(H), Wo = out_size(W), K = in_channels * kernel * kernel, P = Ho * Wo;
    expect_shape(dy, {B, out_channels, Ho, Wo}, "Conv2d backward: dy");
    if (dx) expect_shape(*dx, {B, in_channels, H, W}, "Conv2d backward: dx");
    ConstMatMap<T> Wm(weight.value.data(), out_channels, K);
    MatMap<T> dWm(weight.grad.data(), out_channels, K);
    for (Index b = 0; b < B; ++b) {
      ConstMatMap<T> dY(dy.data() + b * out_channels * P, out_channels, P);
      if (has_bias) {
        for (Index o = 0; o < out_channels; ++o) bias.grad(o) += dY.row(o).sum();
      }
      if (is_pointwise()) {
        ConstMatMap<T> X(x.data() + b * in_channels * P, in_channels, P);
        dWm.noalias() += dY * X.transpose();
        if (dx) MatMap<T>(dx->data() + b * in_channels * P, in_channels, P).noalias() += Wm.transpose() * dY;
        continue;
      }
      MatMap<T> cols = scratch.matrix(K, P);
      im2col(x, b, cols.data());
      dWm.noalias() += dY * cols.transpose();
      if (dx) {
        cols.noalias() = Wm.transpose() * dY;  // the columns are spent: reuse them for dcols
        col2im_add(cols.data(), b, *dx);
      }
    }
  }

 private:
  // Source index of a padded coordinate, or −1 for a zero-padded cell.
  Index source_index(Index i, Index n) const {
    if (i >= 0 && i < n) return i;
    if (pad_mode == Padding::zeros) return -1;
    if (n == 1) return 0;                 // size 1: replicate (PyTorch leaves it undefined)
    return i < 0 ? -i : 2 * (n - 1) - i;  // reflection without repeating the edge
  }

  // Output columns [lo, hi) whose input column ox·s − p + kj lies inside [0, W).
  void valid_range(Index kj, Index W, Index Wo, Index& lo, Index& hi) const {
    const Index first = padding - kj;  // need ox·s ≥ first
    lo = first <= 0 ? 0 : (first + stride - 1) / stride;
    const Index last = W - 1 + padding - kj;  // need ox·s ≤ last
    hi = last < 0 ? 0 : last / stride + 1;
    if (hi > Wo) hi = Wo;
    if (lo > hi) lo = hi;
  }

  // cols[(c·k + ki)·k + kj, oy·Wo + ox] = x[b, c, oy·s − p + ki, ox·s − p + kj]
  void im2col(const Tensor4<T>& x, Index b, T* cols) const {
    const Index H = x.dimension(2), W = x.dimension(3), Ho = out_size(H), Wo = out_size(W);
    const Index k = kernel;
    parallel_items(in_channels, in_channels * k * k * Ho * Wo, [&](int64_t c) {
      const T* plane = x.data() + (b * in_channels + c) * H * W;
      for (Index ki = 0; ki < k; ++ki)
        for (Index kj = 0; kj < k; ++kj) {
          T* row = cols + ((c * k + ki) * k + kj) * Ho * Wo;
          for (Index oy = 0; oy < Ho; ++oy) {
            const Index iy = source_index(oy * stride - padding + ki, H);
            T* out = row + oy * Wo;
            if (iy < 0) {
              for (Index ox = 0; ox < Wo; ++ox) out[ox] = T(0);
              continue;
            }
            const T* src = plane + iy * W;
            if (pad_mode == Padding::zeros) {
              // columns ox with 0 ≤ ox·s − p + kj < W copy, the others are zero padding
              Index lo, hi;
              valid_range(kj, W, Wo, lo, hi);
              for (Index ox = 0; ox < lo; ++ox) out[ox] = T(0);
              const T* s0 = src + lo * stride - padding + kj;
              if (stride == 1)
                for (Index ox = lo; ox < hi; ++ox) out[ox] = s0[ox - lo];
              else
                for (Index ox = lo; ox < hi; ++ox) out[ox] = s0[(ox - lo) * stride];
              for (Index ox = hi; ox < Wo; ++ox) out[ox] = T(0);
              continue;
            }
            for (Index ox = 0; ox < Wo; ++ox) out[ox] = src[source_index(ox * stride - padding + kj, W)];
          }
        }
    });
  }

  // The adjoint of im2col: every column entry adds into the input cell it was copied from.
  void col2im_add(const T* dcols, Index b, Tensor4<T>& dx) const {
    const Index H = dx.dimension(2), W = dx.dimension(3), Ho = out_size(H), Wo = out_size(W);
    const Index k = kernel;
    // each channel writes only its own plane
    parallel_items(in_channels, in_channels * k * k * Ho * Wo, [&](int64_t c) {
      T* plane = dx.data() + (b * in_channels + c) * H * W;
      for (Index ki = 0; ki < k; ++ki)
        for (Index kj = 0; kj < k; ++kj) {
          const T* row = dcols + ((c * k + ki) * k + kj) * Ho * Wo;
          for (Index oy = 0; oy < Ho; ++oy) {
            const Index iy = source_index(oy * stride - padding + ki, H);
            if (iy < 0) continue;
            T* dst = plane + iy * W;
            const T* in = row + oy * Wo;
            if (pad_mode == Padding::zeros) {
              Index lo, hi;
              valid_range(kj, W, Wo, lo, hi);
              T* d0 = dst + lo * stride - padding + kj;
              if (stride == 1)
                for (Index ox = lo; ox < hi; ++ox) d0[ox - lo] += in[ox];
              else
                for (Index ox = lo; ox < hi; ++ox) d0[(ox - lo) * stride] += in[ox];
              continue;
            }
            for (Index ox = 0; ox < Wo; ++ox) dst[source_index(ox * stride - padding + kj, W)] += in[ox];
          }
        }
    });
  }
};

}  // namespace nn
}  // namespace coprou
