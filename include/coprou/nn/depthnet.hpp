// CNN DepthNet (SPEC §4): SC-Depth's DispResNet — the ResNet-18 encoder (features f0 … f4) and
// Monodepth2's decoder — with a two-channel output (disparity sigmoid s and uncertainty Σ).
//   x₅ = f4;  for i = 4 … 0:
//     u = ELU(upconv(i,0)(x_{i+1}))                       // 3×3 reflection-padded conv + bias
//     x_i = ELU(upconv(i,1)([nearest×2(u) ; f_{i−1}]))    // skip f_{i−1} only for i > 0
//     out_i = sigmoid(dispconv(i)(x_i))                    // [B,2,H/2^i,W/2^i], i < num_scales
//   depth = 1/(10·s + 0.01) with s = out_0[:,0], Σ = out_0[:,1]            (SPEC §2)
// Decoder channels 16, 32, 64, 128, 256 and encoder channels 64, 64, 128, 256, 512, all scaled
// by the width multiplier. H and W must be multiples of 32.
// State-dict names (the released ModuleList order): upconv(i,j) is `decoder.decoder.<2(4−i)+j>`
// (a ConvBlock: `.conv.conv.weight|bias`), dispconv(s) is `decoder.decoder.<10+s>`
// (a Conv3x3: `.conv.weight|bias`); the encoder is `encoder.encoder.*`.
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
    Conv2dCache<T> c0, c1, cd;
    Tensor4<T> u, up, cat, x, out;  // ELU(upconv0), upsampled, concatenated, ELU(upconv1), sigmoid
    Tensor4<T> d_x, d_t1, d_cat, d_up, d_t0, d_dout;
  };
  std::array<Level, 5> level;
  std::array<Tensor4<T>, 5> d_feat;
  /// Sigmoid outputs at scale i ([B,2,H/2^i,W/2^i]): channel 0 the disparity s, 1 the Σ.
  const Tensor4<T>& output(int scale = 0) const { return level[scale].out; }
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

  // x [B,3,H,W] (normalised image) → c.output(s) for s < num_scales
  void forward(const Tensor4<T>& x, DepthNetCache<T>& c) {
    check(x.dimension(1) == 3, "DepthNet: input has ", x.dimension(1), " channels, expected 3");
    check(x.dimension(2) % 32 == 0 && x.dimension(3) % 32 == 0, "DepthNet: input size ", x.dimension(3), "x",
          x.dimension(2), " is not a multiple of 32");
    encoder.forward(x, c.enc);
    for (int i = 4; i >= 0; --i) {
      auto& L = c.level[i];
      const Tensor4<T>& in = i == 4 ? c.enc.feature(4) : c.level[i + 1].x;
      upconv[i][0].forward(in, L.u, L.c0);
      elu_inplace(L.u);
      upsample_nearest_forward(L.u, L.up, 2);
      const Tensor4<T>* cat = &L.up;
      if (i > 0) {
        concat_channels_forward(L.up, c.enc.feature(i - 1), L.cat);
        cat = &L.cat;
      }
      upconv[i][1].forward(*cat, L.x, L.c1);
      elu_inplace(L.x);
      if (i < num_scales) {
        dispconv[i].forward(L.x, L.out, L.cd);
        sigmoid_inplace(L.out);
      }
    }
  }

  /// d_out[s]: gradient of output(s) or null; accumulates into parameter gradients and (if
  /// given) dx.
  void backward(const Tensor4<T>& x, const std::array<const Tensor4<T>*, 4>& d_out, Tensor4<T>* dx,
                DepthNetCache<T>& c) {
    for (int i = 0; i < 5; ++i) resize_zero(c.d_feat[i], dims_of(c.enc.feature(i)));
    for (int i = 0; i < 5; ++i) resize_zero(c.level[i].d_x, dims_of(c.level[i].x));
    for (int i = 0; i <= 4; ++i) {  // level 0 ran last, so its gradient is complete first
      auto& L = c.level[i];
      if (i < num_scales && d_out[i]) {
        check_shape(*d_out[i], dims_of(L.out), "DepthNet backward: d_out");
        resize_zero(L.d_dout, dims_of(L.out));
        sigmoid_backward(L.out, *d_out[i], L.d_dout);
        dispconv[i].backward(L.x, L.d_dout, &L.d_x, L.cd);
      }
      resize_zero(L.d_t1, dims_of(L.x));
      elu_backward(L.x, L.d_x, L.d_t1);
      const Tensor4<T>& cat = i > 0 ? L.cat : L.up;
      resize_zero(L.d_up, dims_of(L.up));
      if (i > 0) {
        resize_zero(L.d_cat, dims_of(L.cat));
        upconv[i][1].backward(cat, L.d_t1, &L.d_cat, L.c1);
        concat_channels_backward(L.d_cat, &L.d_up, &c.d_feat[i - 1], L.up.dimension(1));
      } else {
        upconv[i][1].backward(cat, L.d_t1, &L.d_up, L.c1);
      }
      resize_zero(L.d_t0, dims_of(L.u));
      upsample_nearest_backward(L.d_up, L.d_t0, 2);
      elu_mask_inplace(L.u, L.d_t0);
      const Tensor4<T>& in = i == 4 ? c.enc.feature(4) : c.level[i + 1].x;
      Tensor4<T>& d_in = i == 4 ? c.d_feat[4] : c.level[i + 1].d_x;
      upconv[i][0].backward(in, L.d_t0, &d_in, L.c0);
    }
    encoder.backward(x, {&c.d_feat[0], &c.d_feat[1], &c.d_feat[2], &c.d_feat[3], &c.d_feat[4]}, dx, c.enc);
  }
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
