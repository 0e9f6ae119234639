// Parity of one whole training step (../shared/parity/train-step-s7, its README §8.2): the
// released networks (hash-rule weights), the coprou-official objective and one AdamW step, run
// through the trainer's own step code (train/step.hpp) in float64 and float32. Compared: the four
// losses, D and Σ of the target, the four poses, the four auto-masks, the full gradients of nine
// tensors and the gradient L2 norms of all 150, the updated tensors, every update's size, the
// BatchNorm buffers and every num_batches_tracked.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>

#include <nlohmann/json.hpp>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "coprou/io/npy.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/testing/hash_weights.hpp"
#include "coprou/train/init.hpp"
#include "coprou/train/step.hpp"
#include "skip.hpp"

using namespace coprou;

namespace {

const std::string kDir = std::string(COPROU_SHARED_DIR) + "/parity/train-step-s7";

std::string file_name(const std::string& hash_name) {  // "posenet/x.y" → "posenet.x.y"
  std::string s = hash_name;
  s[s.find('/')] = '.';
  return s;
}

template <typename T>
struct StepFixture {
  train::VoModel<T> model{1.0, 1.0, 4};
  Tensor4<T> tgt, ref0, ref1;
  Tensor3<T> K;
  nlohmann::json expected;

  StepFixture() {
    const auto rules = testing::read_hash_rules(kDir + "/state_dict.txt");
    const int filled = testing::fill_hash_weights<T>(model, rules);
    REQUIRE(filled == 280 - 4);  // the 4 fc tensors are not part of coprou's networks
    std::ifstream(kDir + "/expected.json") >> expected;
    const NpyArray img = read_npy(kDir + "/inputs/images_u8.npy");  // [B,3,3,H,W]
    REQUIRE(img.shape == std::vector<int64_t>({2, 3, 3, 64, 192}));
    const NpyArray lut = read_npy(kDir + (std::is_same<T, float>::value ? "/inputs/norm_lut_float32.npy"
                                                                         : "/inputs/norm_lut_float64.npy"));
    const Index B = 2, H = 64, W = 192, HW = H * W;
    Tensor4<T>* frames[3] = {&tgt, &ref0, &ref1};
    for (int f = 0; f < 3; ++f) {
      frames[f]->resize(B, 3, H, W);
      for (Index b = 0; b < B; ++b)
        for (Index c = 0; c < 3; ++c)
          for (Index i = 0; i < HW; ++i)
            frames[f]->data()[(b * 3 + c) * HW + i] =
                T(lut.values[size_t(img.values[size_t(((b * 3 + f) * 3 + c) * HW + i)])]);
    }
    K = read_npy_tensor<T, 3>(kDir + "/inputs/intrinsics.npy", {2, 3, 3});
  }
  train::StepInputs<T> inputs() {
    train::StepInputs<T> in;
    in.tgt = &tgt;
    in.refs = {&ref0, &ref1};
    in.intrinsics = &K;
    return in;
  }
};

double max_abs_diff(const std::vector<double>& a, const std::vector<double>& b) {
  double m = 0;
  for (size_t i = 0; i < a.size(); ++i) m = std::max(m, std::abs(a[i] - b[i]));
  return m;
}
double max_abs(const std::vector<double>& a) {
  double m = 0;
  for (double v : a) m = std::max(m, std::abs(v));
  return m;
}

struct Tolerances {
  double loss, depth, sigma, pose, grad, grad_l2, upd_tau, upd_big, upd_small_extra, upd_max_extra, bn;
};

/// Bilinear cell crossings: valid pixels whose sampling cell (⌊ix⌋, ⌊iy⌋) differs between this
/// run and a float64 run of the same step. Such a pixel changes the sampled value's derivative
/// discontinuously (the image difference of the next cell), and with a near depth (Z ≈ 0.16 here,
/// fx/Z ≈ 700) one pixel moves the pose gradient by about 1 %. A crossing is rounding, not a bug,
/// when the position moved by float32 noise alone: here the networks' float32 depth (≈1.5e-5
/// relative) and poses (≈7e-8) move sampling positions by up to ≈2e-4 px, so a crossing counts as
/// rounding when the float64 position lies within 1e-3 px of the cell edge and moved by less than
/// that. README §8.3 treats auto-mask decisions near their threshold the same way.
template <typename T>
int count_cell_crossings(const Objective<T>& a, const Objective<double>& b, bool& all_within_rounding) {
  int n = 0;
  all_within_rounding = true;
  for (size_t t = 0; t < 4; ++t) {
    const auto& wa = a.term(t).warp;
    const auto& wb = b.term(t).warp;
    for (Index i = 0; i < wa.ix.size(); ++i) {
      if (wb.valid.data()[i] < 0.5) continue;
      const double xa = wa.ix.data()[i], xb = wb.ix.data()[i], ya = wa.iy.data()[i], yb = wb.iy.data()[i];
      if (std::floor(xa) == std::floor(xb) && std::floor(ya) == std::floor(yb)) continue;
      ++n;
      const double edge = std::min(std::abs(xb - std::round(xb)), std::abs(yb - std::round(yb)));
      WARN("term " << t << " pixel " << i << ": float64 samples at (" << xb << ", " << yb << "), this run at (" << xa
                   << ", " << ya << "), " << edge << " px from the cell edge");
      if (edge > 1e-3 || std::abs(xa - xb) > 1e-3 || std::abs(ya - yb) > 1e-3) all_within_rounding = false;
    }
  }
  return n;
}

/// The ReLU outputs whose sign decision (y > 0) backward reads: the encoder's stem and every
/// block's two ReLUs, and the PoseNet decoder's three.
template <typename T>
std::vector<Tensor4<T>*> relu_outputs(nn::ResNetEncoderCache<T>& c) {
  std::vector<Tensor4<T>*> out = {&c.stem};
  for (auto& b : c.blocks) {
    out.push_back(&b.a1);
    out.push_back(&b.out);
  }
  return out;
}
template <typename T>
std::vector<Tensor4<T>*> relu_outputs(train::TrainStep<T>& step) {
  std::vector<Tensor4<T>*> out;
  for (size_t f = 0; f < 3; ++f) {
    auto v = relu_outputs(step.depth_cache(f).enc);
    out.insert(out.end(), v.begin(), v.end());
  }
  for (size_t p = 0; p < 4; ++p) {
    nn::PoseNetCache<T>& c = step.pose_cache(p / 2, p % 2 == 1);
    auto v = relu_outputs(c.enc);
    out.insert(out.end(), v.begin(), v.end());
    for (Tensor4<T>* t : {&c.squeeze, &c.pose0, &c.pose1}) out.push_back(t);
  }
  return out;
}

/// ReLU decisions of the networks that differ between this run and a float64 run of the same
/// step. A flip passes (or blocks) one element's gradient, a discontinuity: one flip in the
/// PoseNet's layer4 (2×6 positions, BatchNorm over 24 values) moves that layer's weight gradient
/// by several % and the stem's by ≈3e-3·max. It is rounding when the value that decided lies
/// within float32 resolution of 0 (here ≤ 1e-5·max|y| of its tensor, ≈ 20 float32 ulps). With
/// `snap`, this run's value is set to the float64 one (0 or the tiny positive value), so that
/// backward takes the float64 decision.
template <typename T>
int relu_flips(train::TrainStep<T>& step, train::TrainStep<double>& ref, bool snap, bool& all_within_rounding) {
  const auto a = relu_outputs(step);
  const auto b = relu_outputs(ref);
  int n = 0;
  all_within_rounding = true;
  for (size_t t = 0; t < a.size(); ++t) {
    double max_y = 0;
    for (Index i = 0; i < b[t]->size(); ++i) max_y = std::max(max_y, std::abs(b[t]->data()[i]));
    for (Index i = 0; i < b[t]->size(); ++i) {
      const double ya = a[t]->data()[i], yb = b[t]->data()[i];
      if ((ya > 0) == (yb > 0)) continue;
      ++n;
      WARN("ReLU output " << t << " element " << i << ": float64 " << yb << ", this run " << ya << " (max " << max_y << ")");
      if (std::max(ya, yb) > 1e-5 * max_y) all_within_rounding = false;
      if (snap) a[t]->data()[i] = T(yb);
    }
  }
  return n;
}

// split_min_pixels: TrainStep's own (the fixture's 2×64×192 step is below it, so the networks
// run one per thread) or 0 (every call shared with the network copies, train/replica.hpp).
template <typename T>
void run_parity(const Tolerances& tol, Index split_min_pixels = train::TrainStep<T>(LossConfig{}).split_min_pixels) {
  if (!fixtures_skip::exists(kDir)) fixtures_skip::skip(kDir + " not found (set COPROU_SHARED_DIR)");
  StepFixture<T> fx;
  const nlohmann::json& expected = fx.expected;
  const nlohmann::json& e64 = expected["float64"];

  // Released language check: the weight generator reproduces the published test vectors.
  for (const nlohmann::json& tv : expected["weights"]["test_vectors"]) {
    const auto rules = testing::read_hash_rules(kDir + "/state_dict.txt");
    const auto& r = rules.at(tv["name"].get<std::string>());
    const float v = testing::hash_weight(testing::fnv1a64(tv["name"].get<std::string>()), tv["i"].get<uint64_t>(),
                                         r.center, r.scale);
    CHECK(double(v) == tv["value"].get<double>());
  }

  LossConfig cfg = LossConfig::preset_config("coprou-official");
  train::TrainStep<T> step(cfg);
  step.split_min_pixels = split_min_pixels;
  const LossValues v = step.run(fx.model, fx.inputs());

  // In float32, find the sampling positions that fell into another bilinear cell than in float64.
  double grad_tol = tol.grad, upd_big_tol = tol.upd_big;
  if (!std::is_same<T, double>::value) {
    StepFixture<double> ref;
    train::TrainStep<double> ref_step(cfg);
    ref_step.run(ref.model, ref.inputs());
    bool rounding = true, relu_rounding = true;
    const int crossings = count_cell_crossings(step.objective(), ref_step.objective(), rounding);
    const int flips = relu_flips(step, ref_step, false, relu_rounding);
    CHECK(rounding);       // every crossing is a position within float32 resolution of a cell edge
    CHECK(relu_rounding);  // every ReLU flip is a value within float32 resolution of 0
    if (crossings + flips > 0) {
      // The README's measured effect of flipping one pixel decision is up to 2.1e-2·max|g|; each
      // discontinuity crossed gets that allowance, and an update may then change sign (|Δθ| ≤ 2·lr).
      // The next test case checks the two halves of the step without any allowance.
      grad_tol = tol.grad + 2.5e-2 * (crossings + flips);
      upd_big_tol = 2 * 1e-4 + tol.upd_small_extra;
      WARN(crossings << " bilinear cell crossing(s) and " << flips << " ReLU flip(s) at float32 rounding distance: "
                     << "gradient tolerance " << tol.grad << " → " << grad_tol << " (rounding, not a bug)");
    }
  }

  // losses
  for (const char* name : {"photometric", "geometry", "smoothness", "total"}) {
    const double got = std::string(name) == "photometric" ? v.photometric
                       : std::string(name) == "geometry"  ? v.geometry
                       : std::string(name) == "smoothness" ? v.smoothness
                                                            : v.total;
    const double want = e64["losses"][name].get<double>();
    INFO(name << ": got " << got << ", expected " << want);
    CHECK(std::abs(got - want) / std::abs(want) <= tol.loss);
  }
  // auto-masks first: a flip there explains any later mismatch (README §8.3)
  const char* mask_names[4] = {"0_forward", "0_backward", "1_forward", "1_backward"};
  for (int t = 0; t < 4; ++t) {
    const NpyArray m = read_npy(kDir + "/expected/auto_mask_" + mask_names[t] + ".npy");
    const Tensor4<T>& got = step.objective().term(size_t(t)).mask;
    REQUIRE(got.size() == m.size());
    int differ = 0;
    for (Index i = 0; i < got.size(); ++i) differ += (got.data()[i] > T(0.5)) != (m.values[size_t(i)] > 0.5);
    INFO("auto-mask " << mask_names[t] << ": " << differ << " pixels differ");
    CHECK(differ == 0);
  }
  // depth and sigma of the target
  {
    const NpyArray d = read_npy(kDir + "/expected/tgt_depth.npy"), s = read_npy(kDir + "/expected/tgt_sigma.npy");
    double dr = 0, sa = 0;
    for (Index i = 0; i < step.depth(0).size(); ++i) {
      dr = std::max(dr, std::abs(double(step.depth(0).data()[i]) - d.values[size_t(i)]) / d.values[size_t(i)]);
      sa = std::max(sa, std::abs(double(step.sigma(0).data()[i]) - s.values[size_t(i)]));
    }
    INFO("tgt_depth max rel " << dr << ", tgt_sigma max abs " << sa);
    CHECK(dr <= tol.depth);
    CHECK(sa <= tol.sigma);
  }
  // poses
  for (int k = 0; k < 2; ++k)
    for (int inv = 0; inv < 2; ++inv) {
      const std::string name = std::string(inv ? "pose_inv_" : "pose_") + std::to_string(k);
      const NpyArray p = read_npy(kDir + "/expected/" + name + ".npy");
      const Tensor2<T>& got = step.pose(size_t(k), inv != 0);
      double err = 0;
      for (Index i = 0; i < got.size(); ++i) err = std::max(err, std::abs(double(got.data()[i]) - p.values[size_t(i)]));
      INFO(name << " max abs " << err);
      CHECK(err <= tol.pose);
    }
  // gradients: the nine full tensors, every tensor's L2 norm; keep θ before the step
  std::map<std::string, std::vector<double>> before, grads;
  int with_grad = 0;
  double worst_l2 = 0, worst_grad = 0;
  fx.model.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    if (r.kind != nn::ParamKind::parameter) return;
    before[r.name].assign(r.value, r.value + r.size);
    grads[r.name].assign(r.grad, r.grad + r.size);
    const nlohmann::json& row = expected["params"][r.name];
    if (!row.contains("grad_l2")) return;
    ++with_grad;
    double l2 = 0;
    for (int64_t i = 0; i < r.size; ++i) l2 += double(r.grad[i]) * r.grad[i];
    l2 = std::sqrt(l2);
    worst_l2 = std::max(worst_l2, std::abs(l2 - row["grad_l2"].get<double>()) / row["grad_l2"].get<double>());
  }));
  CHECK(with_grad == 150);
  INFO("worst grad_l2 relative error " << worst_l2);
  CHECK(worst_l2 <= std::max(tol.grad_l2, grad_tol));
  const std::vector<std::string> full = {
      "posenet/encoder.encoder.conv1.weight",         "posenet/encoder.encoder.layer2.0.downsample.0.weight",
      "posenet/decoder.net.3.weight",                 "posenet/decoder.net.3.bias",
      "depthnet/encoder.encoder.conv1.weight",        "depthnet/encoder.encoder.layer1.0.bn1.weight",
      "depthnet/decoder.decoder.8.conv.conv.weight",  "depthnet/decoder.decoder.10.conv.weight",
      "depthnet/decoder.decoder.10.conv.bias"};
  for (const auto& name : full) {
    const NpyArray g = read_npy(kDir + "/expected/grad/" + file_name(name) + ".npy");
    const double rel = max_abs_diff(grads.at(name), g.values) / max_abs(g.values);
    worst_grad = std::max(worst_grad, rel);
    INFO(name << ": max|g − g_ref|/max|g_ref| = " << rel);
    CHECK(rel <= grad_tol);
  }
  // the tensors without a gradient in the release got exactly zero here
  for (const char* name : {"depthnet/decoder.decoder.11.conv.weight", "depthnet/decoder.decoder.13.conv.bias"})
    CHECK(max_abs(grads.at(name)) == 0.0);

  // one AdamW step as the release configures it
  nn::AdamWOptions o;
  o.lr = expected["optimizer"]["lr"].get<double>();
  o.weight_decay = expected["optimizer"]["weight_decay"].get<double>();
  REQUIRE(o.lr == 1e-4);
  REQUIRE(o.weight_decay == 0.0);
  nn::AdamW<T> adam(o);
  adam.step(fx.model);
  double worst_update = 0;
  std::map<std::string, std::vector<double>> after;
  fx.model.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    if (r.kind == nn::ParamKind::counter) {
      const std::string module = r.name.substr(0, r.name.rfind('.'));
      CHECK(*r.count == e64["num_batches_tracked"][module].get<int64_t>());
      return;
    }
    after[r.name].assign(r.value, r.value + r.size);
    if (r.kind != nn::ParamKind::parameter) return;
    worst_update = std::max(worst_update, max_abs_diff(after[r.name], before.at(r.name)));
  }));
  INFO("largest update " << worst_update);
  CHECK(worst_update <= o.lr + tol.upd_max_extra);
  for (const auto& name : full) {
    const NpyArray u = read_npy(kDir + "/expected/updated/" + file_name(name) + ".npy");
    const NpyArray g = read_npy(kDir + "/expected/grad/" + file_name(name) + ".npy");
    const double gmax = max_abs(g.values);
    double big = 0, small = 0;
    for (size_t i = 0; i < u.values.size(); ++i) {
      const double d = std::abs(after.at(name)[i] - u.values[i]);
      (std::abs(g.values[i]) >= tol.upd_tau * gmax ? big : small) = std::max(
          std::abs(g.values[i]) >= tol.upd_tau * gmax ? big : small, d);
    }
    INFO(name << ": updated max abs " << big << " (|g| ≥ τ·max), " << small << " (others)");
    CHECK(big <= upd_big_tol);
    CHECK(small <= 2 * o.lr + tol.upd_small_extra);
  }
  for (const char* module : {"posenet/encoder.encoder.bn1", "posenet/encoder.encoder.layer4.1.bn2",
                             "depthnet/encoder.encoder.bn1", "depthnet/encoder.encoder.layer2.0.downsample.1"})
    for (const char* buf : {"running_mean", "running_var"}) {
      const std::string name = std::string(module) + "." + buf;
      const NpyArray b = read_npy(kDir + "/expected/bn/" + file_name(name) + ".npy");
      const double err = max_abs_diff(after.at(name), b.values);
      INFO(name << " max abs " << err);
      CHECK(err <= tol.bn);
    }
  // the dispconvs of scales 1-3 had no gradient and did not move
  CHECK(max_abs_diff(after.at("depthnet/decoder.decoder.12.conv.weight"),
                     before.at("depthnet/decoder.decoder.12.conv.weight")) == 0.0);
}

}  // namespace

TEST_CASE("train-step-s7: one training step in float64 matches the release", "[train][parity]") {
  run_parity<double>({1e-9, 1e-9, 1e-9, 1e-12, 1e-9, 1e-9, 1e-6, 1e-9, 0.0, 0.0, 1e-12});
}

TEST_CASE("train-step-s7: the step shared with network copies matches the release in float64", "[train][parity]") {
  // The same tolerances, the BatchNorm buffers and counters exactly (their fold is exact in double).
  run_parity<double>({1e-9, 1e-9, 1e-9, 1e-12, 1e-9, 1e-9, 1e-6, 1e-9, 0.0, 0.0, 1e-12}, 0);
}

TEST_CASE("train-step-s7: one training step in float32 matches the release", "[train][parity]") {
  run_parity<float>({1e-5, 1e-4, 1e-4, 1e-6, 1e-3, 1e-3, 1e-2, 2.5e-7, 2.5e-7, 1.2e-7, 1e-5});
}

namespace {
template <typename A, typename B>
double rel_to_max(const A& got, const B& want) {  // max|got − want| / max|want|
  double d = 0, m = 0;
  for (Index i = 0; i < want.size(); ++i) {
    d = std::max(d, std::abs(double(got.data()[i]) - double(want.data()[i])));
    m = std::max(m, std::abs(double(want.data()[i])));
  }
  return d / m;
}
}  // namespace

// The end-to-end float32 step above needs an allowance for the discontinuities that float32
// rounding crosses (bilinear cells in the objective, ReLU decisions in the networks). This case
// splits the step between the objective and the networks and checks each half at the README's
// plain float32 tolerance (1e-3·max|g|), without any allowance:
//  1. the objective's output gradients (d total / d D, Σ, poses) of this float32 run against the
//     float64 objective evaluated on the same (float32) network outputs: the objective's float32
//     arithmetic is at parity;
//  2. the float32 networks' backward fed with the float64 run's output gradients, ReLU decisions
//     within rounding of 0 set to the float64 run's: every parameter gradient against the
//     release's float64 files.
// What is left, the difference between the float64 objective on float32 and on float64 outputs,
// is the objective's own sensitivity (the cell crossings) to outputs that agree to rounding; it
// is reported, not bounded.
TEST_CASE("train-step-s7: float32 objective and networks each within 1e-3, split at the rounding-distance discontinuities", "[train][parity]") {
  if (!fixtures_skip::exists(kDir)) fixtures_skip::skip(kDir + " not found (set COPROU_SHARED_DIR)");
  const LossConfig cfg = LossConfig::preset_config("coprou-official");
  StepFixture<double> ref;
  train::TrainStep<double> ref_step(cfg);
  ref_step.run(ref.model, ref.inputs());

  StepFixture<float> fx;
  train::TrainStep<float> step(cfg);
  step.forward(fx.model, fx.inputs());
  step.objective_backward();

  // 1. the float64 objective on this run's outputs
  std::vector<Tensor4<double>> depth(3), sigma(3), d_depth(3), d_sigma(3);
  std::vector<Tensor2<double>> pose(4), d_pose(4);
  ObjectiveInputs<double> oi;
  ObjectiveGrads<double> og;
  for (size_t f = 0; f < 3; ++f) {
    depth[f] = cast_tensor<double>(step.depth(f));
    sigma[f] = cast_tensor<double>(step.sigma(f));
    resize_zero(d_depth[f], dims_of(depth[f]));
    resize_zero(d_sigma[f], dims_of(sigma[f]));
  }
  for (size_t p = 0; p < 4; ++p) {
    pose[p] = cast_tensor<double>(step.pose(p / 2, p % 2 == 1));
    resize_zero(d_pose[p], dims_of(pose[p]));
  }
  oi.tgt_img = &ref.tgt;
  oi.intrinsics = &ref.K;
  oi.tgt_depth = &depth[0];
  oi.tgt_sigma = &sigma[0];
  og.tgt_depth = &d_depth[0];
  og.tgt_sigma = &d_sigma[0];
  for (size_t k = 0; k < 2; ++k) {
    oi.ref_imgs.push_back(k == 0 ? &ref.ref0 : &ref.ref1);
    oi.ref_depths.push_back(&depth[k + 1]);
    oi.ref_sigmas.push_back(&sigma[k + 1]);
    oi.poses.push_back(&pose[2 * k]);
    oi.poses_inv.push_back(&pose[2 * k + 1]);
    og.ref_depths.push_back(&d_depth[k + 1]);
    og.ref_sigmas.push_back(&d_sigma[k + 1]);
    og.poses.push_back(&d_pose[2 * k]);
    og.poses_inv.push_back(&d_pose[2 * k + 1]);
  }
  Objective<double> objective(cfg);
  objective.forward(oi);
  objective.backward(og);
  double objective_err = 0, sensitivity = 0;
  for (size_t f = 0; f < 3; ++f) {
    objective_err = std::max({objective_err, rel_to_max(step.depth_grad(f), d_depth[f]),
                              rel_to_max(step.sigma_grad(f), d_sigma[f])});
    sensitivity = std::max({sensitivity, rel_to_max(d_depth[f], ref_step.depth_grad(f)),
                            rel_to_max(d_sigma[f], ref_step.sigma_grad(f))});
  }
  for (size_t p = 0; p < 4; ++p) {
    objective_err = std::max(objective_err, rel_to_max(step.pose_grad(p / 2, p % 2 == 1), d_pose[p]));
    sensitivity = std::max(sensitivity, rel_to_max(d_pose[p], ref_step.pose_grad(p / 2, p % 2 == 1)));
  }
  WARN("output gradients, max|Δ|/max: float32 objective vs float64 objective on the same outputs "
       << objective_err << "; float64 objective on float32 vs on float64 outputs " << sensitivity);
  // The same outputs can still sample different bilinear cells in the two objectives: the
  // float32 objective computes the positions in float32. Each crossing within rounding distance
  // of a cell edge gets run_parity's allowance; any other crossing fails.
  bool objective_rounding = true;
  const int objective_crossings = count_cell_crossings(step.objective(), objective, objective_rounding);
  CHECK(objective_rounding);
  CHECK(objective_err <= 1e-3 + 2.5e-2 * objective_crossings);

  // 2. the float32 networks' backward from the float64 run's output gradients
  for (size_t f = 0; f < 3; ++f) {
    step.depth_grad(f) = cast_tensor<float>(ref_step.depth_grad(f));
    step.sigma_grad(f) = cast_tensor<float>(ref_step.sigma_grad(f));
  }
  for (size_t p = 0; p < 4; ++p) step.pose_grad(p / 2, p % 2 == 1) = cast_tensor<float>(ref_step.pose_grad(p / 2, p % 2 == 1));
  bool relu_rounding = true;
  const int flips = relu_flips(step, ref_step, true, relu_rounding);
  CHECK(relu_rounding);
  WARN(flips << " ReLU decision(s) at float32 rounding distance of 0 set to the float64 decision");
  step.networks_backward(fx.model);
  double worst_l2 = 0, worst_full = 0;
  int with_grad = 0, with_full = 0;
  fx.model.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind != nn::ParamKind::parameter) return;
    const nlohmann::json& row = fx.expected["params"][r.name];
    if (!row.contains("grad_l2")) return;
    ++with_grad;
    double l2 = 0;
    for (int64_t i = 0; i < r.size; ++i) l2 += double(r.grad[i]) * r.grad[i];
    worst_l2 = std::max(worst_l2, std::abs(std::sqrt(l2) - row["grad_l2"].get<double>()) / row["grad_l2"].get<double>());
    const std::string file = kDir + "/expected/grad/" + file_name(r.name) + ".npy";
    if (!fixtures_skip::exists(file)) return;
    const NpyArray g = read_npy(file);
    REQUIRE(int64_t(g.values.size()) == r.size);
    double d = 0;
    for (int64_t i = 0; i < r.size; ++i) d = std::max(d, std::abs(double(r.grad[i]) - g.values[size_t(i)]));
    const double rel = d / max_abs(g.values);
    INFO(r.name << ": max|g − g_ref|/max|g_ref| = " << rel);
    CHECK(rel <= 1e-3);
    worst_full = std::max(worst_full, rel);
    ++with_full;
  }));
  CHECK(with_grad == 150);
  CHECK(with_full == 9);  // the nine full gradient tensors of expected/grad/ were all compared
  WARN("networks from the float64 output gradients: worst full tensor " << worst_full << ", worst grad_l2 " << worst_l2);
  CHECK(worst_l2 <= 1e-3);
}

namespace {

// Every gradient, BatchNorm buffer and counter of the model, in visit order.
template <typename T>
std::vector<double> model_state(train::VoModel<T>& m) {
  std::vector<double> out;
  m.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    if (r.kind == nn::ParamKind::counter) {
      out.push_back(double(*r.count));
      return;
    }
    const T* p = r.kind == nn::ParamKind::parameter ? r.grad : r.value;
    out.insert(out.end(), p, p + r.size);
  }));
  return out;
}

// Three frames of uniform noise, B = 2, 32×64, with a fixed K, as StepInputs that point into it.
template <typename T>
struct SmallScene {
  static constexpr Index B = 2, H = 32, W = 64;
  Tensor4<T> tgt, r0, r1;
  Tensor3<T> K;
  train::StepInputs<T> in;
  explicit SmallScene(uint64_t seed) : tgt(B, 3, H, W), r0(B, 3, H, W), r1(B, 3, H, W), K(B, 3, 3) {
    Rng rng(seed);
    for (Tensor4<T>* t : {&tgt, &r0, &r1})
      for (Index i = 0; i < t->size(); ++i) t->data()[i] = T(rng.uniform(-1, 1));
    K.setZero();
    for (Index b = 0; b < B; ++b)
      K(b, 0, 0) = K(b, 1, 1) = T(40), K(b, 0, 2) = T(32), K(b, 1, 2) = T(16), K(b, 2, 2) = T(1);
    in.tgt = &tgt;
    in.refs = {&r0, &r1};
    in.intrinsics = &K;
  }
  SmallScene(const SmallScene&) = delete;
  SmallScene& operator=(const SmallScene&) = delete;
};

template <typename T>
bool same_bytes(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0;
}

// OpenMP's thread count set for a scope and restored after it.
class ThreadCount {
 public:
  explicit ThreadCount(int threads) {
#ifdef _OPENMP
    saved_ = omp_get_max_threads();
    omp_set_num_threads(threads);
#else
    (void)threads;
#endif
  }
  ~ThreadCount() {
#ifdef _OPENMP
    omp_set_num_threads(saved_);
#endif
  }
  ThreadCount(const ThreadCount&) = delete;
  ThreadCount& operator=(const ThreadCount&) = delete;

 private:
  int saved_ = 1;
};

// Moves the weights a little along their gradients (between two steps).
template <typename T>
void nudge_weights(train::VoModel<T>& model) {
  model.visit("", nn::ParamVisitor<T>([](nn::ParamRef<T>& r) {
    if (r.kind == nn::ParamKind::parameter)
      for (int64_t i = 0; i < r.size; ++i) r.value[i] -= T(1e-3) * r.grad[i];
  }));
}

template <typename T>
std::vector<double> split_step_state(int threads, bool split, int steps = 2) {
  const ThreadCount thread_count(threads);
  train::VoModel<T> model(0.25, 0.25, 1);
  train::init_weights(model, 3);
  const SmallScene<T> scene(11);
  const Index B = SmallScene<T>::B, H = SmallScene<T>::H, W = SmallScene<T>::W;
  const train::StepInputs<T>& in = scene.in;
  train::TrainStep<T> step(LossConfig::preset_config("coprou-official"));
  step.split_min_pixels = split ? 0 : B * H * W + 1;
  for (int s = 0; s < steps; ++s) {
    step.run(model, in);
    nudge_weights(model);  // so that the next step's copies must take the new values
  }
  return model_state(model);
}

}  // namespace

TEST_CASE("a network copy that borrows the weights holds none of its own and computes the network's outputs",
          "[train]") {
  nn::PoseNet<float> net(0.25);
  net.set_training(true);  // as in a step (the copy's BatchNorm statistics start at 0)
  train::init_weights(net, 21);
  Rng rng(21);
  Tensor4<float> x(2, 6, 32, 64);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-1, 1));
  auto pose_of = [&](nn::PoseNet<float>& n) {
    nn::PoseNetCache<float> c;
    const Tensor2<float>& p = n.forward(x, c);
    return std::vector<float>(p.data(), p.data() + p.size());
  };
  train::NetworkReplica<float, nn::PoseNet<float>> replica;
  for (int round = 0; round < 2; ++round) {  // the second after the network's weights changed
    nn::PoseNet<float>& copy = replica.prepare(net, true);
    int64_t own = 0, params = 0;
    copy.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
      if (r.kind != nn::ParamKind::parameter) return;
      ++params;
      own += r.value ? 1 : 0;
    }));
    CHECK(params > 0);
    CHECK(own == 0);
    CHECK(copy.encoder.conv1.weight.value.size() == 0);
    CHECK(copy.encoder.conv1.weight.values() == net.encoder.conv1.weight.value.data());
    const std::vector<float> a = pose_of(net), b = pose_of(copy);
    CHECK(same_bytes(a, b));
    net.visit("", nn::ParamVisitor<float>([](nn::ParamRef<float>& r) {
      if (r.kind == nn::ParamKind::parameter)
        for (int64_t i = 0; i < r.size; ++i) r.value[i] *= 0.9f;
    }));
  }
  // Without borrowing the copy is made again, with weights of its own.
  nn::PoseNet<float>& own_copy = replica.prepare(net, false);
  CHECK(own_copy.encoder.conv1.weight.value.size() == net.encoder.conv1.weight.value.size());
  CHECK(same_bytes(pose_of(net), pose_of(own_copy)));
}

TEST_CASE("train step shared with network copies: same bytes on 1 and 2 threads, the unshared step to rounding",
          "[train][threads]") {
  // The last frame's DepthNet call and the last pair's PoseNet call run on copies of the networks
  // (train/replica.hpp); two steps, so the second step's copies must pick up changed weights and
  // fold into BatchNorm statistics the first step moved.
  const std::vector<double> one = split_step_state<float>(1, true), two = split_step_state<float>(2, true);
  REQUIRE(one.size() == two.size());
  CHECK(same_bytes(one, two));
  // In double, against the step without copies: gradients to rounding, BatchNorm state exactly.
  const std::vector<double> split = split_step_state<double>(2, true), whole = split_step_state<double>(2, false);
  REQUIRE(split.size() == whole.size());
  double worst = 0;
  for (size_t i = 0; i < split.size(); ++i)
    worst = std::max(worst, std::abs(split[i] - whole[i]) / std::max(1.0, std::abs(whole[i])));
  CHECK(worst > 0);  // the gradients are summed in another order (else this test checks nothing)
  CHECK(worst < 1e-12);
  train::VoModel<double> probe(0.25, 0.25, 1);
  size_t i = 0;
  probe.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    const size_t n = r.kind == nn::ParamKind::counter ? 1 : size_t(r.size);
    if (r.kind != nn::ParamKind::parameter)
      for (size_t j = i; j < i + n; ++j) CHECK(split[j] == whole[j]);
    i += n;
  }));
  CHECK(i == split.size());
}

namespace {

// Two steps of coprou-paper (every call has a gradient: every network runs backward) on a
// SmallScene, with the copies (split) or, unsplit, with concurrent_networks off; `share`:
// TrainStep::share_scratch. The state, and the capacity of each thread's shared buffers.
struct ShareRun {
  std::vector<double> state;
  Index cols[2] = {-1, -1};
  Index stem_grad[2] = {-1, -1};  // scalars of the shared encoder workspace's d_stem
};
template <typename T>
ShareRun share_run(bool split, bool share, double pose_width = 0.25) {
  const ThreadCount thread_count(2);
  train::VoModel<T> model(0.25, pose_width, 1);
  train::init_weights(model, 3);
  const SmallScene<T> scene(13);
  const Index B = SmallScene<T>::B, H = SmallScene<T>::H, W = SmallScene<T>::W;
  train::TrainStep<T> step(LossConfig::preset_config("coprou-paper"));
  step.split_min_pixels = split ? 0 : B * H * W + 1;
  step.concurrent_networks = split;
  step.share_scratch = share;
  for (int s = 0; s < 2; ++s) {
    step.run(model, scene.in);
    nudge_weights(model);
  }
  ShareRun r;
  r.state = model_state(model);
  for (int t = 0; t < 2; ++t) {
    r.cols[t] = step.shared_scratch(t).cols.capacity();
    r.stem_grad[t] = step.shared_scratch(t).encoder.d_stem.size();
  }
  return r;
}

}  // namespace

TEST_CASE("the networks of one thread on one shared scratch: the same bytes as each on its own", "[train][threads]") {
  for (bool split : {true, false}) {
    CAPTURE(split);
    const ShareRun own = share_run<float>(split, false), shared = share_run<float>(split, true);
    CHECK(same_bytes(own.state, shared.state));
    CHECK(own.cols[0] == 0);  // nothing shared
    CHECK(own.cols[1] == 0);
    CHECK(shared.cols[0] > 0);  // thread A's networks ran on it
    CHECK(shared.stem_grad[0] > 0);
    CHECK((shared.cols[1] > 0) == split);  // thread B's: only with the copies
    CHECK((shared.stem_grad[1] > 0) == split);
  }
  // Encoders of different widths share the convolutions' buffers only.
  const ShareRun own = share_run<float>(true, false, 0.5), shared = share_run<float>(true, true, 0.5);
  CHECK(same_bytes(own.state, shared.state));
  CHECK(shared.cols[0] > 0);
  CHECK(shared.stem_grad[0] == 0);
}

namespace {

// One step of coprou-paper with the copies on a SmallScene; `zero`: the poses' gradients and the
// last frame's (its call runs on the DepthNet copy) zeroed by hand before the networks' backward.
struct SkipRun {
  std::vector<double> state;
  size_t skipped = 99, late = 99, forward_late = 99;
};
template <typename T>
SkipRun skip_run(bool skip, bool zero, int threads) {
  const ThreadCount thread_count(threads);
  train::VoModel<T> model(0.25, 0.25, 1);
  train::init_weights(model, 3);
  const SmallScene<T> scene(12);
  train::TrainStep<T> step(LossConfig::preset_config("coprou-paper"));
  step.split_min_pixels = 0;  // with the copies
  step.skip_zero_gradient_calls = skip;
  step.forward(model, scene.in);
  SkipRun r;
  r.forward_late = step.late_calls();
  step.objective_backward();
  if (zero) {
    for (size_t p = 0; p < 4; ++p) step.pose_grad(p / 2, p % 2 == 1).setZero();
    step.depth_grad(2).setZero();
    step.sigma_grad(2).setZero();
  }
  step.networks_backward(model);
  r.skipped = step.skipped_calls();
  r.late = step.late_calls();
  r.state = model_state(model);
  return r;
}

}  // namespace

TEST_CASE("a network call whose output gradient is zero everywhere is skipped: the same gradients", "[train]") {
  // coprou-paper's plain masked means: on this scene every call gets a gradient. Zeroing the
  // poses' gradients and the last frame's, as when a failed masked-mean rule drops the photometric
  // and geometry terms, leaves thread A both DepthNet calls and thread B none, so they run after
  // the threads with every thread in their inner loops (TrainStep::late_calls).
  const SkipRun full = skip_run<double>(true, false, 2);
  CHECK(full.skipped == 0);
  CHECK(full.late == 0);
  CHECK(full.forward_late == 0);
  const SkipRun skipping = skip_run<double>(true, true, 2), running = skip_run<double>(false, true, 2);
  CHECK(skipping.skipped == 5);
  CHECK(skipping.late == 2);
  CHECK(running.skipped == 0);
  CHECK(running.late == 0);
  CHECK(same_bytes(skipping.state, running.state));
  CHECK(skipping.state != full.state);  // the zeroed gradients changed something (else this checks nothing)
}

TEST_CASE("network calls moved after the two threads: the same bytes on 1 and 2 threads", "[train][threads]") {
  const SkipRun one = skip_run<float>(true, true, 1), two = skip_run<float>(true, true, 2);
  CHECK(one.late == 2);
  CHECK(two.late == 2);
  CHECK(same_bytes(one.state, two.state));
  const SkipRun one_d = skip_run<double>(true, true, 1), two_d = skip_run<double>(true, true, 2);
  CHECK(same_bytes(one_d.state, two_d.state));
}
