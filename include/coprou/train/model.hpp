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
#pragma once

#include <string>

#include "coprou/nn/depthnet.hpp"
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
};

}  // namespace train
}  // namespace coprou
