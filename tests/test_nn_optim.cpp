// AdamW against the update written out by hand, StepLR, gradient-norm clipping, and a small
// regression problem that AdamW solves.
#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "coprou/nn/conv.hpp"
#include "coprou/nn/optim.hpp"

using namespace coprou;

namespace {
// A module with two parameter tensors and one buffer (which the optimiser must skip).
struct Toy {
  nn::Param<double, 1> a, b;
  Tensor1<double> buf;
  Toy() {
    a.resize({3});
    b.resize({2});
    buf.resize(2);
    buf.setConstant(7);
  }
  void visit(const std::string& p, const nn::ParamVisitor<double>& fn) {
    a.visit(p + "a", fn);
    nn::visit_buffer(p + "buf", buf, fn);
    b.visit(p + "b", fn);
  }
};
}  // namespace

TEST_CASE("AdamW matches the PyTorch update", "[nn][optim]") {
  Toy toy;
  toy.a.value.setValues({1.0, -2.0, 0.5});
  toy.b.value.setValues({0.0, 3.0});
  nn::AdamWOptions o;
  o.lr = 0.1;
  o.weight_decay = 0.05;
  nn::AdamW<double> opt(o);
  std::vector<double> p = {1.0, -2.0, 0.5, 0.0, 3.0}, m(5, 0.0), v(5, 0.0);
  const double grads[3][5] = {{0.3, -1.0, 2.0, 0.0, 1e-3}, {-0.1, 0.5, 2.0, 1.0, 1e-3}, {0.2, 0.2, -4.0, 0.0, -1e-3}};
  for (int t = 1; t <= 3; ++t) {
    for (int i = 0; i < 3; ++i) toy.a.grad(i) = grads[t - 1][i];
    for (int i = 0; i < 2; ++i) toy.b.grad(i) = grads[t - 1][3 + i];
    opt.step(toy);
    for (int i = 0; i < 5; ++i) {  // torch.optim.AdamW, written out
      const double g = grads[t - 1][i];
      p[i] *= 1 - o.lr * o.weight_decay;
      m[i] = 0.9 * m[i] + 0.1 * g;
      v[i] = 0.999 * v[i] + 0.001 * g * g;
      const double mhat = m[i] / (1 - std::pow(0.9, t)), vhat = v[i] / (1 - std::pow(0.999, t));
      p[i] -= o.lr * mhat / (std::sqrt(vhat) + 1e-8);
    }
    for (int i = 0; i < 3; ++i) CHECK(toy.a.value(i) == Approx(p[i]).epsilon(1e-12));
    for (int i = 0; i < 2; ++i) CHECK(toy.b.value(i) == Approx(p[3 + i]).epsilon(1e-12));
  }
  CHECK(toy.buf(0) == 7.0);
  CHECK(opt.steps() == 3);
  // The first step moves every parameter with a non-zero gradient by about lr (bias correction).
  Toy fresh;
  fresh.a.value.setConstant(1.0);
  fresh.a.grad.setValues({1e-3, -5.0, 100.0});
  nn::AdamWOptions plain;
  plain.lr = 0.01;
  plain.weight_decay = 0;
  nn::AdamW<double> adam(plain);
  adam.step(fresh);
  CHECK(fresh.a.value(0) == Approx(1.0 - 0.01).epsilon(1e-6));
  CHECK(fresh.a.value(1) == Approx(1.0 + 0.01).epsilon(1e-6));
  CHECK(fresh.a.value(2) == Approx(1.0 - 0.01).epsilon(1e-6));
}

TEST_CASE("StepLR and gradient-norm clipping", "[nn][optim]") {
  nn::StepLR s{1e-4, 10, 0.5};
  CHECK(s.lr(0) == 1e-4);
  CHECK(s.lr(9) == 1e-4);
  CHECK(s.lr(10) == Approx(5e-5));
  CHECK(s.lr(25) == Approx(2.5e-5));
  CHECK(nn::StepLR{3e-4, 0, 0.1}.lr(100) == 3e-4);

  Toy toy;
  toy.a.grad.setValues({3.0, 0.0, 0.0});
  toy.b.grad.setValues({0.0, 4.0});
  CHECK(nn::clip_grad_norm<double>(toy, 0) == Approx(5.0));  // 0: only measure
  CHECK(toy.a.grad(0) == 3.0);
  CHECK(nn::clip_grad_norm<double>(toy, 10.0) == Approx(5.0));  // below the limit: unchanged
  CHECK(toy.b.grad(1) == 4.0);
  CHECK(nn::clip_grad_norm<double>(toy, 1.0) == Approx(5.0));
  CHECK(toy.a.grad(0) == Approx(0.6));
  CHECK(toy.b.grad(1) == Approx(0.8));
  CHECK(nn::clip_grad_norm<double>(toy, 0) == Approx(1.0).epsilon(1e-5));
}

TEST_CASE("AdamW fits a 1x1 convolution to a target", "[nn][optim]") {
  nn::Conv2d<double> target(2, 2, 1, 1, 0, true), model(2, 2, 1, 1, 0, true);
  target.weight.value.setValues({{{{0.5}}, {{-1.0}}}, {{{2.0}}, {{0.25}}}});
  target.bias.value.setValues({0.1, -0.3});
  Tensor4<double> x(4, 2, 3, 3), y, want, dy;
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = std::sin(1.7 * i);
  nn::Conv2dCache<double> c;
  target.forward(x, want, c);
  nn::AdamWOptions o;
  o.lr = 0.05;
  o.weight_decay = 0;
  nn::AdamW<double> opt(o);
  double loss = 0;
  const nn::StepLR schedule{0.02, 1000, 0.1};
  for (int it = 0; it < 1500; ++it) {
    opt.opts.lr = schedule.lr(it);
    nn::zero_grad<double>(model);
    model.forward(x, y, c);
    dy = y - want;  // d(½|y − want|²)/dy
    loss = 0;
    for (Index i = 0; i < dy.size(); ++i) loss += 0.5 * dy.data()[i] * dy.data()[i];
    model.backward(x, dy, nullptr, c);
    opt.step(model);
  }
  CHECK(loss < 1e-4);  // from about 10 at the start
  CHECK(model.weight.value(1, 0, 0, 0) == Approx(2.0).epsilon(1e-3));
}
