// ResNet-18 pieces (torchvision's layout and names): BasicBlock and the encoder.
//   BasicBlock:  a1 = ReLU(bn1(conv1₃ₓ₃/s(x))),  u2 = bn2(conv2₃ₓ₃(a1)),
//                identity = x, or downsample.1(downsample.0₁ₓ₁/s(x)) when s = 2 or Cin ≠ C,
//                out = ReLU(u2 + identity)
//   encoder:     stem = ReLU(bn1(conv1₇ₓ₇/2(x))), pool = maxpool₃ₓ₃/2(stem),
//                layer1 … layer4 of two blocks each (C = 64, 128, 256, 512 × width)
//   Features, as Monodepth2's ResnetEncoder returns them: [stem, layer1, layer2, layer3, layer4].
// Memory: a call's cache holds only what backward reads (conv outputs before BatchNorm, ReLU
// outputs, max-pool indices); im2col columns, the downsample branch and every gradient
// temporary are scratch owned by the module and shared by all its calls, which therefore run
// one at a time (a forward or backward of one call never overlaps another's).
#pragma once

#include <array>
#include <string>
#include <vector>

#include "coprou/nn/activations.hpp"
#include "coprou/nn/batchnorm.hpp"
#include "coprou/nn/conv.hpp"
#include "coprou/nn/param.hpp"
#include "coprou/nn/pooling.hpp"

namespace coprou {
namespace nn {

/// What backward reads of one BasicBlock call: the pre-BatchNorm conv outputs (BatchNorm
/// recomputes x̂ from them), ReLU(bn1) and the block output. The input x is the caller's.
template <typename T>
struct BasicBlockCache {
  BatchNormCache<T> b1, b2, bd;
  Tensor4<T> t1, a1, t2, td, out;  // conv1, ReLU(bn1), conv2, downsample conv, output
};

/// Scratch of a BasicBlock, shared by its calls (and by the blocks of one stage in the encoder):
/// every tensor has the block's output shape [B,C,Ho,Wo].
template <typename T>
struct BasicBlockWorkspace {
  Tensor4<T> identity;  // forward: downsample.1(downsample.0(x))
  Tensor4<T> d_sum;     // backward: d(u2 + identity) = d_out·[out > 0]
  Tensor4<T> d_a1;      // backward: d ReLU(bn1)
  Tensor4<T> d_pre;     // backward: d of a conv output before its BatchNorm (t2, then t1, then td)
};

template <typename T>
class BasicBlock {
 public:
  Conv2d<T> conv1, conv2, down_conv;
  BatchNorm2d<T> bn1, bn2, down_bn;
  bool has_downsample = false;

  BasicBlock() = default;
  BasicBlock(Index in, Index out, Index stride)
      : conv1(in, out, 3, stride, 1), conv2(out, out, 3, 1, 1), bn1(out), bn2(out),
        has_downsample(stride != 1 || in != out) {
    if (has_downsample) {
      down_conv = Conv2d<T>(in, out, 1, stride, 0);
      down_bn = BatchNorm2d<T>(out);
    }
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    conv1.visit(prefix + "conv1.", fn);
    bn1.visit(prefix + "bn1.", fn);
    conv2.visit(prefix + "conv2.", fn);
    bn2.visit(prefix + "bn2.", fn);
    if (has_downsample) {
      down_conv.visit(prefix + "downsample.0.", fn);
      down_bn.visit(prefix + "downsample.1.", fn);
    }
  }
  void set_training(bool on) { bn1.training = bn2.training = down_bn.training = on; }
  /// fn(bn) for each BatchNorm2d, in visit order.
  template <typename Fn>
  void for_each_batchnorm(Fn&& fn) {
    fn(bn1);
    fn(bn2);
    if (has_downsample) fn(down_bn);
  }

  /// x [B,Cin,H,W] → cache.out [B,C,⌈H/s⌉,⌈W/s⌉], with the block's own scratch.
  void forward(const Tensor4<T>& x, BasicBlockCache<T>& c) { forward(x, c, work_, cols_); }
  void backward(const Tensor4<T>& x, const Tensor4<T>& d_out, Tensor4<T>* dx, BasicBlockCache<T>& c) {
    backward(x, d_out, dx, c, work_, cols_);
  }

  /// The same with scratch owned by the caller (the encoder shares it between blocks).
  void forward(const Tensor4<T>& x, BasicBlockCache<T>& c, BasicBlockWorkspace<T>& w, ConvScratch<T>& cols) {
    conv1.forward(x, c.t1, cols);
    bn1.forward(c.t1, c.a1, c.b1);
    relu_inplace(c.a1);
    conv2.forward(c.a1, c.t2, cols);
    bn2.forward(c.t2, c.out, c.b2);  // u2, made the output below
    const T* id = x.data();
    if (has_downsample) {
      down_conv.forward(x, c.td, cols);
      down_bn.forward(c.td, w.identity, c.bd);
      id = w.identity.data();
    } else {
      check(x.size() == c.out.size(), "BasicBlock: identity shape mismatch");
    }
    T* o = c.out.data();
    detail::elementwise<T>(c.out.size(), [&](Index i) {
      const T s = o[i] + id[i];
      o[i] = s > T(0) ? s : T(0);
    });
  }

  // d_out [B,C,Ho,Wo]; accumulates into parameter gradients and (if given) dx [B,Cin,H,W].
  void backward(const Tensor4<T>& x, const Tensor4<T>& d_out, Tensor4<T>* dx, BasicBlockCache<T>& c,
                BasicBlockWorkspace<T>& w, ConvScratch<T>& cols) {
    expect_shape(d_out, dims_of(c.out), "BasicBlock backward: d_out");
    ensure_shape(w.d_sum, dims_of(c.out));
    const T *o = c.out.data(), *g = d_out.data();
    T* ds = w.d_sum.data();
    detail::elementwise<T>(c.out.size(), [&](Index i) { ds[i] = o[i] > T(0) ? g[i] : T(0); });
    bn2.backward(c.t2, w.d_sum, &w.d_pre, c.b2, false);  // overwrites d_pre
    conv2.backward(c.a1, w.d_pre, &w.d_a1, cols, false);  // overwrites d_a1
    relu_mask_inplace(c.a1, w.d_a1);
    bn1.backward(c.t1, w.d_a1, &w.d_pre, c.b1, false);
    conv1.backward(x, w.d_pre, dx, cols);
    if (has_downsample) {
      down_bn.backward(c.td, w.d_sum, &w.d_pre, c.bd, false);
      down_conv.backward(x, w.d_pre, dx, cols);
    } else if (dx) {
      T* d = dx->data();
      detail::elementwise<T>(dx->size(), [&](Index i) { d[i] += ds[i]; });
    }
  }

 private:
  Scratch<BasicBlockWorkspace<T>> work_;  // used only by the forms without a workspace argument
  ConvScratch<T> cols_;
};

/// What backward reads of one encoder call: the stem's conv output (its BatchNorm input), the
/// stem, the max-pool's argmax and output, and the blocks' caches.
template <typename T>
struct ResNetEncoderCache {
  BatchNormCache<T> b1;
  MaxPoolCache<T> pool_cache;
  Tensor4<T> conv1_out, stem, pool;
  std::array<BasicBlockCache<T>, 8> blocks;
  /// Features [stem, layer1, layer2, layer3, layer4].
  const Tensor4<T>& feature(int i) const { return i == 0 ? stem : blocks[2 * i - 1].out; }
};

/// Gradient scratch of the encoder, shared by its calls.
template <typename T>
struct ResNetEncoderWorkspace {
  std::array<BasicBlockWorkspace<T>, 4> stage;  // one per stage: its two blocks have one shape
  std::array<Tensor4<T>, 8> d_block_out;       // d(output of block i)
  Tensor4<T> d_pool, d_stem;  // d_stem then becomes d(conv1 output) in place
};

template <typename T>
class ResNetEncoder {
 public:
  Index in_channels = 3;
  double width = 1.0;
  Conv2d<T> conv1;
  BatchNorm2d<T> bn1;
  MaxPool2d maxpool;
  std::array<BasicBlock<T>, 8> blocks;  // layer1.0, layer1.1, layer2.0, …, layer4.1
  std::array<Index, 5> num_ch{};        // channels of the five features

  ResNetEncoder() = default;
  ResNetEncoder(Index in, double width_ = 1.0) : in_channels(in), width(width_) {
    const Index c0 = scaled_channels(64, width);
    conv1 = Conv2d<T>(in, c0, 7, 2, 3);
    bn1 = BatchNorm2d<T>(c0);
    num_ch[0] = c0;
    Index cin = c0;
    for (int s = 0; s < 4; ++s) {
      const Index c = scaled_channels(Index(64) << s, width);
      blocks[2 * s] = BasicBlock<T>(cin, c, s == 0 ? 1 : 2);
      blocks[2 * s + 1] = BasicBlock<T>(c, c, 1);
      num_ch[s + 1] = c;
      cin = c;
    }
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    conv1.visit(prefix + "conv1.", fn);
    bn1.visit(prefix + "bn1.", fn);
    for (int i = 0; i < 8; ++i)
      blocks[i].visit(prefix + "layer" + std::to_string(i / 2 + 1) + "." + std::to_string(i % 2) + ".", fn);
  }
  void set_training(bool on) {
    bn1.training = on;
    for (auto& b : blocks) b.set_training(on);
  }
  /// fn(bn) for each BatchNorm2d, in visit order.
  template <typename Fn>
  void for_each_batchnorm(Fn&& fn) {
    fn(bn1);
    for (auto& b : blocks) b.for_each_batchnorm(fn);
  }

  // x [B,Cin,H,W] → features in the cache (stem [B,c0,⌈H/2⌉,⌈W/2⌉], layer1 at ⌈H/4⌉ … layer4
  // [B,8c0,⌈H/32⌉,⌈W/32⌉]: each stride-2 step rounds up). `cols` is the network's im2col
  // buffer; the two-argument forms use the encoder's own.
  void forward(const Tensor4<T>& x, ResNetEncoderCache<T>& c) { forward(x, c, cols_); }
  void forward(const Tensor4<T>& x, ResNetEncoderCache<T>& c, ConvScratch<T>& cols) {
    conv1.forward(x, c.conv1_out, cols);
    bn1.forward(c.conv1_out, c.stem, c.b1);
    relu_inplace(c.stem);
    maxpool.forward(c.stem, c.pool, c.pool_cache);
    for (int i = 0; i < 8; ++i)
      blocks[i].forward(i == 0 ? c.pool : c.blocks[i - 1].out, c.blocks[i], workspace().stage[i / 2], cols);
  }

  /// d_features[i] is the gradient of feature i or null (no gradient there); accumulates into
  /// parameter gradients and (if given) dx.
  void backward(const Tensor4<T>& x, const std::array<const Tensor4<T>*, 5>& d_features, Tensor4<T>* dx,
                ResNetEncoderCache<T>& c) {
    backward(x, d_features, dx, c, cols_);
  }
  /// With `d_stem`, feature 0's gradient is that tensor instead (d_features[0] must be null),
  /// which backward then overwrites (with the stem's gradient, then conv1's): one stem-sized
  /// buffer less.
  void backward(const Tensor4<T>& x, const std::array<const Tensor4<T>*, 5>& d_features, Tensor4<T>* dx,
                ResNetEncoderCache<T>& c, ConvScratch<T>& cols, Tensor4<T>* d_stem = nullptr) {
    auto& w = workspace();
    auto add_into = [](Tensor4<T>& dst, const Tensor4<T>* src) {
      if (!src) return;
      expect_shape(*src, dims_of(dst), "ResNetEncoder backward: feature gradient");
      T* d = dst.data();
      const T* s = src->data();
      detail::elementwise<T>(dst.size(), [&](Index i) { d[i] += s[i]; });
    };
    resize_zero(w.d_block_out[7], dims_of(c.blocks[7].out));
    add_into(w.d_block_out[7], d_features[4]);
    for (int i = 7; i >= 1; --i) {
      resize_zero(w.d_block_out[i - 1], dims_of(c.blocks[i - 1].out));
      if ((i - 1) % 2 == 1) add_into(w.d_block_out[i - 1], d_features[(i - 1) / 2 + 1]);
      blocks[i].backward(c.blocks[i - 1].out, w.d_block_out[i], &w.d_block_out[i - 1], c.blocks[i], w.stage[i / 2],
                         cols);
    }
    resize_zero(w.d_pool, dims_of(c.pool));
    blocks[0].backward(c.pool, w.d_block_out[0], &w.d_pool, c.blocks[0], w.stage[0], cols);
    if (d_stem) {
      check(!d_features[0], "ResNetEncoder backward: feature 0's gradient given twice");
      expect_shape(*d_stem, dims_of(c.stem), "ResNetEncoder backward: d_stem");
    } else {
      resize_zero(w.d_stem, dims_of(c.stem));
      add_into(w.d_stem, d_features[0]);
      d_stem = &w.d_stem;
    }
    maxpool.backward(w.d_pool, *d_stem, c.pool_cache);
    relu_mask_inplace(c.stem, *d_stem);
    bn1.backward(c.conv1_out, *d_stem, d_stem, c.b1, false);  // in place: d of conv1's output
    conv1.backward(x, *d_stem, dx, cols);
  }

  /// Runs on `w` instead of its own gradient workspace while `w` is set (null: its own again).
  /// Encoders of one width that never run at once on images of one size may share one
  /// (SharedNetScratch); a copy of the encoder starts on its own.
  void share_workspace(ResNetEncoderWorkspace<T>* w) { shared_.ptr = w; }
  ResNetEncoderWorkspace<T>& workspace() { return shared_.ptr ? *shared_.ptr : work_; }

 private:
  Scratch<ResNetEncoderWorkspace<T>> work_;
  ConvScratch<T> cols_;  // used only by the forms without a `cols` argument
  ScratchLink<ResNetEncoderWorkspace<T>> shared_;
};

/// Scratch that networks with a ResNet encoder (DepthNet, PoseNet) can share while they never
/// run at once, as the calls of one thread in train::TrainStep: the buffers of their
/// convolutions (any shapes: each buffer grows to the largest request) and, for encoders of one
/// width on images of one size, the encoder's gradient workspace. The networks' own scratch
/// then stays empty. Contents between calls are unspecified, as with each network's own.
template <typename T>
struct SharedNetScratch {
  ConvScratch<T> cols;
  ResNetEncoderWorkspace<T> encoder;
};

/// A network's own convolution buffers and its link to a SharedNetScratch (DepthNet, PoseNet):
/// cols() is the shared buffers while linked, its own otherwise. A copy starts unlinked and empty.
template <typename T>
class NetScratch {
 public:
  ConvScratch<T>& cols() { return shared_.ptr ? shared_.ptr->cols : own_; }
  /// Links the network to `s` (null: its own scratch again): the convolutions' buffers, and with
  /// `encoder_too` its `encoder`'s gradient workspace (only for encoders of one width on images of
  /// one size). Networks that never run at once may share one SharedNetScratch
  /// (train::TrainStep: the calls of one thread).
  void share(SharedNetScratch<T>* s, ResNetEncoder<T>& encoder, bool encoder_too) {
    shared_.ptr = s;
    encoder.share_workspace(s && encoder_too ? &s->encoder : nullptr);
  }

 private:
  ConvScratch<T> own_;  // the im2col columns of every conv, encoder included
  ScratchLink<SharedNetScratch<T>> shared_;
};

}  // namespace nn
}  // namespace coprou
