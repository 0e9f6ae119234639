// The trained model: the DepthNet and the PoseNet as one module, so zeroing, clipping, AdamW and
// checkpoints see one parameter list. Names are `posenet/<key>` and `depthnet/<key>` with each
// network's released state_dict key (the hash names of parity/train-step-s7), PoseNet first as in
// the release's `list(pose_net.parameters()) + list(disp_net.parameters())`.
//
// "Scales": the DepthNet always has the released four output heads (so its weights load into the
// released DispResNet), but training uses head 0 only, as the release does with max_scales 1. The
// objective's `loss.scales` is the only multi-scale option: an image pyramid of the whole objective
// built from head 0's full-resolution depth (loss/pyramid.hpp). Released checkpoints with 1 to 4
// heads load either way.
//
// VitVoModel: the paper's DepthNet instead (model.depth_arch = vits-dpt): the frozen ViT-S/14
// backbone and the trained DPT head (nn/depthnet_vit.hpp). Its visitor lists what training
// changes: the PoseNet and `depthnet/depth_head.*`. The backbone's 22 M weights are loaded from
// a file at the start of every run (they never change, so checkpoints do not hold them);
// `depth` as a whole (`pretrained.*` and `depth_head.*`) is what RUN/final/depthnet.safetensors
// holds, the file `coprou depth --arch vits-dpt` reads.
#pragma once

#include <string>

#include "coprou/core/error.hpp"
#include "coprou/io/image_prep_vit.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/depthnet_vit.hpp"
#include "coprou/nn/posenet.hpp"

namespace coprou {
namespace train {

template <typename T>
struct VoModel {
  nn::PoseNet<T> pose;
  nn::DepthNet<T> depth;

  VoModel() : VoModel(1.0, 1.0) {}
  VoModel(double depth_width, double pose_width, int depth_heads = 4)
      : pose(pose_width), depth(depth_width, depth_heads) {}

  static constexpr const char* kPosePrefix = "posenet/";
  static constexpr const char* kDepthPrefix = "depthnet/";

  void visit(const std::string& prefix, const nn::ParamVisitor<T>& fn) {
    pose.visit(prefix + kPosePrefix, fn);
    depth.visit(prefix + kDepthPrefix, fn);
  }
  void set_training(bool on) {
    pose.set_training(on);
    depth.set_training(on);
  }
  bool training() const { return pose.encoder.bn1.training; }
};

template <typename T>
struct VitVoModel {
  nn::PoseNet<T> pose;
  nn::VitDepthNet<T> depth;  ///< depth.pretrained frozen, depth.depth_head trained

  int net_width = 0, net_height = 0;  ///< the backbone's input size (multiples of 14)

  VitVoModel(double pose_width, int net_width_, int net_height_)
      : pose(pose_width), net_width(net_width_), net_height(net_height_) {
    check(net_width > 0 && net_height > 0 && net_width % 14 == 0 && net_height % 14 == 0,
          "ViT DepthNet: the input size must be multiples of 14, got ", net_width, "x", net_height);
  }

  /// The backbone's features of one image (B = 1): resized to the input size and normalised as
  /// released (io/image_prep_vit.hpp). `x` is scratch.
  void backbone_features(const Image8& img, Tensor4<T>& x, nn::VitFeatures<T>& out) {
    ensure_shape(x, {1, 3, net_height, net_width});
    prepare_vit_input<T>(img, net_width, net_height, x.data());
    depth.pretrained.forward(x, out);
  }

  static constexpr const char* kPosePrefix = "posenet/";
  static constexpr const char* kDepthPrefix = "depthnet/";

  /// The trained part: the PoseNet and the DPT head (not the frozen backbone).
  void visit(const std::string& prefix, const nn::ParamVisitor<T>& fn) {
    pose.visit(prefix + kPosePrefix, fn);
    depth.depth_head.visit(prefix + kDepthPrefix + "depth_head.", fn);
  }
  void set_training(bool on) { pose.set_training(on); }  // the head has no BatchNorm or dropout
  bool training() const { return pose.encoder.bn1.training; }
};

}  // namespace train
}  // namespace coprou
