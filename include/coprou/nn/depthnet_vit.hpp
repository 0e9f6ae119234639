// The paper's DepthNet (SPEC §4): the frozen DINOv2 ViT-S/14 backbone (nn/vit.hpp) and the
// trained two-branch DPT head (nn/dpt.hpp), under the released state_dict names `pretrained.*`
// and `depth_head.*` (so weight files written by the release load through the visitor).
//   feats = pretrained(x)  (blocks 2, 5, 8, 11, final-normed);  out = depth_head(feats, Ho×Wo)
//   out [B,2,Ho,Wo]: channel 0 the disparity sigmoid s, 1 the uncertainty Σ; depth 1/(10 s + 0.01)
//   (split_depth_sigma_forward in nn/depthnet.hpp, the same contract as the CNN DepthNet).
// Input: x [B,3,H,W], H and W multiples of 14, prepared as released (io/image_prep_vit.hpp).
// Backward runs through the head only (the backbone is frozen).
#pragma once

#include <string>

#include "coprou/nn/dpt.hpp"
#include "coprou/nn/vit.hpp"

namespace coprou {
namespace nn {

template <typename T>
struct VitDepthNetCache {
  VitFeatures<T> vit;
  DptCache<T> head;
  const Tensor4<T>& output() const { return head.out; }
};

template <typename T>
class VitDepthNet {
 public:
  Vit<T> pretrained;
  DptHead<T> depth_head;

  /// The released `vits` configuration: features 64, out_channels 48, 96, 192, 384.
  VitDepthNet() : pretrained(384, 12, 6), depth_head(384, 64, {{48, 96, 192, 384}}) {}
  VitDepthNet(Vit<T> backbone, DptHead<T> head) : pretrained(std::move(backbone)), depth_head(std::move(head)) {}

  /// The backbone alone under its released names (`pretrained.*`): a module for
  /// nn::load_weights / save_weights of a file that holds only the backbone.
  struct BackboneView {
    Vit<T>& vit;
    void visit(const std::string& prefix, const ParamVisitor<T>& fn) { vit.visit(prefix + "pretrained.", fn); }
  };
  BackboneView backbone() { return BackboneView{pretrained}; }

  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    backbone().visit(prefix, fn);
    depth_head.visit(prefix + "depth_head.", fn);
  }

  // x [B,3,H,W] → c.output() [B,2,Ho,Wo]
  void forward(const Tensor4<T>& x, Index Ho, Index Wo, VitDepthNetCache<T>& c, const VitTap<T>& tap = {}) {
    pretrained.forward(x, c.vit, tap);
    depth_head.forward(c.vit.feat, Ho, Wo, c.head);
  }
  void forward(const Tensor4<T>& x, VitDepthNetCache<T>& c) { forward(x, x.dimension(2), x.dimension(3), c); }

  /// d_out [B,2,Ho,Wo]: accumulates into the head's parameter gradients.
  void backward(const Tensor4<T>& d_out, VitDepthNetCache<T>& c) {
    depth_head.backward(c.vit.feat, d_out, {{nullptr, nullptr, nullptr, nullptr}}, c.head);
  }
};

}  // namespace nn
}  // namespace coprou
