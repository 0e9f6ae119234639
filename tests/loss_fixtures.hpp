// Shared by the loss tests: loading a parity folder, and small random objective inputs
// (smooth textures, depths and sigmas, poses that push some pixels outside the image).
#pragma once

#include <cmath>
#include <string>
#include <sys/stat.h>
#include <vector>

#include "coprou/io/npy.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/loss/objective.hpp"
#include "skip.hpp"

namespace fixtures {

inline bool exists(const std::string& p) {
  struct stat st;
  return stat(p.c_str(), &st) == 0;
}

inline std::string shared_dir() { return COPROU_SHARED_DIR; }

/// All inputs of an objective and matching zeroed gradient tensors.
template <typename T>
struct ObjectiveData {
  coprou::Tensor4<T> tgt_img, tgt_depth, tgt_sigma;
  coprou::Tensor3<T> K;
  std::vector<coprou::Tensor4<T>> ref_img, ref_depth, ref_sigma;
  std::vector<coprou::Tensor2<T>> pose, pose_inv;
  // gradients
  coprou::Tensor4<T> d_tgt_depth, d_tgt_sigma;
  std::vector<coprou::Tensor4<T>> d_ref_depth, d_ref_sigma;
  std::vector<coprou::Tensor2<T>> d_pose, d_pose_inv;

  coprou::ObjectiveInputs<T> inputs() const {
    coprou::ObjectiveInputs<T> in;
    in.tgt_img = &tgt_img;
    in.intrinsics = &K;
    in.tgt_depth = &tgt_depth;
    in.tgt_sigma = &tgt_sigma;
    for (size_t k = 0; k < ref_img.size(); ++k) {
      in.ref_imgs.push_back(&ref_img[k]);
      in.ref_depths.push_back(&ref_depth[k]);
      in.ref_sigmas.push_back(&ref_sigma[k]);
      in.poses.push_back(&pose[k]);
      in.poses_inv.push_back(&pose_inv[k]);
    }
    return in;
  }
  coprou::ObjectiveGrads<T> zero_grads(bool with_sigma) {
    using coprou::dims_of;
    coprou::resize_zero(d_tgt_depth, dims_of(tgt_depth));
    coprou::resize_zero(d_tgt_sigma, dims_of(tgt_sigma));
    const size_t K_refs = ref_img.size();
    d_ref_depth.resize(K_refs);
    d_ref_sigma.resize(K_refs);
    d_pose.resize(K_refs);
    d_pose_inv.resize(K_refs);
    coprou::ObjectiveGrads<T> g;
    g.tgt_depth = &d_tgt_depth;
    if (with_sigma) g.tgt_sigma = &d_tgt_sigma;
    for (size_t k = 0; k < K_refs; ++k) {
      coprou::resize_zero(d_ref_depth[k], dims_of(ref_depth[k]));
      coprou::resize_zero(d_ref_sigma[k], dims_of(ref_sigma[k]));
      coprou::resize_zero(d_pose[k], dims_of(pose[k]));
      coprou::resize_zero(d_pose_inv[k], dims_of(pose_inv[k]));
      g.ref_depths.push_back(&d_ref_depth[k]);
      if (with_sigma) g.ref_sigmas.push_back(&d_ref_sigma[k]);
      g.poses.push_back(&d_pose[k]);
      g.poses_inv.push_back(&d_pose_inv[k]);
    }
    return g;
  }
};

/// The same inputs in another scalar type (the gradients are left empty).
template <typename T, typename From>
ObjectiveData<T> cast_inputs(const ObjectiveData<From>& d) {
  using coprou::cast_tensor;
  ObjectiveData<T> f;
  f.tgt_img = cast_tensor<T>(d.tgt_img);
  f.tgt_depth = cast_tensor<T>(d.tgt_depth);
  f.tgt_sigma = cast_tensor<T>(d.tgt_sigma);
  f.K = cast_tensor<T>(d.K);
  for (size_t k = 0; k < d.ref_img.size(); ++k) {
    f.ref_img.push_back(cast_tensor<T>(d.ref_img[k]));
    f.ref_depth.push_back(cast_tensor<T>(d.ref_depth[k]));
    f.ref_sigma.push_back(cast_tensor<T>(d.ref_sigma[k]));
    f.pose.push_back(cast_tensor<T>(d.pose[k]));
    f.pose_inv.push_back(cast_tensor<T>(d.pose_inv[k]));
  }
  return f;
}

template <typename T>
ObjectiveData<T> load_parity_inputs(const std::string& dir) {
  using namespace coprou;
  ObjectiveData<T> d;
  auto p = [&](const std::string& n) { return dir + "/inputs/" + n + ".npy"; };
  d.tgt_img = read_npy_tensor<T, 4>(p("tgt_img"));
  d.tgt_depth = read_npy_tensor<T, 4>(p("tgt_depth"));
  d.tgt_sigma = read_npy_tensor<T, 4>(p("tgt_sigma"));
  d.K = read_npy_tensor<T, 3>(p("intrinsics"));
  for (int k = 0; k < 2; ++k) {
    const std::string s = std::to_string(k);
    d.ref_img.push_back(read_npy_tensor<T, 4>(p("ref_img_" + s)));
    d.ref_depth.push_back(read_npy_tensor<T, 4>(p("ref_depth_" + s)));
    d.ref_sigma.push_back(read_npy_tensor<T, 4>(p("ref_sigma_" + s)));
    d.pose.push_back(read_npy_tensor<T, 2>(p("pose_" + s)));
    d.pose_inv.push_back(read_npy_tensor<T, 2>(p("pose_inv_" + s)));
  }
  return d;
}

/// A smooth random field in [0, 1): sums of a few sinusoids with random phases.

/// Small random inputs, B×3×H×W, two references; poses move the camera ~0.2 units so that
/// several pixels project outside the image (border handling is exercised).
inline ObjectiveData<double> random_inputs(uint64_t seed, coprou::Index B = 1, coprou::Index H = 10,
                                           coprou::Index W = 12) {
  using namespace coprou;
  Rng rng(seed);
  ObjectiveData<double> d;
  auto image = [&](Tensor4<double>& t) {
    t.resize(B, 3, H, W);
    for (Index b = 0; b < B; ++b)
      for (Index c = 0; c < 3; ++c) {
        const double fx = rng.uniform(0.3, 1.1), fy = rng.uniform(0.3, 1.1), ph = rng.uniform(0, 6.28);
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x)
            t(b, c, y, x) = std::sin(fx * x + ph) * std::cos(fy * y - ph) + 0.3 * rng.uniform(-1, 1);
      }
  };
  auto depth = [&](Tensor4<double>& t) {
    t.resize(B, 1, H, W);
    for (Index b = 0; b < B; ++b)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) t(b, 0, y, x) = 2.0 + 3.0 * double(y) / H + 0.5 * rng.uniform();
  };
  auto sigma = [&](Tensor4<double>& t) {
    t.resize(B, 1, H, W);
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = rng.uniform(0.15, 0.9);
  };
  auto pose = [&](Tensor2<double>& t, double tz) {
    t.resize(B, 6);
    for (Index b = 0; b < B; ++b) {
      t(b, 0) = rng.uniform(-0.15, 0.15);
      t(b, 1) = rng.uniform(-0.05, 0.05);
      t(b, 2) = tz + rng.uniform(-0.03, 0.03);
      for (int k = 3; k < 6; ++k) t(b, k) = rng.uniform(-0.03, 0.03);
    }
  };
  image(d.tgt_img);
  depth(d.tgt_depth);
  sigma(d.tgt_sigma);
  d.K.resize(B, 3, 3);
  for (Index b = 0; b < B; ++b) {
    const double v[9] = {0.8 * W + b, 0, 0.5 * W - 0.3, 0, 0.8 * W, 0.5 * H + 0.2, 0, 0, 1};
    for (int i = 0; i < 9; ++i) d.K(b, i / 3, i % 3) = v[i];
  }
  for (int k = 0; k < 2; ++k) {
    d.ref_img.emplace_back();
    d.ref_depth.emplace_back();
    d.ref_sigma.emplace_back();
    d.pose.emplace_back();
    d.pose_inv.emplace_back();
    image(d.ref_img[k]);
    depth(d.ref_depth[k]);
    sigma(d.ref_sigma[k]);
    pose(d.pose[k], k == 0 ? 0.2 : -0.2);
    pose(d.pose_inv[k], k == 0 ? -0.2 : 0.2);
  }
  return d;
}

}  // namespace fixtures
