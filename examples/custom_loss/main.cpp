// A user's own loss term joined to coprou's objective, gradient-checked with coprou::testing and
// trained through the trainer's step — the workflow of docs/adding-a-loss-term.md.
//
// The term: a Charbonnier photometric error over the valid pixels of each pair's warped reference,
//   L_pair = Σ_valid sqrt((I_t − Ĩ)² + ε²) / (3·n_valid),
// added to the objective as total += weight · Σ_pairs L_pair. It reads the warp and the warped
// image the objective computed for the pair, and its backward reaches the depth and the pose
// through the library's sample_backward and warp_backward.
//
//   custom_loss               gradient checks (in the objective), then 5 training steps; exit 0
//   custom_loss --plant-bug   the same with a wrong backward: the check fails, naming the wrong
//                             entries, and the exit status is 1
#include <coprou/coprou.hpp>

#include <cmath>
#include <cstring>
#include <iostream>
#include <memory>
#include <vector>

using namespace coprou;

template <typename T>
class CharbonnierTerm : public ObjectiveTerm<T> {
 public:
  T eps = T(1e-2);
  bool plant_bug = false;  // scales part of the backward by 1.3: what a wrong derivative looks like

  std::string name() const override { return "charbonnier"; }

  // forward: L = Σ_valid ρ(I_t − Ĩ) / (3 n),  ρ(e) = sqrt(e² + ε²)
  double forward(const PairView<T>& pair) override {
    const Tensor4<T>& tgt = *pair.inputs->tgt_img;
    const Tensor4<T>& warped = pair.term->warped_img;
    const Tensor3<T>& valid = pair.term->warp.valid;
    if (count_.size() <= pair.index) count_.resize(pair.index + 1);
    double sum = 0, n = 0;
    for (Index b = 0; b < tgt.dimension(0); ++b)
      for (Index y = 0; y < tgt.dimension(2); ++y)
        for (Index x = 0; x < tgt.dimension(3); ++x) {
          if (valid(b, y, x) == T(0)) continue;
          n += 3;
          for (Index c = 0; c < 3; ++c) {
            const T e = tgt(b, c, y, x) - warped(b, c, y, x);
            sum += std::sqrt(static_cast<double>(e * e + eps * eps));
          }
        }
    count_[pair.index] = n;
    return n > 0 ? sum / n : 0.0;
  }

  // backward: ∂L/∂Ĩ = −e / (ρ(e)·3n), then through the sampler and the warp (accumulating).
  void backward(const PairView<T>& pair, double d_value, const PairwiseGrads<T>& g) override {
    const Tensor4<T>& tgt = *pair.inputs->tgt_img;
    const Tensor4<T>& warped = pair.term->warped_img;
    const WarpCache<T>& warp = pair.term->warp;
    const double n = count_.at(pair.index);
    resize_zero(d_warped_, dims_of(tgt));
    if (n == 0) return;
    for (Index b = 0; b < tgt.dimension(0); ++b)
      for (Index y = 0; y < tgt.dimension(2); ++y)
        for (Index x = 0; x < tgt.dimension(3); ++x) {
          if (warp.valid(b, y, x) == T(0)) continue;
          const T bug = plant_bug && (x + y) % 5 == 0 ? T(1.3) : T(1);
          for (Index c = 0; c < 3; ++c) {
            const T e = tgt(b, c, y, x) - warped(b, c, y, x);
            d_warped_(b, c, y, x) = bug * static_cast<T>(-d_value / n) * e / std::sqrt(e * e + eps * eps);
          }
        }
    resize_zero(d_ix_, dims_of(warp.ix));
    resize_zero(d_iy_, dims_of(warp.iy));
    sample_backward(*pair.inputs->ref_img, warp, d_warped_, static_cast<Tensor4<T>*>(nullptr), &d_ix_, &d_iy_);
    warp_backward(*pair.inputs->tgt_depth, warp, &d_ix_, &d_iy_, static_cast<Tensor3<T>*>(nullptr), g.tgt_depth, g.pose);
  }

 private:
  std::vector<double> count_;  // n_valid·3 of each pair
  Tensor4<T> d_warped_;
  Tensor3<T> d_ix_, d_iy_;
};

namespace {

// A smooth texture seen from three camera positions (a small forward and sideways motion).
template <typename T>
void make_frames(Index B, Index H, Index W, Tensor4<T>& tgt, Tensor4<T>& prev, Tensor4<T>& next) {
  Tensor4<T>* frames[3] = {&tgt, &prev, &next};
  const double shift[3] = {0.0, -0.6, 0.6};
  for (int f = 0; f < 3; ++f) {
    frames[f]->resize(B, 3, H, W);
    for (Index b = 0; b < B; ++b)
      for (Index c = 0; c < 3; ++c)
        for (Index y = 0; y < H; ++y)
          for (Index x = 0; x < W; ++x) {
            const double u = (x + shift[f] * (1 + 0.02 * y)) * 12.0 / W, v = y * 12.0 / W;
            (*frames[f])(b, c, y, x) =
                T(std::sin(0.9 * u + c + b) * std::cos(0.7 * v - 0.3 * c) + 0.3 * std::sin(2.3 * u * v / 12.0));
          }
  }
}

template <typename T>
Tensor3<T> intrinsics(Index B, Index H, Index W) {
  Tensor3<T> K(B, 3, 3);
  K.setZero();
  for (Index b = 0; b < B; ++b) {
    K(b, 0, 0) = K(b, 1, 1) = T(0.8 * W);
    K(b, 0, 2) = T(0.5 * (W - 1));
    K(b, 1, 2) = T(0.5 * (H - 1));
    K(b, 2, 2) = T(1);
  }
  return K;
}

// The term inside a preset's objective: the gradient of its contribution (the preset's own
// weights set to 0, so that only the user term and its wiring are under test) against central
// differences, for both depths and both poses of one reference.
bool check_in_objective(bool plant_bug) {
  const Index B = 1, H = 12, W = 16;
  Tensor4<double> tgt, prev, next;
  make_frames(B, H, W, tgt, prev, next);
  Tensor4<double> depth(B, 1, H, W), ref_depth(B, 1, H, W), sigma(B, 1, H, W), ref_sigma(B, 1, H, W);
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      depth(0, 0, y, x) = 3.0 + 0.2 * y + 0.05 * x;
      ref_depth(0, 0, y, x) = 3.1 + 0.18 * y + 0.04 * x;
      sigma(0, 0, y, x) = 0.3 + 0.01 * x;
      ref_sigma(0, 0, y, x) = 0.35 + 0.01 * y;
    }
  Tensor2<double> pose(B, 6), pose_inv(B, 6);
  pose.setValues({{0.05, -0.02, 0.2, 0.01, -0.02, 0.005}});
  pose_inv.setValues({{-0.04, 0.02, -0.19, -0.01, 0.02, -0.004}});
  const Tensor3<double> K = intrinsics<double>(B, H, W);

  LossConfig cfg = LossConfig::preset_config("coprou-official");
  cfg.w_photo = cfg.w_geo = cfg.w_smooth = 0;
  Objective<double> objective(cfg);
  auto term = std::make_shared<CharbonnierTerm<double>>();
  term->plant_bug = plant_bug;
  objective.add_term(term, 0.5);

  ObjectiveInputs<double> in;
  in.tgt_img = &tgt;
  in.intrinsics = &K;
  in.tgt_depth = &depth;
  in.tgt_sigma = &sigma;
  in.ref_imgs = {&prev};
  in.ref_depths = {&ref_depth};
  in.ref_sigmas = {&ref_sigma};
  in.poses = {&pose};
  in.poses_inv = {&pose_inv};
  const LossValues v = objective.forward(in);
  std::cout << "objective total " << v.total << " = 0.5 · " << v.custom.at(0).name << " " << v.custom.at(0).value
            << "\n";

  Tensor4<double> d_depth(B, 1, H, W), d_ref_depth(B, 1, H, W);
  Tensor2<double> d_pose(B, 6), d_pose_inv(B, 6);
  for (auto* t : {&d_depth, &d_ref_depth}) t->setZero();
  for (auto* t : {&d_pose, &d_pose_inv}) t->setZero();
  ObjectiveGrads<double> g;
  g.tgt_depth = &d_depth;
  g.ref_depths = {&d_ref_depth};
  g.poses = {&d_pose};
  g.poses_inv = {&d_pose_inv};
  objective.backward(g);

  auto loss = [&] { return objective.forward(in).total; };
  testing::GradCheckOptions opts;
  opts.tolerance = 1e-5;
  opts.step = 1e-5;  // a mean over many pixels is O(1): h ≈ (ε_machine)^(1/3) balances round-off
  bool ok = true;
  for (auto c : {std::make_pair("d/d tgt_depth", std::make_pair(&depth, &d_depth)),
                 std::make_pair("d/d ref_depth", std::make_pair(&ref_depth, &d_ref_depth))}) {
    const auto r = testing::check_gradient(std::string("charbonnier ") + c.first, c.second.first->data(),
                                           c.second.first->size(), c.second.second->data(), loss, opts);
    std::cout << r.str() << "\n";
    ok = ok && r.ok;
  }
  opts.step = 1e-7;  // a pose moves every pixel: keep the bilinear cells fixed within the step
  for (auto c : {std::make_pair("d/d pose", std::make_pair(&pose, &d_pose)),
                 std::make_pair("d/d pose_inv", std::make_pair(&pose_inv, &d_pose_inv))}) {
    const auto r = testing::check_gradient(std::string("charbonnier ") + c.first, c.second.first->data(),
                                           c.second.first->size(), c.second.second->data(), loss, opts);
    std::cout << r.str() << "\n";
    ok = ok && r.ok;
  }
  return ok;
}

// The term in training: the trainer's own step (DepthNet on three frames, PoseNet on four pairs,
// the coprou-official objective plus the term) and AdamW, a few steps on small float frames.
bool train_with_term(int steps) {
  const Index B = 2, H = 32, W = 104;
  Tensor4<float> tgt, prev, next;
  make_frames(B, H, W, tgt, prev, next);
  const Tensor3<float> K = intrinsics<float>(B, H, W);
  train::VoModel<float> model(0.25, 0.25);
  train::init_weights(model, 1);
  train::TrainStep<float> step(LossConfig::preset_config("coprou-official"));
  step.objective().add_term(std::make_shared<CharbonnierTerm<float>>(), 0.5);
  nn::AdamWOptions o;
  o.lr = 1e-4;
  nn::AdamW<float> adam(o);
  train::StepInputs<float> in;
  in.tgt = &tgt;
  in.refs = {&prev, &next};
  in.intrinsics = &K;
  bool ok = true;
  for (int s = 1; s <= steps; ++s) {
    const LossValues v = step.run(model, in);
    adam.step(model);
    std::cout << "step " << s << ": total " << v.total << " (photometric " << v.photometric << ", geometry "
              << v.geometry << ", smoothness " << v.smoothness << ", charbonnier " << v.custom.at(0).value << ")\n";
    ok = ok && std::isfinite(v.total) && v.custom.size() == 1 && v.custom[0].value > 0;
  }
  return ok;
}

}  // namespace

int main(int argc, char** argv) {
  const bool plant_bug = argc > 1 && std::strcmp(argv[1], "--plant-bug") == 0;
  if (argc > 2 || (argc == 2 && !plant_bug)) {
    std::cerr << "usage: custom_loss [--plant-bug]\n";
    return 2;
  }
  if (!check_in_objective(plant_bug)) {
    std::cerr << "custom_loss: the gradient check failed" << (plant_bug ? " (the planted bug was caught)" : "") << "\n";
    return 1;
  }
  if (!train_with_term(5)) {
    std::cerr << "custom_loss: training with the term gave a non-finite loss\n";
    return 1;
  }
  return 0;
}
