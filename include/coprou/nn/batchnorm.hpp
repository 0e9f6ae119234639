// BatchNorm2d, per channel c over the B·H·W values of that channel (N of them):
//   training:   μ = mean(x), σ² = mean((x − μ)²) (biased), x̂ = (x − μ)/sqrt(σ² + ε),
//               y = γ x̂ + β; running_mean ← (1−m)·running_mean + m·μ,
//               running_var ← (1−m)·running_var + m·σ²·N/(N−1) (unbiased), num_batches_tracked += 1
//   evaluation: x̂ = (x − running_mean)/sqrt(running_var + ε), y = γ x̂ + β (a per-channel
//               scale a = γ/sqrt(running_var + ε) and shift β − running_mean·a)
// m = 0.1, ε = 1e-5 (PyTorch's defaults). Backward in training goes through μ and σ²:
//   dx = γ/(N·sqrt(σ²+ε)) · (N·dy − Σdy − x̂·Σ(dy·x̂)),   dγ += Σ dy·x̂,   dβ += Σ dy
// and in evaluation the statistics are constants: dx = a·dy.
// The cache keeps only the per-channel μ and 1/sqrt(σ² + ε) of the call: backward recomputes
// x̂ = (x − μ)·inv_std from the input x it is given (the caller keeps x: it is the output of
// the conv before), exactly as forward computed it, so no [B,C,H,W] tensor is stored twice.
#pragma once

#include <cmath>
#include <string>

#include "coprou/core/error.hpp"
#include "coprou/core/lanes.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

namespace detail {
using coprou::detail::Lanes;  // core/lanes.hpp
using coprou::detail::lane_sums;
}  // namespace detail

/// One BatchNorm2d call: the per-channel mean and 1/sqrt(var + ε) it normalised with (batch
/// statistics in training, running ones in evaluation).
template <typename T>
struct BatchNormCache {
  Tensor1<T> mean;     // [C]
  Tensor1<T> inv_std;  // [C]
  Shape<4> input_dims{};
  bool training = false;
};

template <typename T>
class BatchNorm2d {
 public:
  Index channels = 0;
  double momentum = 0.1, eps = 1e-5;
  bool training = false;
  Param<T, 1> weight, bias;                 // γ, β  [C]
  Tensor1<T> running_mean, running_var;     // [C]
  int64_t num_batches_tracked = 0;

  BatchNorm2d() = default;
  explicit BatchNorm2d(Index c) : channels(c) {
    weight.resize({c});
    bias.resize({c});
    weight.value.setConstant(T(1));
    running_mean.resize(c);
    running_mean.setZero();
    running_var.resize(c);
    running_var.setConstant(T(1));
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    weight.visit(prefix + "weight", fn);
    bias.visit(prefix + "bias", fn);
    visit_buffer(prefix + "running_mean", running_mean, fn);
    visit_buffer(prefix + "running_var", running_var, fn);
    visit_counter<T>(prefix + "num_batches_tracked", num_batches_tracked, fn);
  }

  /// Folds into this layer's running statistics the training calls of `copy`, a copy of this
  /// layer whose statistics started at zero (train/replica.hpp), as if those calls had run here
  /// after this layer's own: each call maps r to (1−m)·r + m·s, so k calls on the copy leave it
  /// holding their contributions alone and this layer becomes (1−m)^k·r + copy. In double the
  /// result has the bits of running the calls here.
  void fold_running_stats(const BatchNorm2d& copy) {
    check(copy.channels == channels, "BatchNorm2d: cannot fold the statistics of ", copy.channels,
          " channels into ", channels);
    const double keep = std::pow(1 - momentum, double(copy.num_batches_tracked));
    for (Index c = 0; c < channels; ++c) {
      running_mean(c) = T(keep * running_mean(c) + copy.running_mean(c));
      running_var(c) = T(keep * running_var(c) + copy.running_var(c));
    }
    num_batches_tracked += copy.num_batches_tracked;
  }

  // x [B,C,H,W] → y [B,C,H,W] (y may not alias x). Training mode updates the running stats.
  void forward(const Tensor4<T>& x, Tensor4<T>& y, BatchNormCache<T>& cache) {
    const Index B = x.dimension(0), C = x.dimension(1), HW = x.dimension(2) * x.dimension(3);
    check(C == channels, "BatchNorm2d: input has ", C, " channels, expected ", channels);
    ensure_shape(y, dims_of(x));
    ensure_shape(cache.mean, {C});
    ensure_shape(cache.inv_std, {C});
    cache.input_dims = dims_of(x);
    cache.training = training;
    const Index N = B * HW;
    if (training) check(N > 1, "BatchNorm2d: training needs more than one value per channel");
    parallel_items(C, x.size(), [&](int64_t c) {
      T mean, inv;
      if (training) {
        // Two passes in double: the mean, then the centred second moment.
        detail::Lanes s, v;
        for (Index b = 0; b < B; ++b) {
          const T* p = x.data() + (b * C + c) * HW;
          detail::lane_sums(HW, s, [p](Index i) { return double(p[i]); });
        }
        const double mu = s.total() / N;
        for (Index b = 0; b < B; ++b) {
          const T* p = x.data() + (b * C + c) * HW;
          detail::lane_sums(HW, v, [p, mu](Index i) { return (p[i] - mu) * (p[i] - mu); });
        }
        const double var = v.total() / N;
        mean = T(mu);
        inv = T(1.0 / std::sqrt(var + eps));
        running_mean(c) = T((1 - momentum) * running_mean(c) + momentum * mu);
        running_var(c) = T((1 - momentum) * running_var(c) + momentum * var * N / (N - 1));
      } else {
        mean = running_mean(c);
        inv = T(1) / std::sqrt(running_var(c) + T(eps));
      }
      cache.mean(c) = mean;
      cache.inv_std(c) = inv;
      const T a = weight.values()[c] * inv, shift = bias.values()[c] - mean * a;
      for (Index b = 0; b < B; ++b) {
        const T* p = x.data() + (b * C + c) * HW;
        T* q = y.data() + (b * C + c) * HW;
        for (Index i = 0; i < HW; ++i) q[i] = p[i] * a + shift;
      }
    });
    if (training) ++num_batches_tracked;
  }

  // x: the forward's input, dy [B,C,H,W]; accumulates into γ/β gradients and (if dx) dx. With
  // `dx_add` false dx is overwritten instead (resized to x's shape if it differs): the gradient of
  // a caller that would otherwise zero dx first; then dx may be &dy (in place: each channel's sums
  // are taken before its values are overwritten, each value read before it is written).
  void backward(const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, const BatchNormCache<T>& cache,
                bool dx_add = true) {
    expect_shape(x, cache.input_dims, "BatchNorm2d backward: x");
    expect_shape(dy, cache.input_dims, "BatchNorm2d backward: dy");
    if (dx && !dx_add) ensure_shape(*dx, cache.input_dims);
    if (dx) expect_shape(*dx, cache.input_dims, "BatchNorm2d backward: dx");
    const Index B = dy.dimension(0), C = dy.dimension(1), HW = dy.dimension(2) * dy.dimension(3);
    const Index N = B * HW;
    parallel_items(C, dy.size(), [&](int64_t c) {
      const T mean = cache.mean(c), inv = cache.inv_std(c);
      detail::Lanes s_dy, s_dyx;
      for (Index b = 0; b < B; ++b) {
        const T* g = dy.data() + (b * C + c) * HW;
        const T* p = x.data() + (b * C + c) * HW;
        detail::lane_sums(HW, s_dy, [g](Index i) { return double(g[i]); });
        // x̂ exactly as forward computed it
        detail::lane_sums(HW, s_dyx, [g, p, mean, inv](Index i) { return double(g[i] * ((p[i] - mean) * inv)); });
      }
      const double sum_dy = s_dy.total(), sum_dy_xhat = s_dyx.total();
      weight.grad(c) += T(sum_dy_xhat);
      bias.grad(c) += T(sum_dy);
      if (!dx) return;
      const T gamma = weight.values()[c];
      if (cache.training) {
        const T scale = gamma * inv / T(N);
        const T mdy = T(sum_dy), mdyx = T(sum_dy_xhat);
        for (Index b = 0; b < B; ++b) {
          const T* g = dy.data() + (b * C + c) * HW;
          const T* p = x.data() + (b * C + c) * HW;
          T* d = dx->data() + (b * C + c) * HW;
          auto value = [&](Index i) { return scale * (T(N) * g[i] - mdy - ((p[i] - mean) * inv) * mdyx); };
          if (dx_add)
            for (Index i = 0; i < HW; ++i) d[i] += value(i);
          else
            for (Index i = 0; i < HW; ++i) d[i] = value(i);
        }
      } else {
        const T a = gamma * inv;
        for (Index b = 0; b < B; ++b) {
          const T* g = dy.data() + (b * C + c) * HW;
          T* d = dx->data() + (b * C + c) * HW;
          if (dx_add)
            for (Index i = 0; i < HW; ++i) d[i] += a * g[i];
          else
            for (Index i = 0; i < HW; ++i) d[i] = a * g[i];
        }
      }
    });
  }
};

}  // namespace nn
}  // namespace coprou
