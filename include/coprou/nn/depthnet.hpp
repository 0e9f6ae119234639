// CNN DepthNet (SPEC §4): SC-Depth's DispResNet — the ResNet-18 encoder (features f0 … f4) and
// Monodepth2's decoder — with a two-channel output (disparity sigmoid s and uncertainty Σ).
//   x₅ = f4;  for i = 4 … 0:
//     u = ELU(upconv(i,0)(x_{i+1}))                       // 3×3 reflection-padded conv + bias
//     x_i = ELU(upconv(i,1)([nearest(u) ; f_{i−1}]))      // skip f_{i−1} only for i > 0
//     out_i = sigmoid(dispconv(i)(x_i))                    // [B,2,H_i,W_i], i < num_scales
//   depth = 1/(10·s + 0.01) with s = out_0[:,0], Σ = out_0[:,1]            (SPEC §2)
// Any input size: `nearest` upsamples u to the size of the skip f_{i−1} it is concatenated with
// (to H×W for i = 0), as Monodepth2-style decoders do with F.interpolate(size=…): PyTorch's
// nearest rule src = min(⌊dst·(in/out)⌋, in − 1) (nn/upsample.hpp). The encoder rounds every
// halving up, so H_i = ⌈H/2^i⌉ (H_0 = H) and f_{i−1} is at ⌈H/2^i⌉ too; at multiples of 32 every
// step is an exact ×2 and the results are those of the released fixed ×2 decoder, bit for bit.
// Reflection padding at a spatial size of 1 (e.g. H = 32 gives a 1-row f4, or H ≤ 16 a 1-row f3)
// is undefined in PyTorch; coprou replicates the only cell there (nn/conv.hpp).
// Decoder channels 16, 32, 64, 128, 256 and encoder channels 64, 64, 128, 256, 512, all scaled
// by the width multiplier.
// State-dict names (the released ModuleList order): upconv(i,j) is `decoder.decoder.<2(4−i)+j>`
// (a ConvBlock: `.conv.conv.weight|bias`), dispconv(s) is `decoder.decoder.<10+s>`
// (a Conv3x3: `.conv.weight|bias`); the encoder is `encoder.encoder.*`.
// Memory: a cache holds what backward reads (nn/resnet.hpp for the encoder; per level u, the
// input of upconv(i,1), x_i and out_i); the im2col columns, the upsampled u before its
// concatenation and all gradient temporaries are one set per network, shared by every call, so
// calls of one network run one at a time (a forward or backward never overlaps another's).
#pragma once

#include <array>
#include <string>

#include "coprou/nn/activations.hpp"
#include "coprou/nn/resnet.hpp"
#include "coprou/nn/upsample.hpp"

namespace coprou {
namespace nn {

template <typename T>
struct DepthNetCache {
  ResNetEncoderCache<T> enc;
  struct Level {
    // ELU(upconv0); the input of upconv1 ([nearest(u) ; f_{i−1}], or nearest(u) alone at i = 0);
    // ELU(upconv1); sigmoid(dispconv)
    Tensor4<T> u, cat, x, out;
  };
  std::array<Level, 5> level;
  /// Sigmoid outputs at scale i ([B,2,⌈H/2^i⌉,⌈W/2^i⌉]): channel 0 the disparity s, 1 the Σ.
  const Tensor4<T>& output(int scale = 0) const { return level[scale].out; }
};

/// Scratch of the decoder, shared by the calls of one DepthNet.
template <typename T>
struct DepthNetWorkspace {
  struct Level {
    NearestCache nearest;  // source indices of nearest(u), written straight into the concatenation
    Tensor4<T> d_x, d_cat, d_u, d_dout;  // backward (d_cat: of upconv1's input, nearest(u) and skip)
  };
  std::array<Level, 5> level;
  std::array<Tensor4<T>, 5> d_feat;
};

template <typename T>
class DepthNet {
 public:
  double width = 1.0;
  int num_scales = 4;
  ResNetEncoder<T> encoder;
  std::array<std::array<Conv2d<T>, 2>, 5> upconv;  // upconv[i][j]
  std::array<Conv2d<T>, 4> dispconv;
  std::array<Index, 5> num_ch_dec{};

  DepthNet() : DepthNet(1.0) {}
  explicit DepthNet(double width_, int scales = 4) : width(width_), num_scales(scales), encoder(3, width_) {
    check(scales >= 1 && scales <= 4, "DepthNet: num_scales must be 1 to 4, got ", scales);
    const Index base[5] = {16, 32, 64, 128, 256};
    for (int i = 0; i < 5; ++i) num_ch_dec[i] = scaled_channels(base[i], width);
    for (int i = 4; i >= 0; --i) {
      const Index in0 = i == 4 ? encoder.num_ch[4] : num_ch_dec[i + 1];
      upconv[i][0] = Conv2d<T>(in0, num_ch_dec[i], 3, 1, 1, true, Padding::reflect);
      const Index in1 = num_ch_dec[i] + (i > 0 ? encoder.num_ch[i - 1] : 0);
      upconv[i][1] = Conv2d<T>(in1, num_ch_dec[i], 3, 1, 1, true, Padding::reflect);
    }
    for (int s = 0; s < num_scales; ++s) dispconv[s] = Conv2d<T>(num_ch_dec[s], 2, 3, 1, 1, true, Padding::reflect);
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    encoder.visit(prefix + "encoder.encoder.", fn);
    for (int i = 4; i >= 0; --i)
      for (int j = 0; j < 2; ++j)
        upconv[i][j].visit(prefix + "decoder.decoder." + std::to_string(2 * (4 - i) + j) + ".conv.conv.", fn);
    for (int s = 0; s < num_scales; ++s)
      dispconv[s].visit(prefix + "decoder.decoder." + std::to_string(10 + s) + ".conv.", fn);
  }
  void set_training(bool on) { encoder.set_training(on); }
  /// fn(bn) for each BatchNorm2d (the encoder's), in visit order.
  template <typename Fn>
  void for_each_batchnorm(Fn&& fn) {
    encoder.for_each_batchnorm(fn);
  }

  // x [B,3,H,W] (normalised image, any H, W ≥ 1) → c.output(s) for s < num_scales
  void forward(const Tensor4<T>& x, DepthNetCache<T>& c) {
    check(x.dimension(1) == 3, "DepthNet: input has ", x.dimension(1), " channels, expected 3");
    encoder.forward(x, c.enc, cols());
    for (int i = 4; i >= 0; --i) {
      auto& L = c.level[i];
      auto& S = work_.level[i];
      const Tensor4<T>& in = i == 4 ? c.enc.feature(4) : c.level[i + 1].x;
      upconv[i][0].forward(in, L.u, cols());
      elu_inplace(L.u);
      if (i > 0)
        upsample_nearest_concat_forward(L.u, c.enc.feature(i - 1), L.cat, S.nearest);
      else
        upsample_nearest_to_forward(L.u, L.cat, x.dimension(2), x.dimension(3), S.nearest);
      upconv[i][1].forward(L.cat, L.x, cols());
      elu_inplace(L.x);
      if (i < num_scales) {
        dispconv[i].forward(L.x, L.out, cols());
        sigmoid_inplace(L.out);
      }
    }
  }

  /// d_out[s]: gradient of output(s) or null; accumulates into parameter gradients and (if
  /// given) dx.
  void backward(const Tensor4<T>& x, const std::array<const Tensor4<T>*, 4>& d_out, Tensor4<T>* dx,
                DepthNetCache<T>& c) {
    auto& w = work_;
    for (int i = 0; i < 5; ++i) resize_zero(w.d_feat[i], dims_of(c.enc.feature(i)));
    for (int i = 0; i < 5; ++i) resize_zero(w.level[i].d_x, dims_of(c.level[i].x));
    for (int i = 0; i <= 4; ++i) {  // level 0 ran last, so its gradient is complete first
      auto& L = c.level[i];
      auto& S = w.level[i];
      if (i < num_scales && d_out[i]) {
        expect_shape(*d_out[i], dims_of(L.out), "DepthNet backward: d_out");
        resize_zero(S.d_dout, dims_of(L.out));
        sigmoid_backward(L.out, *d_out[i], S.d_dout);
        dispconv[i].backward(L.x, S.d_dout, &S.d_x, cols());
      }
      elu_mask_inplace(L.x, S.d_x);  // d_x is complete: d(upconv1 output) in place
      upconv[i][1].backward(L.cat, S.d_x, &S.d_cat, cols(), false);  // overwrites d_cat
      resize_zero(S.d_u, dims_of(L.u));
      upsample_nearest_concat_backward(S.d_cat, S.d_u, i > 0 ? &w.d_feat[i - 1] : nullptr, S.nearest);
      elu_mask_inplace(L.u, S.d_u);
      const Tensor4<T>& in = i == 4 ? c.enc.feature(4) : c.level[i + 1].x;
      Tensor4<T>& d_in = i == 4 ? w.d_feat[4] : w.level[i + 1].d_x;
      upconv[i][0].backward(in, S.d_u, &d_in, cols());
    }
    // d_feat[0] is spent here: the encoder takes it over as the stem's gradient
    encoder.backward(x, {nullptr, &w.d_feat[1], &w.d_feat[2], &w.d_feat[3], &w.d_feat[4]}, dx, c.enc, cols(),
                     &w.d_feat[0]);
  }

  /// Runs on `s` instead of its own scratch while `s` is set (null: its own again): NetScratch::share.
  void share_scratch(SharedNetScratch<T>* s, bool encoder_too) { scratch_.share(s, encoder, encoder_too); }

 private:
  ConvScratch<T>& cols() { return scratch_.cols(); }
  Scratch<DepthNetWorkspace<T>> work_;
  NetScratch<T> scratch_;  // the im2col columns of every conv, encoder included
};

/// depth = 1/(10·s + 0.01), Σ = out[:,1]: out [B,2,H,W] → depth, sigma [B,1,H,W].
template <typename T>
void split_depth_sigma_forward(const Tensor4<T>& out, Tensor4<T>& depth, Tensor4<T>& sigma) {
  const Index B = out.dimension(0), HW = out.dimension(2) * out.dimension(3);
  check(out.dimension(1) == 2, "split_depth_sigma: expected 2 channels, got ", out.dimension(1));
  ensure_shape(depth, {B, 1, out.dimension(2), out.dimension(3)});
  ensure_shape(sigma, {B, 1, out.dimension(2), out.dimension(3)});
  for (Index b = 0; b < B; ++b)
    for (Index i = 0; i < HW; ++i) {
      depth.data()[b * HW + i] = T(1) / (T(10) * out.data()[b * 2 * HW + i] + T(0.01));
      sigma.data()[b * HW + i] = out.data()[(b * 2 + 1) * HW + i];
    }
}

/// Accumulates into d_out [B,2,H,W]:  ∂depth/∂s = −10·depth²,  ∂Σ/∂out₁ = 1.
template <typename T>
void split_depth_sigma_backward(const Tensor4<T>& depth, const Tensor4<T>* d_depth, const Tensor4<T>* d_sigma,
                                Tensor4<T>& d_out) {
  const Index B = d_out.dimension(0), HW = d_out.dimension(2) * d_out.dimension(3);
  for (Index b = 0; b < B; ++b)
    for (Index i = 0; i < HW; ++i) {
      const T D = depth.data()[b * HW + i];
      if (d_depth) d_out.data()[b * 2 * HW + i] += T(-10) * D * D * d_depth->data()[b * HW + i];
      if (d_sigma) d_out.data()[(b * 2 + 1) * HW + i] += d_sigma->data()[b * HW + i];
    }
}

}  // namespace nn
}  // namespace coprou
