// PoseNet (SPEC §4, parity/posenet-s3/README.md): ResNet-18 on the stacked pair
// [I_t ; I_t+1] (6 channels), then the decoder
//   squeeze = ReLU(net.0₁ₓ₁(layer4)), p0 = ReLU(net.1₃ₓ₃(squeeze)), p1 = ReLU(net.2₃ₓ₃(p0)),
//   posemap = net.3₁ₓ₁(p1)                                        // [B,6,h,w]
//   pose = 0.01 · mean_{h,w}(posemap)                             // [B,6] = [tx ty tz rx ry rz]
// Names: `encoder.encoder.*` (torchvision), `decoder.net.0..3.*`. The width multiplier scales
// every channel count (1.0 = the released network). Any input size (the encoder rounds each
// halving up; the decoder's padding is zeros). Memory: a cache holds what backward reads (and
// the posemap, for parity checks); im2col columns and gradient temporaries are one set per
// network, shared by its calls, which therefore run one at a time.
#pragma once

#include <string>

#include "coprou/nn/resnet.hpp"

namespace coprou {
namespace nn {

template <typename T>
struct PoseNetCache {
  ResNetEncoderCache<T> enc;
  Tensor4<T> squeeze, pose0, pose1, posemap;  // ReLU outputs (backward reads them), net.3's output
  Tensor2<T> pose;                            // [B,6]
};

/// Gradient scratch of the PoseNet, shared by its calls.
template <typename T>
struct PoseNetWorkspace {
  Tensor4<T> d_posemap, d_pose1, d_pose0, d_squeeze, d_layer4;
  Tensor2<T> d_mean;
};

template <typename T>
class PoseNet {
 public:
  static constexpr double kPoseScale = 0.01;
  double width = 1.0;
  ResNetEncoder<T> encoder;
  Conv2d<T> squeeze, pose0, pose1, pose2;  // decoder.net.0 … decoder.net.3

  PoseNet() : PoseNet(1.0) {}
  explicit PoseNet(double width_) : width(width_), encoder(6, width_) {
    const Index c4 = encoder.num_ch[4], cd = scaled_channels(256, width);
    squeeze = Conv2d<T>(c4, cd, 1, 1, 0, true);
    pose0 = Conv2d<T>(cd, cd, 3, 1, 1, true);
    pose1 = Conv2d<T>(cd, cd, 3, 1, 1, true);
    pose2 = Conv2d<T>(cd, 6, 1, 1, 0, true);
  }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    encoder.visit(prefix + "encoder.encoder.", fn);
    squeeze.visit(prefix + "decoder.net.0.", fn);
    pose0.visit(prefix + "decoder.net.1.", fn);
    pose1.visit(prefix + "decoder.net.2.", fn);
    pose2.visit(prefix + "decoder.net.3.", fn);
  }
  void set_training(bool on) { encoder.set_training(on); }
  /// fn(bn) for each BatchNorm2d (the encoder's), in visit order.
  template <typename Fn>
  void for_each_batchnorm(Fn&& fn) {
    encoder.for_each_batchnorm(fn);
  }

  // x [B,6,H,W] (frame t in channels 0-2, frame t+1 in 3-5) → c.pose [B,6]
  const Tensor2<T>& forward(const Tensor4<T>& x, PoseNetCache<T>& c) {
    check(x.dimension(1) == 6, "PoseNet: input has ", x.dimension(1), " channels, expected 6");
    encoder.forward(x, c.enc, cols());
    squeeze.forward(c.enc.feature(4), c.squeeze, cols());
    relu_inplace(c.squeeze);
    pose0.forward(c.squeeze, c.pose0, cols());
    relu_inplace(c.pose0);
    pose1.forward(c.pose0, c.pose1, cols());
    relu_inplace(c.pose1);
    pose2.forward(c.pose1, c.posemap, cols());
    spatial_mean_forward(c.posemap, c.pose);
    for (Index i = 0; i < c.pose.size(); ++i) c.pose.data()[i] *= T(kPoseScale);
    return c.pose;
  }

  // d_pose [B,6]; accumulates into parameter gradients and (if given) dx [B,6,H,W].
  void backward(const Tensor4<T>& x, const Tensor2<T>& d_pose, Tensor4<T>* dx, PoseNetCache<T>& c) {
    expect_shape(d_pose, dims_of(c.pose), "PoseNet backward: d_pose");
    auto& w = work_;
    ensure_shape(w.d_mean, dims_of(d_pose));
    for (Index i = 0; i < d_pose.size(); ++i) w.d_mean.data()[i] = d_pose.data()[i] * T(kPoseScale);
    resize_zero(w.d_posemap, dims_of(c.posemap));
    spatial_mean_backward(w.d_mean, w.d_posemap);
    resize_zero(w.d_pose1, dims_of(c.pose1));
    pose2.backward(c.pose1, w.d_posemap, &w.d_pose1, cols());
    relu_mask_inplace(c.pose1, w.d_pose1);
    resize_zero(w.d_pose0, dims_of(c.pose0));
    pose1.backward(c.pose0, w.d_pose1, &w.d_pose0, cols());
    relu_mask_inplace(c.pose0, w.d_pose0);
    resize_zero(w.d_squeeze, dims_of(c.squeeze));
    pose0.backward(c.squeeze, w.d_pose0, &w.d_squeeze, cols());
    relu_mask_inplace(c.squeeze, w.d_squeeze);
    resize_zero(w.d_layer4, dims_of(c.enc.feature(4)));
    squeeze.backward(c.enc.feature(4), w.d_squeeze, &w.d_layer4, cols());
    encoder.backward(x, {nullptr, nullptr, nullptr, nullptr, &w.d_layer4}, dx, c.enc, cols());
  }

  /// Runs on `s` instead of its own scratch while `s` is set (null: its own again): NetScratch::share.
  void share_scratch(SharedNetScratch<T>* s, bool encoder_too) { scratch_.share(s, encoder, encoder_too); }

 private:
  ConvScratch<T>& cols() { return scratch_.cols(); }
  Scratch<PoseNetWorkspace<T>> work_;
  NetScratch<T> scratch_;  // the im2col columns of every conv, encoder included
};

}  // namespace nn
}  // namespace coprou
