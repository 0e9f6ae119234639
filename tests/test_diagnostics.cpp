// The learning diagnostics (eval/diagnostics.hpp) on motions with known answers, and AdamW's
// parameter groups.
#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "coprou/eval/diagnostics.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/train/validate.hpp"

using namespace coprou;

namespace {

Eigen::Matrix4d motion(double tx, double tz, double yaw) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T(0, 0) = std::cos(yaw), T(0, 2) = std::sin(yaw), T(2, 0) = -std::sin(yaw), T(2, 2) = std::cos(yaw);
  T(0, 3) = tx, T(2, 3) = tz;
  return T;
}

std::vector<Eigen::Matrix4d> true_motions(int n) {
  std::vector<Eigen::Matrix4d> m;
  for (int t = 0; t < n; ++t) m.push_back(motion(0.05 * std::sin(0.1 * t), -1.0 - 0.3 * std::cos(0.05 * t), 0.02 * std::sin(0.07 * t)));
  return m;
}

}  // namespace

TEST_CASE("diagnostics: a perfect prediction, its inverse and a constant bias", "[eval][diagnostics]") {
  const auto truth = true_motions(1200);
  std::vector<Eigen::Matrix4d> reversed;
  for (const auto& T : truth) reversed.push_back(T.inverse());
  const eval::MotionDiagnostics p = eval::motion_diagnostics(truth, truth, reversed);
  CHECK(p.fwd_cos == Approx(1.0));
  CHECK(p.rev_cos == Approx(1.0).epsilon(1e-3));  // −t of T⁻¹ is Rᵀt: equal up to the small turn
  CHECK(p.yaw_corr == Approx(1.0));
  CHECK(p.yaw_gain == Approx(1.0));
  CHECK(p.planar_ate == Approx(0.0).margin(1e-6));
  CHECK(p.planar_t_err == Approx(0.0).margin(1e-6));
  // yaw at half the size: correlation 1, gain ½
  std::vector<Eigen::Matrix4d> half;
  for (const auto& T : truth) half.push_back(motion(T(0, 3), T(2, 3), 0.5 * eval::yaw_of(T)));
  const eval::MotionDiagnostics h = eval::motion_diagnostics(half, truth, {});
  CHECK(h.yaw_corr == Approx(1.0));
  CHECK(h.yaw_gain == Approx(0.5).epsilon(1e-6));
  CHECK(std::isnan(h.rev_cos));
  // a constant forward step for both orders: right direction, reversal −1, no yaw information
  const auto cv = train::constant_velocity_motions(int(truth.size()) + 1);
  const eval::MotionDiagnostics c = eval::motion_diagnostics(cv, truth, cv);
  CHECK(c.fwd_cos > 0.99);
  CHECK(c.rev_cos == Approx(-1.0));
  CHECK(c.yaw_corr == 0.0);
  // the prediction of the inverse motion scores −1 on direction
  const eval::MotionDiagnostics inv = eval::motion_diagnostics(reversed, truth, truth);
  CHECK(inv.fwd_cos == Approx(-1.0).epsilon(1e-3));
  CHECK(inv.yaw_corr == Approx(-1.0));
}

TEST_CASE("diagnostics: AUROC", "[eval][diagnostics]") {
  CHECK(eval::auroc({0.1f, 0.2f, 0.8f, 0.9f}, {0, 0, 1, 1}) == 1.0);
  CHECK(eval::auroc({0.1f, 0.2f, 0.8f, 0.9f}, {1, 1, 0, 0}) == 0.0);
  CHECK(eval::auroc({0.5f, 0.5f, 0.5f, 0.5f}, {0, 1, 0, 1}) == 0.5);            // ties count ½
  CHECK(eval::auroc({0.1f, 0.4f, 0.35f, 0.8f}, {0, 0, 1, 1}) == Approx(0.75));  // 3 of 4 pairs ordered
  CHECK(std::isnan(eval::auroc({0.1f, 0.2f}, {0, 0})));
}

namespace {
struct TwoTensors {
  nn::Param<double, 1> a, b;
  TwoTensors() {
    a.resize({3});
    b.resize({3});
  }
  void visit(const std::string& prefix, const nn::ParamVisitor<double>& fn) {
    a.visit(prefix + "depthnet/a", fn);
    b.visit(prefix + "posenet/b", fn);
  }
};
}  // namespace

TEST_CASE("AdamW: parameter groups and the lr scale", "[nn][optim]") {
  TwoTensors m;
  m.a.grad.setValues({1.0, -2.0, 0.5});
  m.b.grad.setValues({1.0, -2.0, 0.5});
  nn::AdamWOptions o;
  o.lr = 1e-3;
  o.weight_decay = 0;
  nn::AdamW<double> opt(o, {{"posenet/", 4e-3, 0.0}});
  opt.lr_scale = 0.5;
  opt.step(m);
  // step 1 moves every element by lr·lr_scale against the sign of its gradient
  for (int i = 0; i < 3; ++i) {
    const double s = m.a.grad(i) > 0 ? -1 : 1;
    CHECK(m.a.value(i) == Approx(s * 0.5e-3).epsilon(1e-6));
    CHECK(m.b.value(i) == Approx(s * 2e-3).epsilon(1e-6));
  }
  CHECK(opt.lr_for("posenet/b") == Approx(2e-3));
  CHECK(opt.lr_for("depthnet/a") == Approx(0.5e-3));
  // the state is visible: two moments per tensor and the step
  int buffers = 0;
  int64_t step = -1;
  opt.visit_state("optimizer/", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.kind == nn::ParamKind::counter) step = *r.count;
    else ++buffers;
  }));
  CHECK(buffers == 4);
  CHECK(step == 1);
  const nn::MultiStepFactor f{{10, 20}, 0.5};
  CHECK(f.factor(9) == 1.0);
  CHECK(f.factor(10) == 0.5);
  CHECK(f.factor(25) == 0.25);
}
