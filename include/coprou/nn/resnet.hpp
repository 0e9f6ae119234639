// ResNet-18 pieces (torchvision's layout and names): BasicBlock and the encoder.
//   BasicBlock:  a1 = ReLU(bn1(conv1₃ₓ₃/s(x))),  u2 = bn2(conv2₃ₓ₃(a1)),
//                identity = x, or downsample.1(downsample.0₁ₓ₁/s(x)) when s = 2 or Cin ≠ C,
//                out = ReLU(u2 + identity)
//   encoder:     stem = ReLU(bn1(conv1₇ₓ₇/2(x))), pool = maxpool₃ₓ₃/2(stem),
//                layer1 … layer4 of two blocks each (C = 64, 128, 256, 512 × width)
//   Features, as Monodepth2's ResnetEncoder returns them: [stem, layer1, layer2, layer3, layer4].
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

/// Activations and scratch of one BasicBlock call.
template <typename T>
struct BasicBlockCache {
  Conv2dCache<T> c1, c2, cd;
  BatchNormCache<T> b1, b2, bd;
  Tensor4<T> t1, a1, t2, u2, td, ud, out;  // conv1, ReLU(bn1), conv2, bn2, ds conv, ds bn, output
  Tensor4<T> d_sum, d_t2, d_a1, d_t1, d_td;  // gradient scratch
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

  // x [B,Cin,H,W] → cache.out [B,C,H/s,W/s]
  void forward(const Tensor4<T>& x, BasicBlockCache<T>& c) {
    conv1.forward(x, c.t1, c.c1);
    bn1.forward(c.t1, c.a1, c.b1);
    relu_inplace(c.a1);
    conv2.forward(c.a1, c.t2, c.c2);
    bn2.forward(c.t2, c.u2, c.b2);
    ensure_shape(c.out, dims_of(c.u2));
    const T* id = x.data();
    if (has_downsample) {
      down_conv.forward(x, c.td, c.cd);
      down_bn.forward(c.td, c.ud, c.bd);
      id = c.ud.data();
    } else {
      check(x.size() == c.u2.size(), "BasicBlock: identity shape mismatch");
    }
    const T* u = c.u2.data();
    T* o = c.out.data();
    detail::elementwise<T>(c.out.size(), [&](Index i) {
      const T s = u[i] + id[i];
      o[i] = s > T(0) ? s : T(0);
    });
  }

  // d_out [B,C,Ho,Wo]; accumulates into parameter gradients and (if given) dx [B,Cin,H,W].
  void backward(const Tensor4<T>& x, const Tensor4<T>& d_out, Tensor4<T>* dx, BasicBlockCache<T>& c) {
    ensure_shape(c.d_sum, dims_of(c.out));
    const T *o = c.out.data(), *g = d_out.data();
    T* ds = c.d_sum.data();
    detail::elementwise<T>(c.out.size(), [&](Index i) { ds[i] = o[i] > T(0) ? g[i] : T(0); });
    resize_zero(c.d_t2, dims_of(c.t2));
    bn2.backward(c.d_sum, &c.d_t2, c.b2);
    resize_zero(c.d_a1, dims_of(c.a1));
    conv2.backward(c.a1, c.d_t2, &c.d_a1, c.c2);
    relu_mask_inplace(c.a1, c.d_a1);
    resize_zero(c.d_t1, dims_of(c.t1));
    bn1.backward(c.d_a1, &c.d_t1, c.b1);
    conv1.backward(x, c.d_t1, dx, c.c1);
    if (has_downsample) {
      resize_zero(c.d_td, dims_of(c.td));
      down_bn.backward(c.d_sum, &c.d_td, c.bd);
      down_conv.backward(x, c.d_td, dx, c.cd);
    } else if (dx) {
      T* d = dx->data();
      detail::elementwise<T>(dx->size(), [&](Index i) { d[i] += ds[i]; });
    }
  }
};

/// Activations and scratch of one encoder call.
template <typename T>
struct ResNetEncoderCache {
  Conv2dCache<T> c1;
  BatchNormCache<T> b1;
  MaxPoolCache<T> pool_cache;
  Tensor4<T> conv1_out, stem, pool;
  std::array<BasicBlockCache<T>, 8> blocks;
  std::array<Tensor4<T>, 8> d_block_out;  // gradient scratch: d(output of block i)
  Tensor4<T> d_pool, d_stem, d_conv1;
  /// Features [stem, layer1, layer2, layer3, layer4].
  const Tensor4<T>& feature(int i) const { return i == 0 ? stem : blocks[2 * i - 1].out; }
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

  // x [B,Cin,H,W] → features in the cache (stem [B,c0,H/2,W/2] … layer4 [B,8c0,H/32,W/32])
  void forward(const Tensor4<T>& x, ResNetEncoderCache<T>& c) {
    conv1.forward(x, c.conv1_out, c.c1);
    bn1.forward(c.conv1_out, c.stem, c.b1);
    relu_inplace(c.stem);
    maxpool.forward(c.stem, c.pool, c.pool_cache);
    for (int i = 0; i < 8; ++i) blocks[i].forward(i == 0 ? c.pool : c.blocks[i - 1].out, c.blocks[i]);
  }

  /// d_features[i] is the gradient of feature i or null (no gradient there); accumulates into
  /// parameter gradients and (if given) dx.
  void backward(const Tensor4<T>& x, const std::array<const Tensor4<T>*, 5>& d_features, Tensor4<T>* dx,
                ResNetEncoderCache<T>& c) {
    auto add_into = [](Tensor4<T>& dst, const Tensor4<T>* src) {
      if (!src) return;
      check_shape(*src, dims_of(dst), "ResNetEncoder backward: feature gradient");
      T* d = dst.data();
      const T* s = src->data();
      detail::elementwise<T>(dst.size(), [&](Index i) { d[i] += s[i]; });
    };
    resize_zero(c.d_block_out[7], dims_of(c.blocks[7].out));
    add_into(c.d_block_out[7], d_features[4]);
    for (int i = 7; i >= 1; --i) {
      resize_zero(c.d_block_out[i - 1], dims_of(c.blocks[i - 1].out));
      if ((i - 1) % 2 == 1) add_into(c.d_block_out[i - 1], d_features[(i - 1) / 2 + 1]);
      blocks[i].backward(c.blocks[i - 1].out, c.d_block_out[i], &c.d_block_out[i - 1], c.blocks[i]);
    }
    resize_zero(c.d_pool, dims_of(c.pool));
    blocks[0].backward(c.pool, c.d_block_out[0], &c.d_pool, c.blocks[0]);
    resize_zero(c.d_stem, dims_of(c.stem));
    add_into(c.d_stem, d_features[0]);
    maxpool.backward(c.d_pool, c.d_stem, c.pool_cache);
    relu_mask_inplace(c.stem, c.d_stem);
    resize_zero(c.d_conv1, dims_of(c.conv1_out));
    bn1.backward(c.d_stem, &c.d_conv1, c.b1);
    conv1.backward(x, c.d_conv1, dx, c.c1);
  }
};

}  // namespace nn
}  // namespace coprou
