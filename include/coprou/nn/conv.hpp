// Conv2d. The 3×3 stride-1 pad-1 convolutions with enough channels and pixels run Winograd
// F(4×4, 3×3) (nn/winograd_f4.hpp: 4× fewer multiplications) on inputs at least 8×48, else
// F(2×2, 3×3) (nn/winograd.hpp: 2.25×), their GEMMs split over the threads, results
// independent of the thread count; those with at most 4 output channels (the DepthNet's heads)
// sum their taps directly (nn/conv_direct.hpp); every other shape, and any conv whose
// `algorithm` says so, runs im2col + GEMM (Eigen::Map over the row-major buffers), over chunks
// of the batch:
//   forward:  cols = im2col(x_b0 … x_b1)  // [Cin·k·k, n·Ho·Wo], item j in columns [j·P, (j+1)·P)
//             Y = W · cols (+ bias)       // W viewed as [Cout, Cin·k·k]; Y scattered to y[b]
//   backward: dY = dy_b0 … dy_b1 side by side, dW += dY · colsᵀ, dbias += Σ dY,
//             dx_b += col2im(Wᵀ · dY) per item
// A chunk holds as many batch items as fit in `chunk_scalars` column entries (at least one), so
// layers with few output pixels (the deep stages, small images) run one GEMM with a long inner
// dimension instead of B thin ones; large layers run one item at a time, and an item with more
// than kBandScalars column entries in bands of its output rows. The chunking depends on the
// shapes only, never on the thread count.
// Padding: zeros, or reflection (PyTorch's ReflectionPad2d: index −i ↦ i, n−1+i ↦ n−1−i).
// Reflection along a dimension of size 1 is undefined in PyTorch (it raises); coprou defines it
// as replication: every padded cell repeats the only cell (a 32-row DepthNet input gives a
// 1-row layer4, which the decoder's reflection-padded 3×3 conv then reads).
// Scratch: the im2col columns (and, for chunks of several items, the GEMM's output) live in a
// ConvScratch owned by the network and shared by every call of every conv in it (calls run one
// at a time); backward recomputes the columns from x, so a Conv2d call keeps nothing for
// backward but its input, which the caller holds anyway.
// Threads: im2col/col2im are split over (item, input channel) (static partition); the GEMM is
// nn::product (gemm.hpp): Eigen's serial kernel on tiles of the output split over the threads,
// with the bits of one serial product, so results do not depend on the thread count.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>
#include <mutex>
#include <string>
#include <tuple>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/conv_direct.hpp"
#include "coprou/nn/gemm.hpp"
#include "coprou/nn/param.hpp"
#include "coprou/nn/winograd.hpp"
#include "coprou/nn/winograd_f4.hpp"

namespace coprou {
namespace nn {

enum class Padding { zeros, reflect };

/// How a Conv2d computes: im2col + GEMM (every shape), Winograd F(2×2, 3×3) or F(4×4, 3×3)
/// (3×3, stride 1, padding 1 only; nn/winograd.hpp, nn/winograd_f4.hpp), or `automatic`:
/// Winograd where it applies, both channel counts are at least `kWinogradMinChannels` and the
/// call has at least `kWinogradMinPixels` output pixels (B·H·W), im2col elsewhere; F(4×4) when
/// the input is at least kWinograd4MinHeight × kWinograd4MinWidth, F(2×2) below (F(4×4)'s rows
/// of ⌈W/4⌉ tiles are then too short for its vector loops). Below those the transforms (of the
/// weights above all: 16 or 36·Cin·Cout values per call) cost more than the multiplications
/// they save (bench/README.md, `coprou-bench conv`). All agree to rounding
/// (tests/test_nn_layers.cpp: 1e-12 in double).
/// `direct` (3×3, stride 1, padding 1 only; nn/conv_direct.hpp) sums the taps over padded rows;
/// `automatic` takes it for at most kDirectMaxOutChannels output channels (the DepthNet's 2-channel
/// heads), where im2col's columns cost far more than its GEMM of so few rows.
enum class ConvAlgorithm { automatic, im2col, winograd, winograd4, direct };
constexpr Index kWinogradMinChannels = 8;
constexpr Index kWinogradMinPixels = 512;
constexpr Index kWinograd4MinHeight = 8, kWinograd4MinWidth = 48;
constexpr Index kDirectMaxOutChannels = direct::kMaxOutChannels;

/// What `automatic` means for every Conv2d of the process (default: automatic itself, i.e. the
/// rule above); coprou-bench's `--conv im2col` sets it to time the two against each other. Set it
/// before any network runs, not while one does.
inline ConvAlgorithm& default_conv_algorithm() {
  static ConvAlgorithm algorithm = ConvAlgorithm::automatic;
  return algorithm;
}

/// Per-shape timing of the Conv2d calls of the process (`coprou-bench ... --layers 1`): while
/// `conv_times()` points at one, every forward and backward call adds its wall time to the row of
/// its shape and path. Off (null) by default; then a call costs one pointer load. Calls on several
/// threads at once (a training step's two network threads) add under a mutex, each its own time.
struct ConvTimes {
  struct Key {
    Index in, out, kernel, stride, batch, height, width;  // the call's input B×H×W
    std::string path;                                       // "im2col", "winograd2", "winograd4", "direct"
    bool operator<(const Key& o) const {
      return std::tie(in, out, kernel, stride, batch, height, width, path) <
             std::tie(o.in, o.out, o.kernel, o.stride, o.batch, o.height, o.width, o.path);
    }
  };
  struct Row {
    double forward_ms = 0, backward_ms = 0;
    long forward_calls = 0, backward_calls = 0;
  };
  std::map<Key, Row> rows;

  void add(const Key& k, bool backward, double ms) {
    std::lock_guard<std::mutex> lock(mutex_);
    Row& r = rows[k];
    (backward ? r.backward_ms : r.forward_ms) += ms;
    ++(backward ? r.backward_calls : r.forward_calls);
  }
  void clear() {
    std::lock_guard<std::mutex> lock(mutex_);
    rows.clear();
  }

 private:
  std::mutex mutex_;
};

/// The process's ConvTimes, or null (set it before the networks run, not while they do).
inline std::atomic<ConvTimes*>& conv_times() {
  static std::atomic<ConvTimes*> times{nullptr};
  return times;
}

namespace detail {
// Adds the time from construction to destruction to `times` (when not null).
class ConvTimer {
 public:
  // `key` is called only when timing is on.
  template <typename KeyFn>
  ConvTimer(ConvTimes* times, KeyFn&& key, bool backward) : times_(times), backward_(backward) {
    if (!times_) return;
    key_ = key();
    start_ = std::chrono::steady_clock::now();
  }
  ~ConvTimer() {
    if (times_)
      times_->add(key_, backward_,
                  std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_).count());
  }
  ConvTimer(const ConvTimer&) = delete;
  ConvTimer& operator=(const ConvTimer&) = delete;

 private:
  ConvTimes* times_;
  ConvTimes::Key key_;
  bool backward_;
  std::chrono::steady_clock::time_point start_;
};
}  // namespace detail

template <typename T>
using RowMatrix = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <typename T>
using MatMap = Eigen::Map<RowMatrix<T>>;
template <typename T>
using ConstMatMap = Eigen::Map<const RowMatrix<T>>;

/// The im2col buffers of a network: the columns ([Cin·k·k, n·Ho·Wo] of one chunk of the batch,
/// or of one band of an item's output rows in backward) and the GEMM's output for chunks of
/// several items, each grown to the largest conv that used it and never shrunk (no allocation
/// once every conv has run). Backward reuses the columns for
/// Wᵀ·dY after dW is formed. Copying a ConvScratch copies nothing (scratch is not state): a copied
/// network starts with empty buffers.
template <typename T>
class ConvScratch {
 public:
  ConvScratch() = default;
  ConvScratch(const ConvScratch&) {}
  ConvScratch& operator=(const ConvScratch&) { return *this; }

  /// A rows×cols row-major view of the column buffer (contents unspecified).
  MatMap<T> matrix(Index rows, Index cols) { return view(buffer_, rows, cols); }
  /// A rows×cols row-major view of the output buffer (contents unspecified).
  MatMap<T> output(Index rows, Index cols) { return view(output_, rows, cols); }
  /// Scalars held by the column buffer (the largest rows·cols requested so far).
  Index capacity() const { return buffer_.size(); }
  /// Scalars held by the output buffer.
  Index output_capacity() const { return output_.size(); }
  /// The Winograd weight transform U and its gradient dU (n scalars each, contents unspecified).
  T* winograd_u(Index n) { return view(u_, n, 1).data(); }
  T* winograd_du(Index n) { return view(du_, n, 1).data(); }

 private:
  using Buffer = Eigen::Matrix<T, Eigen::Dynamic, 1>;
  static MatMap<T> view(Buffer& b, Index rows, Index cols) {
    if (rows * cols > b.size()) {
      b.resize(0);  // free first: the peak is the new size, not old + new
      b.resize(rows * cols);
    }
    return MatMap<T>(b.data(), rows, cols);
  }
  Buffer buffer_, output_, u_, du_;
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

  /// How this conv computes (see ConvAlgorithm); Winograd and direct need 3×3, stride 1, pad 1.
  ConvAlgorithm algorithm = ConvAlgorithm::automatic;
  bool winograd_applies() const { return kernel == 3 && stride == 1 && padding == 1; }
  /// `algorithm`, or the process's default_conv_algorithm() when it is `automatic`.
  ConvAlgorithm chosen_algorithm() const {
    return algorithm == ConvAlgorithm::automatic ? default_conv_algorithm() : algorithm;
  }
  /// The Winograd tile a call on an input of B×H×W runs: 2 (F(2×2, 3×3)), 4 (F(4×4, 3×3)) or 0
  /// (im2col). The rule depends on the shapes only (the same for float and double).
  int winograd_tile(Index B, Index H, Index W) const {
    if (!winograd_applies()) return 0;
    const ConvAlgorithm a = chosen_algorithm();
    if (a == ConvAlgorithm::winograd) return 2;
    if (a == ConvAlgorithm::winograd4) return 4;
    if (a != ConvAlgorithm::automatic) return 0;
    if (in_channels < kWinogradMinChannels || out_channels < kWinogradMinChannels || B * H * W < kWinogradMinPixels)
      return 0;
    return H >= kWinograd4MinHeight && W >= kWinograd4MinWidth ? 4 : 2;
  }
  /// Whether a call on an input of B×H×W runs Winograd, of either tile.
  bool uses_winograd(Index B, Index H, Index W) const { return winograd_tile(B, H, W) != 0; }
  /// The ConvTimes row of a call on an input of B×H×W.
  ConvTimes::Key timing_key(Index B, Index H, Index W) const {
    const int tile = winograd_tile(B, H, W);  // 0 whenever uses_direct()
    const char* path = uses_direct() ? "direct" : tile == 4 ? "winograd4" : tile == 2 ? "winograd2" : "im2col";
    return {in_channels, out_channels, kernel, stride, B, H, W, path};
  }
  /// Whether a call runs the direct 3×3 path (the rule depends on the conv's channels only).
  bool uses_direct() const {
    if (!winograd_applies()) return false;
    const ConvAlgorithm a = chosen_algorithm();
    return a == ConvAlgorithm::direct || (a == ConvAlgorithm::automatic && out_channels <= kDirectMaxOutChannels);
  }

  /// Column entries of one im2col band: an item whose columns hold more (the 7×7 first
  /// convolutions: 147 or 294 rows of 13312 columns at 416×128) is built and multiplied in
  /// bands of whole output rows, at least two (one row of 416 columns made the GEMM too thin),
  /// that stay in the core's cache instead of 16 MB passing through memory. The bands depend on
  /// the shapes only; forward has the bits of one band (the GEMM's columns are independent), the
  /// weight gradient sums over the bands in row order.
  static constexpr Index kBandScalars = Index(1) << 16;
  /// Output rows per band for K column rows of Ho × Wo outputs (Ho when one band holds them).
  static Index band_rows(Index K, Index Ho, Index Wo) {
    return K * Ho * Wo <= kBandScalars ? Ho : std::min(Ho, std::max<Index>(2, kBandScalars / (K * Wo)));
  }

  /// Column entries a chunk of batch items may fill (at least one whole item is always taken);
  /// 4 Mi scalars by default. Results do not depend on it beyond float rounding.
  Index chunk_scalars = Index(1) << 22;
  /// Batch items per GEMM for a layer with K·P column entries per item.
  Index chunk_items(Index B, Index KP) const {
    const Index n = KP > 0 ? chunk_scalars / KP : B;
    return n < 1 ? 1 : (n > B ? B : n);
  }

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
    const detail::ConvTimer timer(conv_times().load(std::memory_order_relaxed), [&] { return timing_key(B, H, W); },
                                  false);
    ensure_shape(y, {B, out_channels, Ho, Wo});
    if (uses_direct())
      return direct::forward(x, weight.values(), has_bias ? bias.values() : nullptr, out_channels,
                             pad_mode == Padding::reflect, y);
    if (const int tile = winograd_tile(B, H, W)) return forward_winograd(tile, x, y, scratch);
    ConstMatMap<T> Wm(weight.values(), out_channels, K);
    const Index n = chunk_items(B, K * P);
    for (Index b0 = 0; b0 < B; b0 += n) {
      const Index m = std::min(n, B - b0);
      if (m == 1) {
        MatMap<T> Y(y.data() + b0 * out_channels * P, out_channels, P);
        if (is_pointwise()) {
          product(false, out_channels, P, K, Wm.data(), false, x.data() + b0 * in_channels * P, false, Y.data());
        } else if (const Index rows = band_rows(K, Ho, Wo); rows < Ho) {
          // the bands over the threads, each serial in its thread's own columns: Y's columns of
          // output rows oy0 … oy1−1 (the same bits at any thread count: no value depends on
          // another band)
          parallel_for((Ho + rows - 1) / rows, [&](int64_t i) {
            const Index oy0 = i * rows, oy1 = std::min(Ho, oy0 + rows), Pb = (oy1 - oy0) * Wo;
            T* cols = thread_buffer<T, ThreadBufferSlot::conv_band>(K * Pb);
            im2col(x, b0, 1, cols, oy0, oy1);
            gemm(false, out_channels, Pb, K, Wm.data(), K, false, cols, Pb, false, Y.data() + oy0 * Wo, P);
          });
        } else {
          MatMap<T> cols = scratch.matrix(K, P);
          im2col(x, b0, 1, cols.data());
          product(false, out_channels, P, K, Wm.data(), false, cols.data(), false, Y.data());
        }
        if (has_bias)
          for (Index o = 0; o < out_channels; ++o) Y.row(o).array() += bias.values()[o];
        continue;
      }
      MatMap<T> cols = scratch.matrix(K, m * P);
      im2col(x, b0, m, cols.data());
      MatMap<T> Y = scratch.output(out_channels, m * P);
      product(false, out_channels, m * P, K, Wm.data(), false, cols.data(), false, Y.data());
      // scatter item j's columns to y[b0 + j] (and add the bias)
      parallel_items(m * out_channels, m * out_channels * P, [&](int64_t i) {
        const Index j = i / out_channels, o = i % out_channels;
        const T* src = Y.data() + o * m * P + j * P;
        T* dst = y.data() + ((b0 + j) * out_channels + o) * P;
        const T add = has_bias ? bias.values()[o] : T(0);
        for (Index p = 0; p < P; ++p) dst[p] = src[p] + add;
      });
    }
  }

  // dy [B,Cout,Ho,Wo]; accumulates into weight.grad, bias.grad and (if dx) dx [B,Cin,H,W]. With
  // `dx_add` false dx is overwritten instead (resized if its shape differs): the Winograd paths
  // write it directly, im2col zeroes it first.
  void backward(const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, ConvScratch<T>& scratch,
                bool dx_add = true) {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3);
    const Index Ho = out_size(H), Wo = out_size(W), K = in_channels * kernel * kernel, P = Ho * Wo;
    expect_shape(dy, {B, out_channels, Ho, Wo}, "Conv2d backward: dy");
    if (dx && !dx_add) ensure_shape(*dx, {B, in_channels, H, W});
    if (dx) expect_shape(*dx, {B, in_channels, H, W}, "Conv2d backward: dx");
    const detail::ConvTimer timer(conv_times().load(std::memory_order_relaxed), [&] { return timing_key(B, H, W); },
                                  true);
    if (uses_direct()) return backward_direct(x, dy, dx, dx_add);
    if (const int tile = winograd_tile(B, H, W)) return backward_winograd(tile, x, dy, dx, dx_add, scratch);
    if (dx && !dx_add) dx->setZero();
    ConstMatMap<T> Wm(weight.values(), out_channels, K);
    MatMap<T> dWm(weight.grad.data(), out_channels, K);
    const Index n = chunk_items(B, K * P);
    for (Index b0 = 0; b0 < B; b0 += n) {
      const Index m = std::min(n, B - b0);
      if (m == 1) {
        ConstMatMap<T> dY(dy.data() + b0 * out_channels * P, out_channels, P);
        if (has_bias)
          for (Index o = 0; o < out_channels; ++o) bias.grad(o) += dY.row(o).sum();
        if (is_pointwise()) {
          ConstMatMap<T> X(x.data() + b0 * in_channels * P, in_channels, P);
          product(true, out_channels, K, P, dY.data(), false, X.data(), true, dWm.data());
          if (dx)
            product(true, in_channels, P, out_channels, Wm.data(), true, dY.data(), false, dx->data() + b0 * in_channels * P);
          continue;
        }
        for_bands(K, Ho, Wo, [&](Index oy0, Index oy1) {
          const Index Pb = (oy1 - oy0) * Wo;
          T* cols = scratch.matrix(K, Pb).data();
          im2col(x, b0, 1, cols, oy0, oy1);
          product(true, out_channels, K, Pb, dY.data() + oy0 * Wo, P, false, cols, Pb, true, dWm.data(), K);
          if (dx) {  // the columns are spent: reuse them for dcols = Wᵀ·dY
            product(false, K, Pb, out_channels, Wm.data(), K, true, dY.data() + oy0 * Wo, P, false, cols, Pb);
            col2im_add(cols, b0, 1, *dx, oy0, oy1);
          }
        });
        continue;
      }
      // gather dy[b0 + j] side by side
      MatMap<T> dY = scratch.output(out_channels, m * P);
      parallel_items(m * out_channels, m * out_channels * P, [&](int64_t i) {
        const Index j = i / out_channels, o = i % out_channels;
        const T* src = dy.data() + ((b0 + j) * out_channels + o) * P;
        std::copy(src, src + P, dY.data() + o * m * P + j * P);
      });
      if (has_bias)
        for (Index o = 0; o < out_channels; ++o) bias.grad(o) += dY.row(o).sum();
      MatMap<T> cols = scratch.matrix(K, m * P);
      im2col(x, b0, m, cols.data());
      product(true, out_channels, K, m * P, dY.data(), false, cols.data(), true, dWm.data());
      if (dx) {  // the columns are spent: reuse them for dcols = Wᵀ·dY
        product(false, K, m * P, out_channels, Wm.data(), true, dY.data(), false, cols.data());
        col2im_add(cols.data(), b0, m, *dx);
      }
    }
  }

 private:
  // Winograd F(2×2, 3×3) or F(4×4, 3×3) over chunks of the batch (nn/winograd.hpp,
  // nn/winograd_f4.hpp): U in the scratch's weight buffer, V in its column buffer, M in its
  // output buffer. `tile` is 2 or 4; the two share everything but the transforms.
  static int winograd_taps(int tile) { return tile == 4 ? winograd4::kTaps : winograd::kTaps; }
  static Index winograd_tiles(int tile, Index H, Index W) {
    return tile == 4 ? winograd4::Tiling(H, W).tiles() : winograd::Tiling(H, W).tiles();
  }
  Index winograd_chunk(int tile, Index B, Index H, Index W) const {
    return chunk_items(B, winograd_taps(tile) * std::max(in_channels, out_channels) * winograd_tiles(tile, H, W));
  }

  void forward_winograd(int tile, const Tensor4<T>& x, Tensor4<T>& y, ConvScratch<T>& scratch) const {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3), Ci = in_channels, Co = out_channels;
    const Index taps = winograd_taps(tile), Tt = winograd_tiles(tile, H, W), n = winograd_chunk(tile, B, H, W);
    const bool reflect = pad_mode == Padding::reflect, f4 = tile == 4;
    const T* b = has_bias ? bias.values() : nullptr;
    const Index SU = winograd::xi_stride<T>(Co * Ci);  // the ξ blocks' distances (winograd.hpp)
    T* U = scratch.winograd_u(taps * SU);
    if (f4)
      winograd4::transform_weights(weight.values(), Co, Ci, U);
    else
      winograd::transform_weights(weight.values(), Co, Ci, U);
    for (Index b0 = 0; b0 < B; b0 += n) {
      const Index m = std::min(n, B - b0), Ts = m * Tt;
      const Index SV = winograd::xi_stride<T>(Ci * Ts), SM = winograd::xi_stride<T>(Co * Ts);
      T* V = scratch.matrix(taps, SV).data();
      T* M = scratch.output(taps, SM).data();
      if (f4)
        winograd4::input_transform(x, b0, m, reflect, V);
      else
        winograd::input_transform(x, b0, m, reflect, V);
      parallel_for(taps, [&](int64_t xi) {  // M[ξ] = U[ξ]·V[ξ]
        gemm(false, Co, Ts, Ci, U + xi * SU, Ci, false, V + xi * SV, Ts, false, M + xi * SM, Ts);
      });
      if (f4)
        winograd4::output_transform(M, b0, m, b, y);
      else
        winograd::output_transform(M, b0, m, b, y);
    }
  }

  void bias_gradient_add(const Tensor4<T>& dy) {
    const Index B = dy.dimension(0), P = dy.dimension(2) * dy.dimension(3);
    using Vec = Eigen::Map<const Eigen::Matrix<T, Eigen::Dynamic, 1>>;
    for (Index o = 0; o < out_channels; ++o)
      for (Index b = 0; b < B; ++b) bias.grad(o) += Vec(dy.data() + (b * out_channels + o) * P, P).sum();
  }

  void backward_direct(const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, bool dx_add) {
    const bool reflect = pad_mode == Padding::reflect;
    if (has_bias) bias_gradient_add(dy);
    direct::weight_gradient_add(x, dy, reflect, weight.grad.data());
    if (dx) direct::input_gradient(dy, weight.values(), in_channels, reflect, *dx, dx_add);
  }

  void backward_winograd(int tile, const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, bool dx_add,
                         ConvScratch<T>& scratch) {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3), Ci = in_channels, Co = out_channels;
    const Index taps = winograd_taps(tile), Tt = winograd_tiles(tile, H, W), n = winograd_chunk(tile, B, H, W);
    const bool reflect = pad_mode == Padding::reflect, f4 = tile == 4;
    if (has_bias) bias_gradient_add(dy);
    const Index SU = winograd::xi_stride<T>(Co * Ci);
    T* U = scratch.winograd_u(taps * SU);
    T* dU = scratch.winograd_du(taps * SU);
    if (f4)
      winograd4::transform_weights(weight.values(), Co, Ci, U);
    else
      winograd::transform_weights(weight.values(), Co, Ci, U);
    std::fill_n(dU, taps * SU, T(0));
    for (Index b0 = 0; b0 < B; b0 += n) {
      const Index m = std::min(n, B - b0), Ts = m * Tt;
      const Index SV = winograd::xi_stride<T>(Ci * Ts), SM = winograd::xi_stride<T>(Co * Ts);
      T* V = scratch.matrix(taps, SV).data();
      T* dM = scratch.output(taps, SM).data();
      if (f4) {
        winograd4::output_adjoint(dy, b0, m, dM);
        winograd4::input_transform(x, b0, m, reflect, V);
      } else {
        winograd::output_adjoint(dy, b0, m, dM);
        winograd::input_transform(x, b0, m, reflect, V);
      }
      parallel_for(taps, [&](int64_t xi) {
        const T* dMx = dM + xi * SM;
        T* Vx = V + xi * SV;
        gemm(true, Co, Ci, Ts, dMx, Ts, false, Vx, Ts, true, dU + xi * SU, Ci);  // dU[ξ] += dM[ξ]·V[ξ]ᵀ
        if (dx) gemm(false, Ci, Ts, Co, U + xi * SU, Ci, true, dMx, Ts, false, Vx, Ts);  // V spent: dV = Uᵀ·dM
      });
      if (dx && f4)
        winograd4::input_adjoint_add(V, b0, m, reflect, *dx, dx_add);
      else if (dx)
        winograd::input_adjoint_add(V, b0, m, reflect, *dx, dx_add);
    }
    if (f4)
      winograd4::weight_gradient_add(dU, Co, Ci, weight.grad.data());
    else
      winograd::weight_gradient_add(dU, Co, Ci, weight.grad.data());
  }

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

  // band(oy0, oy1) for one item's bands of output rows, in row order (band_rows()).
  template <typename Band>
  static void for_bands(Index K, Index Ho, Index Wo, Band&& band) {
    const Index rows = band_rows(K, Ho, Wo);
    for (Index oy0 = 0; oy0 < Ho; oy0 += rows) band(oy0, std::min(Ho, oy0 + rows));
  }

  // Items b0 … b0+m−1 side by side, output rows oy0 … oy1−1 (default all) of each, row length
  // L = m·P with P = (oy1 − oy0)·Wo:
  // cols[(c·k + ki)·k + kj, j·P + (oy − oy0)·Wo + ox] = x[b0 + j, c, oy·s − p + ki, ox·s − p + kj]
  void im2col(const Tensor4<T>& x, Index b0, Index m, T* cols, Index oy0 = 0, Index oy1 = -1) const {
    const Index H = x.dimension(2), W = x.dimension(3), Wo = out_size(W);
    if (oy1 < 0) oy1 = out_size(H);
    const Index k = kernel, P = (oy1 - oy0) * Wo, L = m * P, s = stride, Wq = (W + s - 1) / s;
    parallel_items(m * in_channels, m * in_channels * k * k * P, [&](int64_t i) {
      const Index j = i / in_channels, c = i % in_channels;
      const T* plane = x.data() + ((b0 + j) * in_channels + c) * H * W;
      T* base = cols + c * k * k * L + j * P;  // row (c, 0, 0) of item j
      // Strided kernels read every s-th cell: split each source row once into its s phases
      // (phase q holds cells q, q + s, …) so that each tap copies a contiguous run.
      T* phases = s > 1 ? thread_buffer<T, ThreadBufferSlot::conv_phases>(s * Wq) : nullptr;
      for (Index ki = 0; ki < k; ++ki)
        for (Index oy = oy0; oy < oy1; ++oy) {
          const Index iy = source_index(oy * s - padding + ki, H);
          if (iy < 0) {
            for (Index kj = 0; kj < k; ++kj) std::fill_n(base + (ki * k + kj) * L + (oy - oy0) * Wo, Wo, T(0));
            continue;
          }
          const T* src = plane + iy * W;
          if (phases)
            for (Index q = 0; q < s; ++q)
              for (Index t = 0, n = (W - q + s - 1) / s; t < n; ++t) phases[q * Wq + t] = src[t * s + q];
          for (Index kj = 0; kj < k; ++kj) {
            T* out = base + (ki * k + kj) * L + (oy - oy0) * Wo;
            Index lo, hi;  // output columns that read inside the row: a plain copy
            valid_range(kj, W, Wo, lo, hi);
            for (Index ox = 0; ox < lo; ++ox) out[ox] = border(src, ox, kj, W);
            if (hi > lo) {
              const Index first = lo * s - padding + kj;  // the source cell of column lo
              const T* run = phases ? phases + (first % s) * Wq + first / s : src + first;
              std::copy(run, run + (hi - lo), out + lo);
            }
            for (Index ox = hi; ox < Wo; ++ox) out[ox] = border(src, ox, kj, W);
          }
        }
    });
  }

  // The adjoint of im2col (of the same rows): every column entry adds into the input cell it was
  // copied from.
  void col2im_add(const T* dcols, Index b0, Index m, Tensor4<T>& dx, Index oy0 = 0, Index oy1 = -1) const {
    const Index H = dx.dimension(2), W = dx.dimension(3), Wo = out_size(W);
    if (oy1 < 0) oy1 = out_size(H);
    const Index k = kernel, P = (oy1 - oy0) * Wo, L = m * P;
    // each (item, channel) writes only its own plane
    parallel_items(m * in_channels, m * in_channels * k * k * P, [&](int64_t i) {
      const Index j = i / in_channels, c = i % in_channels;
      T* plane = dx.data() + ((b0 + j) * in_channels + c) * H * W;
      for (Index ki = 0; ki < k; ++ki)
        for (Index kj = 0; kj < k; ++kj) {
          const T* row = dcols + ((c * k + ki) * k + kj) * L + j * P;
          Index lo, hi;
          valid_range(kj, W, Wo, lo, hi);
          for (Index oy = oy0; oy < oy1; ++oy) {
            const Index iy = source_index(oy * stride - padding + ki, H);
            if (iy < 0) continue;
            T* dst = plane + iy * W;
            const T* in = row + (oy - oy0) * Wo;
            if (hi > lo) {
              T* d0 = dst + lo * stride - padding + kj;
              if (stride == 1)
                for (Index ox = lo; ox < hi; ++ox) d0[ox - lo] += in[ox];
              else
                for (Index ox = lo; ox < hi; ++ox) d0[(ox - lo) * stride] += in[ox];
            }
            if (pad_mode == Padding::zeros) continue;
            for (Index ox = 0; ox < lo; ++ox) dst[source_index(ox * stride - padding + kj, W)] += in[ox];
            for (Index ox = hi; ox < Wo; ++ox) dst[source_index(ox * stride - padding + kj, W)] += in[ox];
          }
        }
    });
  }

  // The value of a padded cell of row `src` for output column ox (outside [lo, hi)).
  T border(const T* src, Index ox, Index kj, Index W) const {
    const Index ix = source_index(ox * stride - padding + kj, W);
    return ix < 0 ? T(0) : src[ix];
  }
};

}  // namespace nn
}  // namespace coprou
