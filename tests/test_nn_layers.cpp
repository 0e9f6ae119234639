// nn layers: double-precision gradient checks (input and parameter gradients) for every layer,
// accumulation (+=) semantics, BatchNorm running statistics, and checks that a wrong gradient fails.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <map>
#include <numeric>
#include <string>
#include <vector>

#include "coprou/core/rng.hpp"
#include "coprou/nn/activations.hpp"
#include "coprou/nn/batchnorm.hpp"
#include "coprou/nn/conv.hpp"
#include "coprou/nn/pooling.hpp"
#include "coprou/nn/resnet.hpp"
#include "coprou/nn/upsample.hpp"
#include "coprou/testing/gradcheck.hpp"

#include "vjp_check.hpp"

#ifdef _OPENMP
#include <omp.h>
#endif

using namespace coprou;
using coprou::testing::check_vjp;
using coprou::testing::GradCheckOptions;
using coprou::testing::GradCheckReport;

namespace {

template <int R>
void fill_uniform(Tensor<double, R>& t, Rng& rng, double lo = -1, double hi = 1) {
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = rng.uniform(lo, hi);
}
// Values with |v| ≥ margin (away from the ReLU kink).
template <int R>
void fill_away_from_zero(Tensor<double, R>& t, Rng& rng, double margin = 0.05) {
  for (Index i = 0; i < t.size(); ++i) {
    const double v = rng.uniform(margin, 1.0);
    t.data()[i] = rng.uniform() < 0.5 ? -v : v;
  }
}
template <typename Module>
void randomize_params(Module& m, Rng& rng, double scale = 0.5) {
  m.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.kind == nn::ParamKind::counter) return;
    for (int64_t i = 0; i < r.size; ++i) r.value[i] = r.value[i] + scale * rng.uniform(-1, 1);
    if (r.kind == nn::ParamKind::buffer && r.name.find("running_var") != std::string::npos)
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = 0.5 + rng.uniform();
  }));
}

GradCheckOptions tight() {
  GradCheckOptions o;
  o.tolerance = 1e-6;
  return o;
}

/// VJP check of y = f(x) for a tensor output. `fwd()` recomputes and returns the output from the
/// current values of x; `bwd(dy, grad)` writes Jᵀdy into `grad` (n entries, zeroed by the caller).
template <int R>
GradCheckReport vjp(const std::string& name, double* x, int64_t n,
                    const std::function<const Tensor<double, R>&()>& fwd,
                    const std::function<void(const Tensor<double, R>&, double*)>& bwd,
                    GradCheckOptions opts = tight()) {
  return vjp_check::tensor_vjp<R>(name, x, n, fwd, bwd, opts);
}

/// Copies the gradient of one parameter (by name) into `grad`.
template <typename Module>
void grad_of(Module& m, const std::string& name, double* grad) {
  bool found = false;
  m.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.name == name) {
      std::copy(r.grad, r.grad + r.size, grad);
      found = true;
    }
  }));
  REQUIRE(found);
}
template <typename Module>
nn::ParamRef<double> param(Module& m, const std::string& name) {
  nn::ParamRef<double> out;
  m.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.name == name) out = r;
  }));
  REQUIRE(out.value);
  return out;
}

#define REQUIRE_GRAD(report)   \
  do {                         \
    const auto& rep_ = report; \
    INFO(rep_.str());          \
    CHECK(rep_.ok);            \
  } while (0)

/// Checks dx and every parameter gradient of a layer with forward(x, y, cache) /
/// backward(x, dy, dx*, cache).
template <typename Layer, typename Cache>
void check_layer(const std::string& name, Layer& layer, Tensor4<double>& x, GradCheckOptions opts = tight()) {
  Cache cache;
  Tensor4<double> y, dx;
  auto fwd = [&]() -> const Tensor4<double>& {
    layer.forward(x, y, cache);
    return y;
  };
  REQUIRE_GRAD(vjp<4>(name + " dx", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    layer.backward(x, dy, &dx, cache);
    std::copy(dx.data(), dx.data() + dx.size(), g);
  }, opts));
  std::vector<std::string> names;
  layer.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.kind == nn::ParamKind::parameter) names.push_back(r.name);
  }));
  for (const auto& pn : names) {
    auto p = param(layer, pn);
    REQUIRE_GRAD(vjp<4>(name + " d" + pn, p.value, p.size, fwd, [&](const Tensor4<double>& dy, double* g) {
      nn::zero_grad<double>(layer);
      layer.backward(x, dy, nullptr, cache);
      grad_of(layer, pn, g);
    }, opts));
  }
}

}  // namespace

TEST_CASE("Conv2d gradients: kernel, stride, zero and reflection padding, bias", "[nn][conv]") {
  struct Cfg {
    Index k, s, p;
    bool bias;
    nn::Padding mode;
  };
  const std::vector<Cfg> cfgs = {
      {3, 1, 1, true, nn::Padding::zeros},   {3, 2, 1, false, nn::Padding::zeros},
      {3, 1, 0, true, nn::Padding::zeros},   {3, 1, 1, true, nn::Padding::reflect},
      {3, 2, 1, false, nn::Padding::reflect}, {7, 2, 3, false, nn::Padding::zeros},
      {1, 1, 0, true, nn::Padding::zeros},   {1, 2, 0, false, nn::Padding::zeros},
      {2, 2, 0, true, nn::Padding::zeros}};
  Rng rng(11);
  for (const auto& c : cfgs) {
    nn::Conv2d<double> conv(2, 3, c.k, c.s, c.p, c.bias, c.mode);
    fill_uniform(conv.weight.value, rng);
    if (c.bias) fill_uniform(conv.bias.value, rng);
    Tensor4<double> x(2, 2, 7, 6);
    fill_uniform(x, rng);
    const std::string name = "conv k" + std::to_string(c.k) + " s" + std::to_string(c.s) + " p" +
                             std::to_string(c.p) + (c.mode == nn::Padding::reflect ? " reflect" : " zeros");
    check_layer<nn::Conv2d<double>, nn::Conv2dCache<double>>(name, conv, x);
  }
}

TEST_CASE("Conv2d matches a direct convolution, reflection included", "[nn][conv]") {
  Rng rng(5);
  for (auto mode : {nn::Padding::zeros, nn::Padding::reflect}) {
    nn::Conv2d<double> conv(2, 2, 3, 2, 1, true, mode);
    fill_uniform(conv.weight.value, rng);
    fill_uniform(conv.bias.value, rng);
    Tensor4<double> x(1, 2, 5, 6), y;
    fill_uniform(x, rng);
    nn::Conv2dCache<double> cache;
    conv.forward(x, y, cache);
    REQUIRE(shape_of(y) == std::vector<int64_t>{1, 2, 3, 3});
    auto src = [&](Index i, Index n) -> Index {
      if (i >= 0 && i < n) return i;
      if (mode == nn::Padding::zeros) return -1;
      return i < 0 ? -i : 2 * n - 2 - i;
    };
    for (Index o = 0; o < 2; ++o)
      for (Index oy = 0; oy < 3; ++oy)
        for (Index ox = 0; ox < 3; ++ox) {
          double s = conv.bias.value(o);
          for (Index c = 0; c < 2; ++c)
            for (Index ky = 0; ky < 3; ++ky)
              for (Index kx = 0; kx < 3; ++kx) {
                const Index iy = src(oy * 2 - 1 + ky, 5), ix = src(ox * 2 - 1 + kx, 6);
                if (iy >= 0 && ix >= 0) s += conv.weight.value(o, c, ky, kx) * x(0, c, iy, ix);
              }
          CHECK(y(0, o, oy, ox) == Approx(s).epsilon(1e-12));
        }
  }
}

TEST_CASE("Conv2d in bands of output rows matches a direct convolution, forward and backward", "[nn][conv]") {
  // a 7x7/2 conv, one item a chunk, whose item has more column entries than a band: 14 output
  // rows a band, the last band 11 rows
  Rng rng(17);
  const Index Ci = 3, Co = 4, H = 50, W = 61, k = 7, s = 2, p = 3;
  for (auto mode : {nn::Padding::zeros, nn::Padding::reflect}) {
    nn::Conv2d<double> conv(Ci, Co, k, s, p, true, mode);
    const Index Ho = conv.out_size(H), Wo = conv.out_size(W), K = Ci * k * k;
    REQUIRE(K * Ho * Wo > nn::Conv2d<double>::kBandScalars);
    REQUIRE(nn::Conv2d<double>::band_rows(K, Ho, Wo) == 14);
    conv.chunk_scalars = K * Ho * Wo;  // one item a chunk: the banded path
    REQUIRE(conv.chunk_items(2, K * Ho * Wo) == 1);
    fill_uniform(conv.weight.value, rng);
    fill_uniform(conv.bias.value, rng);
    Tensor4<double> x(2, Ci, H, W), y, dy(2, Co, Ho, Wo), dx(2, Ci, H, W);
    fill_uniform(x, rng);
    fill_uniform(dy, rng);
    dx.setZero();
    nn::ConvScratch<double> scratch;
    conv.forward(x, y, scratch);
    conv.backward(x, dy, &dx, scratch);
    auto src = [&](Index i, Index n) -> Index {
      if (i >= 0 && i < n) return i;
      if (mode == nn::Padding::zeros) return -1;
      return i < 0 ? -i : 2 * n - 2 - i;
    };
    Tensor4<double> y_ref(2, Co, Ho, Wo), dx_ref(2, Ci, H, W), dw_ref(Co, Ci, k, k);
    dx_ref.setZero();
    dw_ref.setZero();
    std::vector<double> db_ref(Co, 0.0);
    for (Index b = 0; b < 2; ++b)
      for (Index o = 0; o < Co; ++o)
        for (Index oy = 0; oy < Ho; ++oy)
          for (Index ox = 0; ox < Wo; ++ox) {
            double acc = conv.bias.value(o);
            const double g = dy(b, o, oy, ox);
            db_ref[o] += g;
            for (Index c = 0; c < Ci; ++c)
              for (Index ky = 0; ky < k; ++ky)
                for (Index kx = 0; kx < k; ++kx) {
                  const Index iy = src(oy * s - p + ky, H), ix = src(ox * s - p + kx, W);
                  if (iy < 0 || ix < 0) continue;
                  acc += conv.weight.value(o, c, ky, kx) * x(b, c, iy, ix);
                  dw_ref(o, c, ky, kx) += g * x(b, c, iy, ix);
                  dx_ref(b, c, iy, ix) += g * conv.weight.value(o, c, ky, kx);
                }
            y_ref(b, o, oy, ox) = acc;
          }
    for (Index i = 0; i < y.size(); ++i) REQUIRE(y.data()[i] == Approx(y_ref.data()[i]).epsilon(1e-12).margin(1e-12));
    for (Index i = 0; i < dx.size(); ++i)
      REQUIRE(dx.data()[i] == Approx(dx_ref.data()[i]).epsilon(1e-12).margin(1e-12));
    for (Index i = 0; i < dw_ref.size(); ++i)
      REQUIRE(conv.weight.grad.data()[i] == Approx(dw_ref.data()[i]).epsilon(1e-12).margin(1e-12));
    for (Index o = 0; o < Co; ++o) REQUIRE(conv.bias.grad(o) == Approx(db_ref[o]).epsilon(1e-12));
  }
}

TEST_CASE("Conv2d over chunks of the batch equals one item at a time", "[nn][conv]") {
  Rng rng(41);
  for (auto mode : {nn::Padding::zeros, nn::Padding::reflect})
    for (Index k : {1, 3}) {
      nn::Conv2d<double> conv(3, 4, k, k == 3 ? 2 : 1, k == 3 ? 1 : 0, true, mode);
      fill_uniform(conv.weight.value, rng);
      fill_uniform(conv.bias.value, rng);
      Tensor4<double> x(5, 3, 7, 6);
      fill_uniform(x, rng);
      const Index KP = 3 * k * k * conv.out_size(7) * conv.out_size(6);
      // chunks of 1 (per item), 2 (2 + 2 + 1) and 5 (the whole batch)
      std::vector<std::vector<double>> runs;
      for (Index items : {1, 2, 5}) {
        conv.chunk_scalars = items * KP;
        REQUIRE(conv.chunk_items(5, KP) == items);
        nn::zero_grad<double>(conv);
        nn::ConvScratch<double> scratch;
        Tensor4<double> y, dx(dims_of(x));
        dx.setZero();
        conv.forward(x, y, scratch);
        Tensor4<double> dy = y;
        conv.backward(x, dy, &dx, scratch);
        std::vector<double> out(y.data(), y.data() + y.size());
        out.insert(out.end(), dx.data(), dx.data() + dx.size());
        out.insert(out.end(), conv.weight.grad.data(), conv.weight.grad.data() + conv.weight.grad.size());
        out.insert(out.end(), conv.bias.grad.data(), conv.bias.grad.data() + conv.bias.grad.size());
        runs.push_back(out);
      }
      for (size_t r = 1; r < runs.size(); ++r) {
        REQUIRE(runs[r].size() == runs[0].size());
        for (size_t i = 0; i < runs[0].size(); ++i) CHECK(runs[r][i] == Approx(runs[0][i]).epsilon(1e-12).margin(1e-12));
      }
    }
}

// The Winograd path against im2col (the oracle) on the shapes where tiles and padding meet:
// odd and even sizes (tiles past the edge), sizes 1 and 2 (reflection replicates / reflects onto
// the only other cell), chunks of one item and of the whole batch, with and without dx.
TEST_CASE("Winograd F(2x2,3x3), F(4x4,3x3) and direct equal im2col, forward and backward", "[nn][conv][winograd]") {
  Rng rng(77);
  const std::vector<std::pair<Index, Index>> sizes = {{1, 1}, {1, 5}, {2, 2}, {2, 3}, {3, 1},
                                                       {5, 4}, {4, 7}, {7, 6}, {8, 8}, {9, 10}, {6, 13}};
  for (auto mode : {nn::Padding::zeros, nn::Padding::reflect})
    for (const auto& hw : sizes)
      for (Index chunk : {1, 3}) {
        const Index B = 3, H = hw.first, W = hw.second;
        nn::Conv2d<double> conv(3, 5, 3, 1, 1, true, mode);
        fill_uniform(conv.weight.value, rng);
        fill_uniform(conv.bias.value, rng);
        Tensor4<double> x(B, 3, H, W), dy(B, 5, H, W);
        fill_uniform(x, rng);
        fill_uniform(dy, rng);
        std::vector<std::vector<double>> runs;
        for (auto algo : {nn::ConvAlgorithm::im2col, nn::ConvAlgorithm::winograd, nn::ConvAlgorithm::winograd4,
                          nn::ConvAlgorithm::direct}) {
          conv.algorithm = algo;
          REQUIRE(conv.winograd_tile(B, H, W) ==
                  (algo == nn::ConvAlgorithm::winograd ? 2 : algo == nn::ConvAlgorithm::winograd4 ? 4 : 0));
          REQUIRE(conv.uses_direct() == (algo == nn::ConvAlgorithm::direct));
          // chunks of `chunk` items on both paths
          conv.chunk_scalars = chunk * std::max<Index>({27 * H * W, 16 * 5 * ((H + 1) / 2) * ((W + 1) / 2),
                                                        36 * 5 * ((H + 3) / 4) * ((W + 3) / 4)});
          nn::zero_grad<double>(conv);
          nn::ConvScratch<double> scratch;
          Tensor4<double> y, dx(dims_of(x));
          dx.setConstant(0.25);  // backward adds into dx
          conv.forward(x, y, scratch);
          conv.backward(x, dy, &dx, scratch);
          conv.backward(x, dy, nullptr, scratch);  // parameters only: adds the same again
          std::vector<double> out(y.data(), y.data() + y.size());
          out.insert(out.end(), dx.data(), dx.data() + dx.size());
          out.insert(out.end(), conv.weight.grad.data(), conv.weight.grad.data() + conv.weight.grad.size());
          out.insert(out.end(), conv.bias.grad.data(), conv.bias.grad.data() + conv.bias.grad.size());
          runs.push_back(out);
        }
        INFO("H " << H << " W " << W << " chunk " << chunk << (mode == nn::Padding::reflect ? " reflect" : " zeros"));
        for (size_t r = 1; r < runs.size(); ++r) {
          INFO((r < 3 ? "tile " + std::to_string(2 * r) : std::string("direct")));
          REQUIRE(runs[r].size() == runs[0].size());
          double worst = 0;
          for (size_t i = 0; i < runs[0].size(); ++i) worst = std::max(worst, std::abs(runs[r][i] - runs[0][i]));
          CHECK(worst < 1e-12);
        }
      }
}

// backward(..., dx_add = false) overwrites dx: every value is the one added into a zeroed dx, to
// rounding (with reflection a border cell sums its terms in another order), and dx starts as NaN,
// so a value left unwritten fails; on every path and padding, odd sizes too.
TEST_CASE("Conv2d backward overwrites dx when asked, on every path", "[nn][conv][winograd]") {
  Rng rng(80);
  for (auto algo : {nn::ConvAlgorithm::im2col, nn::ConvAlgorithm::winograd, nn::ConvAlgorithm::winograd4,
                    nn::ConvAlgorithm::direct})
    for (auto mode : {nn::Padding::zeros, nn::Padding::reflect})
      for (const auto& hw : std::vector<std::pair<Index, Index>>{{1, 1}, {3, 5}, {9, 10}, {6, 13}}) {
        const Index B = 2, H = hw.first, W = hw.second;
        nn::Conv2d<double> conv(3, 4, 3, 1, 1, true, mode);
        conv.algorithm = algo;
        fill_uniform(conv.weight.value, rng);
        Tensor4<double> x(B, 3, H, W), dy(B, 4, H, W);
        fill_uniform(x, rng);
        fill_uniform(dy, rng);
        nn::ConvScratch<double> scratch;
        Tensor4<double> added(dims_of(x)), written(dims_of(x));
        added.setZero();
        written.setConstant(std::numeric_limits<double>::quiet_NaN());
        conv.backward(x, dy, &added, scratch);
        conv.backward(x, dy, &written, scratch, false);
        Tensor4<double> resized;  // a wrong shape is resized
        conv.backward(x, dy, &resized, scratch, false);
        INFO("H " << H << " W " << W << " tile " << conv.winograd_tile(B, H, W) << (conv.uses_direct() ? " direct" : "")
                  << (mode == nn::Padding::reflect ? " reflect" : " zeros"));
        REQUIRE(resized.size() == added.size());
        Index differ = 0;
        for (Index i = 0; i < added.size(); ++i)
          differ += !(std::abs(written.data()[i] - added.data()[i]) <= 1e-14) +
                    !(std::abs(resized.data()[i] - added.data()[i]) <= 1e-14);
        CHECK(differ == 0);
      }
}

TEST_CASE("Winograd and direct convolution gradients, zero and reflection padding", "[nn][conv][winograd]") {
  Rng rng(78);
  for (auto algo : {nn::ConvAlgorithm::winograd, nn::ConvAlgorithm::winograd4, nn::ConvAlgorithm::direct})
  for (auto mode : {nn::Padding::zeros, nn::Padding::reflect})
    for (const auto& hw : std::vector<std::pair<Index, Index>>{{5, 6}, {2, 3}, {9, 6}}) {
      nn::Conv2d<double> conv(2, 3, 3, 1, 1, true, mode);
      conv.algorithm = algo;
      fill_uniform(conv.weight.value, rng);
      fill_uniform(conv.bias.value, rng);
      Tensor4<double> x(2, 2, hw.first, hw.second);
      fill_uniform(x, rng);
      // y is linear in x and in the weights, so a central difference is exact for any step; a
      // larger one than the default keeps its rounding (eps·|f|/h) well below the tolerance.
      GradCheckOptions opts = tight();
      opts.step = 1e-3;
      check_layer<nn::Conv2d<double>, nn::ConvScratch<double>>(
          std::string(algo == nn::ConvAlgorithm::winograd    ? "winograd "
                      : algo == nn::ConvAlgorithm::winograd4 ? "winograd4 "
                                                             : "direct ") +
              std::to_string(hw.first) +
              "x" + std::to_string(hw.second) +
              (mode == nn::Padding::reflect ? " reflect" : " zeros"),
          conv, x, opts);
    }
}

TEST_CASE("automatic picks Winograd only for 3x3 stride 1 pad 1 with enough channels and pixels", "[nn][conv][winograd]") {
  CHECK(nn::Conv2d<float>(64, 64, 3, 1, 1).uses_winograd(4, 32, 104));
  CHECK(nn::Conv2d<float>(16, 16, 3, 1, 1, true, nn::Padding::reflect).uses_winograd(1, 32, 16));
  // F(4x4) from 8 rows and 48 columns on, F(2x2) below
  CHECK(nn::Conv2d<float>(64, 64, 3, 1, 1).winograd_tile(4, 32, 104) == 4);
  CHECK(nn::Conv2d<float>(64, 64, 3, 1, 1).winograd_tile(4, 8, 48) == 4);
  CHECK(nn::Conv2d<float>(256, 256, 3, 1, 1).winograd_tile(4, 8, 26) == 2);
  CHECK(nn::Conv2d<float>(64, 64, 3, 1, 1).winograd_tile(4, 7, 104) == 2);
  CHECK(nn::Conv2d<float>(16, 16, 3, 1, 1, true, nn::Padding::reflect).winograd_tile(1, 32, 16) == 2);
  CHECK_FALSE(nn::Conv2d<float>(16, 16, 3, 1, 1).uses_winograd(1, 31, 16));  // 496 pixels
  CHECK_FALSE(nn::Conv2d<float>(512, 512, 3, 1, 1).uses_winograd(4, 4, 13));
  CHECK_FALSE(nn::Conv2d<float>(16, 2, 3, 1, 1, true, nn::Padding::reflect).uses_winograd(4, 128, 416));
  CHECK_FALSE(nn::Conv2d<float>(64, 64, 3, 2, 1).uses_winograd(4, 32, 104));
  CHECK_FALSE(nn::Conv2d<float>(64, 64, 3, 1, 0).uses_winograd(4, 32, 104));
  CHECK_FALSE(nn::Conv2d<float>(64, 64, 1, 1, 0).uses_winograd(4, 32, 104));
  nn::Conv2d<float> forced(64, 64, 3, 1, 1);
  forced.algorithm = nn::ConvAlgorithm::im2col;
  CHECK_FALSE(forced.uses_winograd(4, 32, 104));
  forced.algorithm = nn::ConvAlgorithm::winograd;
  CHECK(forced.uses_winograd(1, 2, 2));
  CHECK(forced.winograd_tile(4, 32, 104) == 2);
  forced.algorithm = nn::ConvAlgorithm::winograd4;
  CHECK(forced.winograd_tile(1, 2, 2) == 4);
  nn::default_conv_algorithm() = nn::ConvAlgorithm::im2col;
  CHECK_FALSE(nn::Conv2d<float>(64, 64, 3, 1, 1).uses_winograd(4, 32, 104));
  CHECK_FALSE(nn::Conv2d<float>(16, 2, 3, 1, 1).uses_direct());
  nn::default_conv_algorithm() = nn::ConvAlgorithm::automatic;
}

TEST_CASE("ConvTimes counts every call by shape and path, and changes no value", "[nn][conv][timing]") {
  Rng rng(81);
  nn::Conv2d<float> head(16, 2, 3, 1, 1, true, nn::Padding::reflect), body(8, 8, 3, 1, 1), stem(3, 8, 7, 2, 3);
  for (auto* c : {&head, &body, &stem})
    for (Index i = 0; i < c->weight.value.size(); ++i) c->weight.value.data()[i] = float(rng.uniform(-0.2, 0.2));
  Tensor4<float> xh(2, 16, 9, 12), xb(2, 8, 16, 32), xs(2, 3, 16, 20);
  for (auto* x : {&xh, &xb, &xs})
    for (Index i = 0; i < x->size(); ++i) x->data()[i] = float(rng.uniform(-1, 1));
  auto run = [&](std::vector<float>& out) {
    out.clear();
    for (auto p : {std::make_pair(&head, &xh), std::make_pair(&body, &xb), std::make_pair(&stem, &xs)}) {
      nn::zero_grad<float>(*p.first);
      nn::ConvScratch<float> scratch;
      Tensor4<float> y, dx;
      p.first->forward(*p.second, y, scratch);
      p.first->backward(*p.second, y, &dx, scratch, false);
      p.first->backward(*p.second, y, nullptr, scratch);
      out.insert(out.end(), y.data(), y.data() + y.size());
      out.insert(out.end(), dx.data(), dx.data() + dx.size());
      out.insert(out.end(), p.first->weight.grad.data(), p.first->weight.grad.data() + p.first->weight.grad.size());
    }
  };
  std::vector<float> plain, timed, after;
  run(plain);
  nn::ConvTimes times;
  nn::conv_times() = &times;
  run(timed);
  nn::conv_times() = nullptr;
  const auto rows = times.rows;
  run(after);
  CHECK(timed == plain);
  CHECK(after == plain);
  CHECK(times.rows.size() == 3);  // nothing added once unset
  std::map<std::string, nn::ConvTimes::Key> by_path;
  for (const auto& r : rows) {
    by_path[r.first.path] = r.first;
    CHECK(r.second.forward_calls == 1);
    CHECK(r.second.backward_calls == 2);
    CHECK(r.second.forward_ms >= 0);
    CHECK(r.second.backward_ms >= 0);
  }
  REQUIRE(by_path.count("direct"));
  REQUIRE(by_path.count("winograd2"));  // 8 channels, 16×32: F(2×2) (F(4×4) from 48 columns)
  REQUIRE(by_path.count("im2col"));
  CHECK(by_path["direct"].in == 16);
  CHECK(by_path["direct"].out == 2);
  CHECK(by_path["direct"].height == 9);
  CHECK(by_path["direct"].width == 12);
  CHECK(by_path["im2col"].kernel == 7);
  CHECK(by_path["im2col"].stride == 2);
  CHECK(by_path["im2col"].batch == 2);
}

TEST_CASE("automatic picks the direct path for 3x3 stride 1 pad 1 with at most 4 output channels", "[nn][conv]") {
  CHECK(nn::Conv2d<float>(16, 2, 3, 1, 1, true, nn::Padding::reflect).uses_direct());
  CHECK(nn::Conv2d<float>(128, 4, 3, 1, 1).uses_direct());
  CHECK_FALSE(nn::Conv2d<float>(16, 5, 3, 1, 1).uses_direct());
  CHECK_FALSE(nn::Conv2d<float>(16, 2, 3, 2, 1).uses_direct());
  CHECK_FALSE(nn::Conv2d<float>(16, 2, 1, 1, 0).uses_direct());
  CHECK_FALSE(nn::Conv2d<float>(3, 64, 7, 2, 3).uses_direct());
  nn::Conv2d<float> forced(16, 2, 3, 1, 1);
  forced.algorithm = nn::ConvAlgorithm::im2col;
  CHECK_FALSE(forced.uses_direct());
  forced.algorithm = nn::ConvAlgorithm::winograd;
  CHECK_FALSE(forced.uses_direct());
  nn::Conv2d<float> wide(64, 64, 3, 1, 1);
  wide.algorithm = nn::ConvAlgorithm::direct;
  CHECK(wide.uses_direct());
  CHECK(wide.winograd_tile(4, 32, 104) == 0);
}

#ifdef _OPENMP
// conv's forward and backward on x and dy with 1 and then 2 threads give the same bytes: y, dx and
// the weight and bias gradients.
void check_conv_bytes_at_1_and_2_threads(nn::Conv2d<float>& conv, const Tensor4<float>& x,
                                         const Tensor4<float>& dy) {
  std::vector<std::vector<float>> runs;
  const int saved = omp_get_max_threads();
  for (int threads : {1, 2}) {
    omp_set_num_threads(threads);
    nn::zero_grad<float>(conv);
    nn::ConvScratch<float> scratch;
    Tensor4<float> y, dx(dims_of(x));
    dx.setZero();
    conv.forward(x, y, scratch);
    conv.backward(x, dy, &dx, scratch);
    std::vector<float> out(y.data(), y.data() + y.size());
    out.insert(out.end(), dx.data(), dx.data() + dx.size());
    out.insert(out.end(), conv.weight.grad.data(), conv.weight.grad.data() + conv.weight.grad.size());
    out.insert(out.end(), conv.bias.grad.data(), conv.bias.grad.data() + conv.bias.grad.size());
    runs.push_back(out);
  }
  omp_set_num_threads(saved);
  REQUIRE(runs[0].size() == runs[1].size());
  CHECK(std::memcmp(runs[0].data(), runs[1].data(), runs[0].size() * sizeof(float)) == 0);
}

// Winograd's GEMMs are split over ξ, each serial, and the direct path computes every value on one
// thread, so 1 and 2 threads give the same bytes even at the top level.
TEST_CASE("Winograd and direct convolution give the same bytes with 1 and 2 threads", "[nn][conv][winograd]") {
  Rng rng(79);
  nn::Conv2d<float> conv(32, 48, 3, 1, 1, true, nn::Padding::reflect);
  for (Index i = 0; i < conv.weight.value.size(); ++i) conv.weight.value.data()[i] = float(rng.uniform(-0.1, 0.1));
  Tensor4<float> x(3, 32, 21, 34), dy(3, 48, 21, 34);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-1, 1));
  for (Index i = 0; i < dy.size(); ++i) dy.data()[i] = float(rng.uniform(-1, 1));
  for (auto algo : {nn::ConvAlgorithm::winograd, nn::ConvAlgorithm::winograd4, nn::ConvAlgorithm::direct}) {
    conv.algorithm = algo;
    REQUIRE((conv.uses_winograd(3, 21, 34) || conv.uses_direct()));
    check_conv_bytes_at_1_and_2_threads(conv, x, dy);
  }
}

// The banded im2col path (one item a chunk, more column entries than a band): forward runs the
// bands on the threads, each serial; backward walks them in order with the threaded product.
TEST_CASE("im2col in bands gives the same bytes with 1 and 2 threads", "[nn][conv]") {
  Rng rng(83);
  nn::Conv2d<float> conv(6, 16, 7, 2, 3, true, nn::Padding::zeros);
  for (Index i = 0; i < conv.weight.value.size(); ++i) conv.weight.value.data()[i] = float(rng.uniform(-0.1, 0.1));
  const Index H = 64, W = 90, Ho = conv.out_size(H), Wo = conv.out_size(W), K = 6 * 49;
  conv.chunk_scalars = K * Ho * Wo;
  REQUIRE(conv.chunk_items(2, K * Ho * Wo) == 1);
  REQUIRE(nn::Conv2d<float>::band_rows(K, Ho, Wo) < Ho);
  Tensor4<float> x(2, 6, H, W), dy(2, 16, Ho, Wo);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.uniform(-1, 1));
  for (Index i = 0; i < dy.size(); ++i) dy.data()[i] = float(rng.uniform(-1, 1));
  check_conv_bytes_at_1_and_2_threads(conv, x, dy);
}
#endif

#ifdef _OPENMP
// nn::product at the top level cuts C into tiles run on the threads; each tile must hold the
// bits of the one serial product (Eigen's inner blocking depends on K alone), in float and double,
// for every transpose, with and without accumulation, with K above Eigen's block depth.
template <typename T>
void check_tiled_product(Index M, Index N, Index K, bool transA, bool transB, bool accumulate, Rng& rng) {
  std::vector<T> A(size_t(M * K)), B(size_t(K * N)), C0(size_t(M * N)), C1, C2;
  for (T& v : A) v = T(rng.uniform(-1, 1));
  for (T& v : B) v = T(rng.uniform(-1, 1));
  for (T& v : C0) v = T(rng.uniform(-1, 1));
  C1 = C0;
  C2 = C0;
  nn::gemm(accumulate, M, N, K, A.data(), transA ? M : K, transA, B.data(), transB ? K : N, transB, C1.data(), N);
  const int saved = omp_get_max_threads();
  omp_set_num_threads(2);
  nn::product(accumulate, M, N, K, A.data(), transA, B.data(), transB, C2.data());
  omp_set_num_threads(saved);
  INFO(M << "x" << N << "x" << K << " transA " << transA << " transB " << transB << " accumulate " << accumulate);
  CHECK(std::memcmp(C1.data(), C2.data(), C1.size() * sizeof(T)) == 0);
}

TEST_CASE("GEMM: the threaded product gives the bytes of the serial one", "[nn][gemm]") {
  Rng rng(83);
  const Index shapes[][3] = {{64, 3328, 576}, {512, 52, 4608}, {3, 5, 7}, {100, 100, 300}, {17, 1000, 33},
                             {256, 50, 1000}, {6, 20000, 2}, {200, 47, 1}};
  for (const auto& s : shapes)
    for (int t = 0; t < 8; ++t) {
      check_tiled_product<float>(s[0], s[1], s[2], t & 1, t & 2, t & 4, rng);
      if (t == 0 || t == 7) check_tiled_product<double>(s[0], s[1], s[2], t & 1, t & 2, t & 4, rng);
    }
}
#endif

TEST_CASE("backward accumulates and a wrong gradient fails the check", "[nn][conv]") {
  Rng rng(3);
  nn::Conv2d<double> conv(2, 2, 3, 1, 1, true);
  fill_uniform(conv.weight.value, rng);
  Tensor4<double> x(1, 2, 4, 4), y, dy, dx1, dx2;
  fill_uniform(x, rng);
  nn::Conv2dCache<double> cache;
  conv.forward(x, y, cache);
  dy = y;
  fill_uniform(dy, rng);
  resize_zero(dx1, dims_of(x));
  conv.backward(x, dy, &dx1, cache);
  const Tensor1<double> gb1 = conv.bias.grad;
  conv.backward(x, dy, &dx1, cache);  // a second call adds the same again
  resize_zero(dx2, dims_of(x));
  conv.backward(x, dy, &dx2, cache);
  for (Index i = 0; i < x.size(); ++i) CHECK(dx1.data()[i] == Approx(2 * dx2.data()[i]));
  for (Index i = 0; i < 2; ++i) CHECK(conv.bias.grad(i) == Approx(3 * gb1(i)));

  // The checker must reject a gradient that is 2% off and one that is zero.
  Tensor4<double> dxw;
  auto fwd = [&]() -> const Tensor4<double>& {
    conv.forward(x, y, cache);
    return y;
  };
  for (double scale : {1.02, 0.0}) {
    const auto r = vjp<4>("conv dx scaled", x.data(), x.size(), fwd, [&](const Tensor4<double>& d, double* g) {
      resize_zero(dxw, dims_of(x));
      conv.backward(x, d, &dxw, cache);
      for (Index i = 0; i < x.size(); ++i) g[i] = scale * dxw.data()[i];
    });
    CHECK_FALSE(r.ok);
  }
}

TEST_CASE("BatchNorm2d gradients in training and evaluation mode", "[nn][batchnorm]") {
  Rng rng(7);
  for (bool training : {true, false}) {
    nn::BatchNorm2d<double> bn(3);
    randomize_params(bn, rng);
    bn.training = training;
    Tensor4<double> x(2, 3, 3, 4);
    fill_uniform(x, rng, -2, 2);
    check_layer<nn::BatchNorm2d<double>, nn::BatchNormCache<double>>(
        training ? "bn train" : "bn eval", bn, x);
  }
}

TEST_CASE("BatchNorm2d running statistics (momentum 0.1, unbiased variance)", "[nn][batchnorm]") {
  Rng rng(9);
  nn::BatchNorm2d<double> bn(2);
  bn.training = true;
  bn.running_mean.setValues({0.5, -0.5});
  bn.running_var.setValues({2.0, 1.0});
  Tensor4<double> x(2, 2, 2, 3), y;
  fill_uniform(x, rng, -3, 3);
  nn::BatchNormCache<double> cache;
  bn.forward(x, y, cache);
  CHECK(bn.num_batches_tracked == 1);
  for (Index c = 0; c < 2; ++c) {
    double s = 0, ss = 0;
    const int N = 12;
    for (Index b = 0; b < 2; ++b)
      for (Index i = 0; i < 6; ++i) s += x.data()[(b * 2 + c) * 6 + i];
    const double mean = s / N;
    for (Index b = 0; b < 2; ++b)
      for (Index i = 0; i < 6; ++i) ss += std::pow(x.data()[(b * 2 + c) * 6 + i] - mean, 2);
    const double rm0 = c == 0 ? 0.5 : -0.5, rv0 = c == 0 ? 2.0 : 1.0;
    CHECK(bn.running_mean(c) == Approx(0.9 * rm0 + 0.1 * mean));
    CHECK(bn.running_var(c) == Approx(0.9 * rv0 + 0.1 * ss / (N - 1)));
    // Output: zero mean, biased variance 1/(1 + eps/var) per channel (γ = 1, β = 0).
    double ys = 0, yss = 0;
    for (Index b = 0; b < 2; ++b)
      for (Index i = 0; i < 6; ++i) {
        ys += y.data()[(b * 2 + c) * 6 + i];
        yss += std::pow(y.data()[(b * 2 + c) * 6 + i], 2);
      }
    CHECK(std::abs(ys / N) < 1e-12);
    CHECK(yss / N == Approx(1.0 / (1.0 + 1e-5 / (ss / N))).epsilon(1e-12));
  }
  bn.training = false;  // evaluation leaves the statistics alone
  const double rm = bn.running_mean(0);
  bn.forward(x, y, cache);
  CHECK(bn.running_mean(0) == rm);
  CHECK(bn.num_batches_tracked == 1);
}

TEST_CASE("ReLU, ELU and Sigmoid gradients", "[nn][activations]") {
  Rng rng(13);
  Tensor4<double> x(2, 3, 4, 5), y, dx;
  fill_away_from_zero(x, rng);
  using Fn = std::function<void(const Tensor4<double>&, Tensor4<double>&)>;
  using Bn = std::function<void(const Tensor4<double>&, const Tensor4<double>&, Tensor4<double>&)>;
  const std::vector<std::tuple<std::string, Fn, Bn>> acts = {
      {"relu", [](auto& a, auto& b) { nn::relu_forward(a, b); },
       [](auto& o, auto& g, auto& d) { nn::relu_backward(o, g, d); }},
      {"elu", [](auto& a, auto& b) { nn::elu_forward(a, b); },
       [](auto& o, auto& g, auto& d) { nn::elu_backward(o, g, d); }},
      {"sigmoid", [](auto& a, auto& b) { nn::sigmoid_forward(a, b); },
       [](auto& o, auto& g, auto& d) { nn::sigmoid_backward(o, g, d); }}};
  for (const auto& a : acts) {
    auto fwd = [&]() -> const Tensor4<double>& {
      std::get<1>(a)(x, y);
      return y;
    };
    REQUIRE_GRAD(vjp<4>(std::get<0>(a), x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      std::get<2>(a)(y, dy, dx);
      std::copy(dx.data(), dx.data() + dx.size(), g);
    }));
  }
  nn::relu_forward(x, y);
  CHECK(*std::min_element(y.data(), y.data() + y.size()) == 0.0);
  nn::elu_forward(x, y);
  CHECK(y.data()[1] == Approx(x.data()[1] > 0 ? x.data()[1] : std::expm1(x.data()[1])));
}

TEST_CASE("MaxPool 3x3/2 pad 1 and spatial mean gradients", "[nn][pooling]") {
  // Distinct values (a shuffled ramp, spacing 0.01 ≫ the difference step) so no window has a tie.
  Tensor4<double> x(2, 2, 7, 6), y, dx;
  std::vector<Index> perm(static_cast<size_t>(x.size()));
  std::iota(perm.begin(), perm.end(), 0);
  Rng rng(17);
  for (size_t i = perm.size() - 1; i > 0; --i) std::swap(perm[i], perm[rng.below(i + 1)]);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = 0.01 * perm[i] - 0.8;
  nn::MaxPool2d pool;
  nn::MaxPoolCache<double> cache;
  auto fwd = [&]() -> const Tensor4<double>& {
    pool.forward(x, y, cache);
    return y;
  };
  REQUIRE(shape_of(fwd()) == std::vector<int64_t>{2, 2, 4, 3});
  // Padded cells never win: the corner output is the max of the 2x2 corner of the input.
  CHECK(y(0, 0, 0, 0) == std::max({x(0, 0, 0, 0), x(0, 0, 0, 1), x(0, 0, 1, 0), x(0, 0, 1, 1)}));
  REQUIRE_GRAD(vjp<4>("maxpool", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    pool.backward(dy, dx, cache);
    std::copy(dx.data(), dx.data() + dx.size(), g);
  }));

  Tensor2<double> m;
  auto fwd_mean = [&]() -> const Tensor2<double>& {
    nn::spatial_mean_forward(x, m);
    return m;
  };
  REQUIRE_GRAD(vjp<2>("spatial mean", x.data(), x.size(), fwd_mean, [&](const Tensor2<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    nn::spatial_mean_backward(dy, dx);
    std::copy(dx.data(), dx.data() + dx.size(), g);
  }));
}

TEST_CASE("MaxPool: every window's value and argmax follow the first-maximum rule, ties and NaN included",
          "[nn][pooling]") {
  // The interior windows run a branch-free path (nn/pooling.hpp); this oracle is the rule itself.
  struct Case {
    Index h, w, kernel, stride, padding;
  };
  Rng rng(23);
  for (const Case k : {Case{7, 6, 3, 2, 1}, Case{64, 208, 3, 2, 1}, Case{9, 40, 3, 2, 1}, Case{4, 33, 3, 2, 0},
                       Case{2, 2, 3, 2, 1}, Case{1, 5, 3, 2, 1}, Case{8, 9, 2, 2, 0}, Case{10, 7, 3, 1, 1}}) {
    Tensor4<float> x(2, 3, k.h, k.w), y;
    // a few levels, so that windows tie; some NaN
    for (Index i = 0; i < x.size(); ++i) x.data()[i] = static_cast<float>(rng.below(5)) - 2.0f;
    for (Index i = 0; i < x.size(); i += 37) x.data()[i] = std::numeric_limits<float>::quiet_NaN();
    nn::MaxPool2d pool;
    pool.kernel = k.kernel;
    pool.stride = k.stride;
    pool.padding = k.padding;
    nn::MaxPoolCache<float> cache;
    pool.forward(x, y, cache);
    const Index Ho = pool.out_size(k.h), Wo = pool.out_size(k.w);
    REQUIRE(shape_of(y) == std::vector<int64_t>{2, 3, Ho, Wo});
    Index mismatches = 0;
    for (Index bc = 0; bc < 6; ++bc)
      for (Index oy = 0; oy < Ho; ++oy)
        for (Index ox = 0; ox < Wo; ++ox) {
          const float* plane = x.data() + bc * k.h * k.w;
          Index best = -1;
          for (Index ky = 0; ky < k.kernel; ++ky)
            for (Index kx = 0; kx < k.kernel; ++kx) {
              const Index iy = oy * k.stride - k.padding + ky, ix = ox * k.stride - k.padding + kx;
              if (iy < 0 || iy >= k.h || ix < 0 || ix >= k.w) continue;
              if (best < 0 || plane[iy * k.w + ix] > plane[best]) best = iy * k.w + ix;
            }
          const Index at = (bc * Ho + oy) * Wo + ox;
          const float got = y.data()[at];
          const bool same_value = std::isnan(plane[best]) ? std::isnan(got) : got == plane[best];
          if (cache.argmax.data()[at] != best || !same_value) ++mismatches;
        }
    INFO(k.h << "x" << k.w << " kernel " << k.kernel << " stride " << k.stride << " padding " << k.padding);
    CHECK(mismatches == 0);
  }
}

TEST_CASE("nearest and bilinear upsampling, channel concatenation", "[nn][upsample]") {
  Rng rng(19);
  Tensor4<double> x(2, 2, 3, 4), y, dx;
  fill_uniform(x, rng);
  auto fwd_near = [&]() -> const Tensor4<double>& {
    nn::upsample_nearest_forward(x, y, 2);
    return y;
  };
  REQUIRE_GRAD(vjp<4>("nearest x2", x.data(), x.size(), fwd_near, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    nn::upsample_nearest_backward(dy, dx, 2);
    std::copy(dx.data(), dx.data() + dx.size(), g);
  }));
  CHECK(fwd_near()(1, 1, 5, 7) == x(1, 1, 2, 3));
  struct Size {
    Index h, w;
    bool align;
  };
  for (const Size s : {Size{6, 8, false}, Size{7, 9, false}, Size{7, 9, true}, Size{2, 3, false}}) {
    nn::BilinearCache bc;  // shared by forward and backward, as in a network
    auto fwd = [&]() -> const Tensor4<double>& {
      nn::upsample_bilinear_forward(x, y, s.h, s.w, s.align, bc);
      return y;
    };
    REQUIRE_GRAD(vjp<4>("bilinear " + std::to_string(s.h) + "x" + std::to_string(s.w) + (s.align ? " align" : ""),
                        x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
                          resize_zero(dx, dims_of(x));
                          nn::upsample_bilinear_backward(dy, dx, s.align, bc);
                          std::copy(dx.data(), dx.data() + dx.size(), g);
                        }));
  }
  // align_corners = false, ×2: output 1 of a row lies at source 0.25 (PyTorch's formula).
  nn::upsample_bilinear_forward(x, y, 6, 8, false);
  CHECK(y(0, 0, 0, 1) == Approx(0.75 * x(0, 0, 0, 0) + 0.25 * x(0, 0, 0, 1)));
  nn::upsample_bilinear_forward(x, y, 5, 7, true);
  CHECK(y(0, 0, 4, 6) == Approx(x(0, 0, 2, 3)));

  Tensor4<double> b(2, 3, 3, 4), db;
  fill_uniform(b, rng);
  auto fwd_cat = [&]() -> const Tensor4<double>& {
    nn::concat_channels_forward(x, b, y);
    return y;
  };
  REQUIRE_GRAD(vjp<4>("concat da", x.data(), x.size(), fwd_cat, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    nn::concat_channels_backward(dy, &dx, nullptr, 2);
    std::copy(dx.data(), dx.data() + dx.size(), g);
  }));
  REQUIRE_GRAD(vjp<4>("concat db", b.data(), b.size(), fwd_cat, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(db, dims_of(b));
    nn::concat_channels_backward(dy, nullptr, &db, 2);
    std::copy(db.data(), db.data() + db.size(), g);
  }));
}

TEST_CASE("nearest upsampling to a given size follows PyTorch's rule", "[nn][upsample]") {
  // Source indices of F.interpolate(size=…, mode='nearest'), printed by PyTorch 1.13.
  struct Case {
    Index in, out;
    std::vector<Index> src;
  };
  const std::vector<Case> cases = {
      {3, 5, {0, 0, 1, 1, 2}},
      {2, 3, {0, 0, 1}},
      {1, 2, {0, 0}},
      {4, 7, {0, 0, 1, 1, 2, 2, 3}},
      {5, 3, {0, 1, 3}},
      {7, 13, {0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6}},
      {13, 25, {0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12}}};
  for (const auto& c : cases) {
    Tensor4<double> x(1, 1, 1, c.in), y;
    for (Index i = 0; i < c.in; ++i) x(0, 0, 0, i) = double(i);
    nn::upsample_nearest_to_forward(x, y, 1, c.out);
    REQUIRE(y.dimension(3) == c.out);
    std::vector<Index> got;
    for (Index j = 0; j < c.out; ++j) got.push_back(static_cast<Index>(y(0, 0, 0, j)));
    INFO(c.in << " -> " << c.out);
    CHECK(got == c.src);
  }
  // The product is taken in float as PyTorch does: 2 → 82 maps output 41 to 0 (PyTorch prints
  // 0, 0, 0, 1, 1 for outputs 39 … 43), where the exact ⌊41·2/82⌋ would be 1.
  {
    Tensor4<double> x(1, 1, 1, 2), y;
    x.setValues({{{{0.0, 1.0}}}});
    nn::upsample_nearest_to_forward(x, y, 1, 82);
    CHECK(y(0, 0, 0, 40) == 0.0);
    CHECK(y(0, 0, 0, 41) == 0.0);
    CHECK(y(0, 0, 0, 42) == 1.0);
  }

  Rng rng(29);
  // Exact ×2 is the fixed ×2 upsampling, bit for bit, forward and backward.
  {
    Tensor4<double> x(2, 3, 5, 7), a, b, da(2, 3, 5, 7), db(2, 3, 5, 7);
    fill_uniform(x, rng);
    nn::upsample_nearest_forward(x, a, 2);
    nn::upsample_nearest_to_forward(x, b, 10, 14);
    REQUIRE(shape_of(a) == shape_of(b));
    bool same = true;
    for (Index i = 0; i < a.size(); ++i) same = same && a.data()[i] == b.data()[i];
    CHECK(same);
    Tensor4<double> g(dims_of(a));
    fill_uniform(g, rng);
    da.setZero();
    db.setZero();
    nn::upsample_nearest_backward(g, da, 2);
    nn::upsample_nearest_to_backward(g, db);
    for (Index i = 0; i < da.size(); ++i) same = same && da.data()[i] == db.data()[i];
    CHECK(same);
  }
  // Gradients at sizes that are not ×2 (the ceil-halved skips of an odd input), shrinking too.
  Tensor4<double> x(2, 2, 3, 4), y, dx;
  fill_uniform(x, rng);
  struct Size {
    Index h, w;
  };
  for (const Size s : {Size{5, 7}, Size{6, 8}, Size{7, 9}, Size{3, 4}, Size{2, 3}, Size{1, 13}}) {
    nn::NearestCache nc;  // shared by forward and backward, as in a network
    auto fwd = [&]() -> const Tensor4<double>& {
      nn::upsample_nearest_to_forward(x, y, s.h, s.w, nc);
      return y;
    };
    REQUIRE(shape_of(fwd()) == std::vector<int64_t>{2, 2, s.h, s.w});
    const std::string name = "nearest to " + std::to_string(s.h) + "x" + std::to_string(s.w);
    REQUIRE_GRAD(vjp<4>(name, x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      nn::upsample_nearest_to_backward(dy, dx, nc);
      std::copy(dx.data(), dx.data() + dx.size(), g);
    }));
    // A wrong scatter (every gradient sent to its row's first column) fails the same check.
    const auto wrong = vjp<4>(name + " wrong", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      for (Index bc = 0; bc < 4; ++bc)
        for (Index i = 0; i < s.h; ++i)
          for (Index j = 0; j < s.w; ++j) dx.data()[bc * 12 + nc.iy[i] * 4] += dy.data()[(bc * s.h + i) * s.w + j];
      std::copy(dx.data(), dx.data() + dx.size(), g);
    });
    CHECK_FALSE(wrong.ok);
  }
  // The tables are rebuilt only when a size changes (no allocation in steady state).
  nn::NearestCache nc;
  nn::upsample_nearest_to_forward(x, y, 5, 7, nc);
  const Index* table = nc.ix.data();
  nn::upsample_nearest_to_forward(x, y, 5, 7, nc);
  resize_zero(dx, dims_of(x));
  nn::upsample_nearest_to_backward(y, dx, nc);
  CHECK(nc.ix.data() == table);
}

TEST_CASE("nearest upsampling straight into a concatenation: the values of upsample then concat, both ways",
          "[nn][upsample]") {
  Rng rng(37);
  Tensor4<double> u(2, 3, 3, 4), skip(2, 5, 6, 7), up, cat, fused, dy(2, 8, 6, 7);
  fill_uniform(u, rng);
  fill_uniform(skip, rng);
  fill_uniform(dy, rng);
  nn::NearestCache a, b;
  nn::upsample_nearest_to_forward(u, up, 6, 7, a);
  nn::concat_channels_forward(up, skip, cat);
  nn::upsample_nearest_concat_forward(u, skip, fused, b);
  REQUIRE(shape_of(fused) == shape_of(cat));
  CHECK(std::equal(cat.data(), cat.data() + cat.size(), fused.data()));
  // backward: concat's adjoint then nearest's, against the fused adjoint (both accumulate)
  Tensor4<double> d_up, du(2, 3, 3, 4), dskip(2, 5, 6, 7), du2(2, 3, 3, 4), dskip2(2, 5, 6, 7);
  fill_uniform(du, rng);
  fill_uniform(dskip, rng);
  du2 = du;
  dskip2 = dskip;
  nn::concat_channels_backward(dy, &d_up, &dskip, 3, false);
  nn::upsample_nearest_to_backward(d_up, du, a);
  nn::upsample_nearest_concat_backward(dy, du2, &dskip2, b);
  CHECK(std::equal(du.data(), du.data() + du.size(), du2.data()));
  CHECK(std::equal(dskip.data(), dskip.data() + dskip.size(), dskip2.data()));
  CHECK(du.data()[0] != 0);
  // without a skip (the DepthNet's last level): channels 0 … C−1 of a C-channel gradient
  Tensor4<double> g(2, 3, 6, 7), dv(2, 3, 3, 4), dv2(2, 3, 3, 4);
  fill_uniform(g, rng);
  dv.setZero();
  dv2.setZero();
  nn::upsample_nearest_to_backward(g, dv, a);
  nn::upsample_nearest_concat_backward(g, dv2, nullptr, b);
  CHECK(std::equal(dv.data(), dv.data() + dv.size(), dv2.data()));
  // a skip gradient of the wrong shape is one clear error
  Tensor4<double> bad(2, 4, 6, 7);
  CHECK_THROWS_WITH(nn::upsample_nearest_concat_backward(dy, du2, &bad, b),
                    Catch::Contains("upsample_nearest_concat_backward: shapes"));
}

TEST_CASE("reflection padding along a dimension of size 1 replicates the only cell", "[nn][conv]") {
  Rng rng(31);
  struct Size {
    Index h, w;
  };
  for (const Size s : {Size{1, 5}, Size{4, 1}, Size{1, 1}}) {
    nn::Conv2d<double> conv(2, 3, 3, 1, 1, true, nn::Padding::reflect);
    fill_uniform(conv.weight.value, rng);
    fill_uniform(conv.bias.value, rng);
    Tensor4<double> x(2, 2, s.h, s.w), y;
    fill_uniform(x, rng);
    nn::ConvScratch<double> scratch;
    conv.forward(x, y, scratch);
    REQUIRE(shape_of(y) == std::vector<int64_t>{2, 3, s.h, s.w});
    auto src = [](Index i, Index n) -> Index {
      if (n == 1) return 0;
      if (i < 0) return -i;
      return i >= n ? 2 * n - 2 - i : i;
    };
    double worst = 0;
    for (Index b = 0; b < 2; ++b)
      for (Index o = 0; o < 3; ++o)
        for (Index oy = 0; oy < s.h; ++oy)
          for (Index ox = 0; ox < s.w; ++ox) {
            double v = conv.bias.value(o);
            for (Index c = 0; c < 2; ++c)
              for (Index ky = 0; ky < 3; ++ky)
                for (Index kx = 0; kx < 3; ++kx)
                  v += conv.weight.value(o, c, ky, kx) * x(b, c, src(oy - 1 + ky, s.h), src(ox - 1 + kx, s.w));
            worst = std::max(worst, std::abs(v - y(b, o, oy, ox)));
          }
    CHECK(worst < 1e-12);
    const std::string name = "conv reflect at " + std::to_string(s.h) + "x" + std::to_string(s.w);
    check_layer<nn::Conv2d<double>, nn::ConvScratch<double>>(name, conv, x);
  }
  // Reflection still needs padding < size where the size is above 1 (PyTorch's rule).
  nn::Conv2d<double> wide(1, 1, 5, 1, 2, false, nn::Padding::reflect);
  Tensor4<double> x(1, 1, 2, 6), y;
  x.setConstant(1.0);
  nn::ConvScratch<double> scratch;
  CHECK_THROWS_WITH(wide.forward(x, y, scratch), Catch::Contains("reflection padding 2"));
}

TEST_CASE("one im2col scratch shared by convs of different sizes", "[nn][conv]") {
  Rng rng(37);
  nn::Conv2d<double> a(3, 4, 3, 1, 1, true), b(4, 2, 3, 2, 1, false, nn::Padding::reflect), c(4, 4, 7, 2, 3);
  for (auto* conv : {&a, &b, &c}) fill_uniform(conv->weight.value, rng);
  a.algorithm = nn::ConvAlgorithm::im2col;  // 4 output channels would take the direct path, which needs no scratch
  Tensor4<double> x(2, 3, 9, 11);
  fill_uniform(x, rng);
  // Each conv with its own scratch, then all three through one scratch: the same values.
  auto run = [&](nn::ConvScratch<double>& sa, nn::ConvScratch<double>& sb, nn::ConvScratch<double>& sc,
                 std::vector<double>& out) {
    Tensor4<double> ya, yb, yc, dya, dyb, dyc, dxa(dims_of(x)), dxb, dxc;
    a.forward(x, ya, sa);
    b.forward(ya, yb, sb);
    c.forward(ya, yc, sc);
    dyb = yb;
    dyc = yc;
    resize_zero(dxb, dims_of(ya));
    b.backward(ya, dyb, &dxb, sb);
    c.backward(ya, dyc, &dxb, sc);
    dxa.setZero();
    a.backward(x, dxb, &dxa, sa);
    out.assign(yb.data(), yb.data() + yb.size());
    out.insert(out.end(), yc.data(), yc.data() + yc.size());
    out.insert(out.end(), dxa.data(), dxa.data() + dxa.size());
    for (auto* conv : {&a, &b, &c})
      out.insert(out.end(), conv->weight.grad.data(), conv->weight.grad.data() + conv->weight.grad.size());
  };
  nn::ConvScratch<double> s1, s2, s3, shared;
  std::vector<double> own, one;
  run(s1, s2, s3, own);
  for (auto* conv : {&a, &b, &c}) nn::zero_grad<double>(*conv);
  run(shared, shared, shared, one);
  CHECK(own == one);
  // Sized to the largest need: c's columns for both batch items (one chunk), 4·7·7 × 2·5·6,
  // and a's output for both items, 4 × 2·9·11.
  CHECK(shared.capacity() == std::max({s1.capacity(), s2.capacity(), s3.capacity()}));
  CHECK(shared.capacity() == 4 * 7 * 7 * 2 * 5 * 6);
  CHECK(shared.output_capacity() == std::max({s1.output_capacity(), s2.output_capacity(), s3.output_capacity()}));
  CHECK(shared.output_capacity() == 4 * 2 * 9 * 11);
  nn::ConvScratch<double> copy = shared;  // scratch is not state: a copy starts empty
  CHECK(copy.capacity() == 0);
}

TEST_CASE("BasicBlock gradients, with and without the 1x1/2 downsample", "[nn][resnet]") {
  Rng rng(23);
  for (Index stride : {1, 2}) {
    const Index cin = stride == 1 ? 3 : 2;
    nn::BasicBlock<double> block(cin, 3, stride);
    REQUIRE(block.has_downsample == (stride == 2));
    randomize_params(block, rng);
    block.conv1.weight.value = block.conv1.weight.value * 0.5;
    block.set_training(true);
    Tensor4<double> x(2, cin, 6, 5);
    fill_uniform(x, rng);
    nn::BasicBlockCache<double> cache;
    Tensor4<double> dx;
    auto fwd = [&]() -> const Tensor4<double>& {
      block.forward(x, cache);
      return cache.out;
    };
    GradCheckOptions o;
    o.tolerance = 1e-5;
    o.max_elements = 40;
    const std::string name = stride == 1 ? "block s1" : "block s2 downsample";
    REQUIRE_GRAD(vjp<4>(name + " dx", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      block.backward(x, dy, &dx, cache);
      std::copy(dx.data(), dx.data() + dx.size(), g);
    }, o));
    std::vector<std::string> names;
    block.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
      if (r.kind == nn::ParamKind::parameter) names.push_back(r.name);
    }));
    CHECK(names.size() == (stride == 2 ? 9u : 6u));
    for (const auto& pn : names) {
      auto p = param(block, pn);
      REQUIRE_GRAD(vjp<4>(name + " d" + pn, p.value, p.size, fwd, [&](const Tensor4<double>& dy, double* g) {
        nn::zero_grad<double>(block);
        block.backward(x, dy, nullptr, cache);
        grad_of(block, pn, g);
      }, o));
    }
  }
}
