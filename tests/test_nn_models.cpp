// Whole networks: end-to-end double gradient checks of a tiny PoseNet and a tiny DepthNet
// (width 1/16, BatchNorm in training mode; inputs and every parameter tensor), gradient
// accumulation over several calls with their own caches, state-dict names, and weights
// round-tripping through safetensors.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "coprou/core/rng.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/testing/gradcheck.hpp"

using namespace coprou;
using coprou::testing::check_vjp;
using coprou::testing::GradCheckOptions;

namespace {
template <typename Module, typename T = double>
void init_params(Module& m, uint64_t seed) {
  Rng rng(seed);
  m.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    if (r.kind == nn::ParamKind::counter) {
      *r.count = static_cast<int64_t>(rng.below(1000));
      return;
    }
    const bool bn = r.shape.size() == 1;
    const double fan = r.shape.size() == 4 ? double(r.shape[1] * r.shape[2] * r.shape[3]) : 1.0;
    for (int64_t i = 0; i < r.size; ++i) {
      if (!bn)
        r.value[i] = T(rng.uniform(-1, 1) * std::sqrt(3.0 / fan));
      else if (r.name.find("running_var") != std::string::npos || r.name.find("weight") != std::string::npos)
        r.value[i] = T(rng.uniform(0.5, 1.5));
      else
        r.value[i] = T(rng.uniform(-0.2, 0.2));
    }
  }));
}
template <typename Module>
std::vector<nn::ParamRef<double>> trainable(Module& m) {
  std::vector<nn::ParamRef<double>> out;
  m.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.kind == nn::ParamKind::parameter) out.push_back(r);
  }));
  return out;
}
// The gradient checks run single-threaded: on a shared 2-core machine every OpenMP barrier of a
// thousand tiny forwards can wait a whole time slice. The threaded paths are compared with the
// single-threaded ones in "forward and backward agree across thread counts" below.
void single_thread() {
#ifdef _OPENMP
  omp_set_num_threads(1);
#endif
}
std::string tmp_path(const std::string& name) { return std::string(COPROU_BINARY_DIR) + "/" + name; }
}  // namespace

TEST_CASE("tiny PoseNet end to end: input and parameter gradients (training BN)", "[nn][posenet]") {
  // 128x64 keeps the function smooth at the difference step: with a 1x2 or 2x2 layer4 the
  // training-mode BatchNorm over 4-8 values makes it visibly kinked at h = 1e-6.
  single_thread();
  nn::PoseNet<double> net(1.0 / 16);
  REQUIRE(net.encoder.num_ch[4] == 32);
  init_params(net, 1);
  net.set_training(true);
  Tensor4<double> x(2, 6, 128, 64), dx;
  Rng rng(2);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = rng.uniform(-2, 2);
  nn::PoseNetCache<double> cache;
  Tensor2<double> dpose(2, 6);
  auto forward = [&](double* y) {
    const auto& p = net.forward(x, cache);
    std::copy(p.data(), p.data() + 12, y);
  };
  GradCheckOptions o;
  o.tolerance = 1e-4;
  o.max_elements = 40;
  {
    const auto r = check_vjp("posenet dx", x.data(), x.size(), 12, forward,
                             [&](const double* w, double* g) {
                               std::copy(w, w + 12, dpose.data());
                               resize_zero(dx, dims_of(x));
                               net.backward(x, dpose, &dx, cache);
                               std::copy(dx.data(), dx.data() + dx.size(), g);
                             }, o);
    INFO(r.str());
    if (std::getenv("COPROU_VERBOSE")) std::printf("%s\n", r.str().c_str());
    CHECK(r.ok);
  }
  o.max_elements = 4;
  for (auto& p : trainable(net)) {
    const auto r = check_vjp("posenet d" + p.name, p.value, p.size, 12, forward,
                             [&](const double* w, double* g) {
                               std::copy(w, w + 12, dpose.data());
                               nn::zero_grad<double>(net);
                               net.backward(x, dpose, nullptr, cache);
                               std::copy(p.grad, p.grad + p.size, g);
                             }, o);
    INFO(r.str());
    if (std::getenv("COPROU_VERBOSE")) std::printf("%s\n", r.str().c_str());
    CHECK(r.ok);
  }
}

TEST_CASE("parameter gradients accumulate over calls with separate caches", "[nn][posenet]") {
  single_thread();
  nn::PoseNet<double> net(1.0 / 16);
  init_params(net, 3);
  net.set_training(true);
  Tensor4<double> a(2, 6, 64, 32), b(2, 6, 64, 32);
  Rng rng(4);
  for (Index i = 0; i < a.size(); ++i) {
    a.data()[i] = rng.uniform(-1, 1);
    b.data()[i] = rng.uniform(-1, 1);
  }
  Tensor2<double> d(2, 6);
  d.setConstant(1.0);
  nn::PoseNetCache<double> ca, cb;
  auto grads = [&]() {
    std::vector<double> g;
    for (auto& p : trainable(net)) g.insert(g.end(), p.grad, p.grad + p.size);
    return g;
  };
  nn::zero_grad<double>(net);
  net.forward(a, ca);
  net.backward(a, d, nullptr, ca);
  const auto ga = grads();
  nn::zero_grad<double>(net);
  net.forward(b, cb);
  net.backward(b, d, nullptr, cb);
  const auto gb = grads();
  // Both forwards first, then both backwards: each cache keeps its own activations.
  nn::zero_grad<double>(net);
  net.forward(a, ca);
  net.forward(b, cb);
  net.backward(b, d, nullptr, cb);
  net.backward(a, d, nullptr, ca);
  const auto gab = grads();
  double worst = 0;
  for (size_t i = 0; i < gab.size(); ++i) worst = std::max(worst, std::abs(gab[i] - ga[i] - gb[i]));
  CHECK(worst < 1e-12);
}

/// Gradient checks of a DepthNet's two finest outputs with respect to its input and to every
/// trainable parameter (`cache` holds a forward of x). With `planted`, also that the check
/// rejects an input gradient 2 % off.
namespace {
void check_depthnet_gradients(const std::string& name, nn::DepthNet<double>& net, Tensor4<double>& x,
                              nn::DepthNetCache<double>& cache, bool planted) {
  const int64_t m0 = cache.output(0).size(), m1 = cache.output(1).size();
  Tensor4<double> d0(dims_of(cache.output(0))), d1(dims_of(cache.output(1))), dx;
  auto forward = [&](double* y) {
    net.forward(x, cache);
    std::copy(cache.output(0).data(), cache.output(0).data() + m0, y);
    std::copy(cache.output(1).data(), cache.output(1).data() + m1, y + m0);
  };
  auto set_d = [&](const double* w) {
    std::copy(w, w + m0, d0.data());
    std::copy(w + m0, w + m0 + m1, d1.data());
  };
  // 1e-3: the encoder's ReLU/max-pool kinks leave errors of a few 1e-7 absolute (against
  // max|g| ~ 1) on the smallest checked entries; a wrong gradient is off by O(1).
  GradCheckOptions o;
  o.tolerance = 1e-3;
  o.max_elements = 30;
  auto check_input = [&](double scale) {
    return check_vjp(name + " dx", x.data(), x.size(), m0 + m1, forward,
                     [&](const double* w, double* g) {
                       set_d(w);
                       resize_zero(dx, dims_of(x));
                       net.backward(x, {&d0, &d1, nullptr, nullptr}, &dx, cache);
                       for (Index i = 0; i < dx.size(); ++i) g[i] = scale * dx.data()[i];
                     }, o);
  };
  {
    const auto r = check_input(1.0);
    INFO(r.str());
    if (std::getenv("COPROU_VERBOSE")) std::printf("%s\n", r.str().c_str());
    CHECK(r.ok);
    if (planted) CHECK_FALSE(check_input(1.02).ok);  // the check sees a gradient 2 % off
  }
  o.max_elements = 3;
  for (auto& p : trainable(net)) {
    const auto r = check_vjp(name + " d" + p.name, p.value, p.size, m0 + m1, forward,
                             [&](const double* w, double* g) {
                               set_d(w);
                               nn::zero_grad<double>(net);
                               net.backward(x, {&d0, &d1, nullptr, nullptr}, nullptr, cache);
                               std::copy(p.grad, p.grad + p.size, g);
                             }, o);
    INFO(r.str());
    if (std::getenv("COPROU_VERBOSE")) std::printf("%s\n", r.str().c_str());
    CHECK(r.ok);
  }
}
}  // namespace

TEST_CASE("tiny DepthNet end to end: input and parameter gradients, two scales", "[nn][depthnet]") {
  single_thread();
  nn::DepthNet<double> net(1.0 / 16, 2);
  init_params(net, 5);
  net.set_training(true);
  Tensor4<double> x(2, 3, 128, 64);  // layer4 4x2, smooth at h = 1e-6 (see the PoseNet case)
  Rng rng(6);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = rng.uniform(-2, 2);
  nn::DepthNetCache<double> cache;
  net.forward(x, cache);
  REQUIRE(shape_of(cache.output(0)) == std::vector<int64_t>{2, 2, 128, 64});
  REQUIRE(shape_of(cache.output(1)) == std::vector<int64_t>{2, 2, 64, 32});
  check_depthnet_gradients("depthnet", net, x, cache, false);
}

TEST_CASE("DepthNet at a size that is not a multiple of 32: gradients (40x24)", "[nn][depthnet]") {
  // 24x40 halves (rounding up) to 12x20, 6x10, 3x5, 2x3 and 1x2: every decoder upsampling is to
  // a skip that is not twice its input (1x2 → 2x3, 2x3 → 3x5, …), and upconv(4,0) pads a
  // one-row f4 (the replicate rule of reflection at size 1).
  single_thread();
  nn::DepthNet<double> net(0.125, 2);
  init_params(net, 21);
  net.set_training(true);
  Tensor4<double> x(2, 3, 24, 40);
  Rng rng(22);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = rng.uniform(-2, 2);
  nn::DepthNetCache<double> cache;
  net.forward(x, cache);
  REQUIRE(shape_of(cache.enc.feature(4)) == std::vector<int64_t>{2, 64, 1, 2});
  REQUIRE(shape_of(cache.enc.feature(3)) == std::vector<int64_t>{2, 32, 2, 3});
  REQUIRE(shape_of(cache.output(0)) == std::vector<int64_t>{2, 2, 24, 40});
  REQUIRE(shape_of(cache.output(1)) == std::vector<int64_t>{2, 2, 12, 20});
  check_depthnet_gradients("depthnet 40x24", net, x, cache, true);
}

TEST_CASE("DepthNet at multiples of 32: the fixed x2 decoder's outputs, bit for bit", "[nn][depthnet]") {
  // The released decoder: nearest ×2 (upsample_nearest_forward), written out here from the
  // network's own layers and compared with DepthNet::forward for float and double.
  auto run = [](auto zero, Index H, Index W) {
    using T = decltype(zero);
    nn::DepthNet<T> net(0.25, 4);
    init_params<nn::DepthNet<T>, T>(net, 23);
    net.set_training(true);
    Tensor4<T> x(2, 3, H, W);
    Rng rng(24);
    for (Index i = 0; i < x.size(); ++i) x.data()[i] = T(rng.uniform(-2, 2));
    nn::DepthNetCache<T> c;
    net.forward(x, c);

    nn::ResNetEncoderCache<T> enc;
    net.encoder.forward(x, enc);
    nn::ConvScratch<T> cols;
    Tensor4<T> in = enc.feature(4), u, up, cat, xi, out;
    bool same = true;
    for (int i = 4; i >= 0; --i) {
      net.upconv[i][0].forward(in, u, cols);
      nn::elu_inplace(u);
      nn::upsample_nearest_forward(u, up, 2);
      if (i > 0) nn::concat_channels_forward(up, enc.feature(i - 1), cat);
      net.upconv[i][1].forward(i > 0 ? cat : up, xi, cols);
      nn::elu_inplace(xi);
      if (i < 4) {
        net.dispconv[i].forward(xi, out, cols);
        nn::sigmoid_inplace(out);
        REQUIRE(shape_of(out) == shape_of(c.output(i)));
        for (Index k = 0; k < out.size(); ++k) same = same && out.data()[k] == c.output(i).data()[k];
      }
      in = xi;
    }
    return same;
  };
  CHECK(run(0.0f, 64, 128));
  CHECK(run(0.0, 64, 96));
}

TEST_CASE("PoseNet and DepthNet run at 104x32 and 208x64 (full width)", "[nn][posenet][depthnet]") {
  nn::PoseNet<float> pose;
  nn::DepthNet<float> depth;
  init_params<nn::PoseNet<float>, float>(pose, 25);
  init_params<nn::DepthNet<float>, float>(depth, 26);
  pose.set_training(true);
  depth.set_training(true);
  auto finite = [](const float* p, Index n) {
    for (Index i = 0; i < n; ++i)
      if (!std::isfinite(p[i])) return false;
    return true;
  };
  for (const auto& hw : {std::array<Index, 2>{32, 104}, std::array<Index, 2>{64, 208}}) {
    const Index H = hw[0], W = hw[1];
    INFO(W << "x" << H);
    Rng rng(27);
    Tensor4<float> pair(2, 6, H, W), img(2, 3, H, W), dpair, dimg;
    for (Index i = 0; i < pair.size(); ++i) pair.data()[i] = float(rng.uniform(-2, 2));
    for (Index i = 0; i < img.size(); ++i) img.data()[i] = float(rng.uniform(-2, 2));

    nn::PoseNetCache<float> pc;
    const Tensor2<float>& p = pose.forward(pair, pc);
    REQUIRE(shape_of(p) == std::vector<int64_t>{2, 6});
    CHECK(pc.enc.feature(4).dimension(2) == (H + 31) / 32);
    CHECK(pc.enc.feature(4).dimension(3) == (W + 31) / 32);
    CHECK(finite(p.data(), p.size()));
    Tensor2<float> dp(2, 6);
    dp.setConstant(1.0f);
    resize_zero(dpair, dims_of(pair));
    nn::zero_grad<float>(pose);
    pose.backward(pair, dp, &dpair, pc);
    CHECK(finite(dpair.data(), dpair.size()));
    double g = 0;
    for (Index i = 0; i < dpair.size(); ++i) g += std::abs(dpair.data()[i]);
    CHECK(g > 0);

    nn::DepthNetCache<float> dc;
    depth.forward(img, dc);
    for (int s = 0; s < 4; ++s) {
      const Index hs = s == 0 ? H : (H + (Index(1) << s) - 1) >> s, ws = s == 0 ? W : (W + (Index(1) << s) - 1) >> s;
      CHECK(shape_of(dc.output(s)) == std::vector<int64_t>{2, 2, hs, ws});
      CHECK(finite(dc.output(s).data(), dc.output(s).size()));
    }
    Tensor4<float> d0 = dc.output(0);
    d0.setConstant(0.25f);
    resize_zero(dimg, dims_of(img));
    nn::zero_grad<float>(depth);
    depth.backward(img, {&d0, nullptr, nullptr, nullptr}, &dimg, dc);
    CHECK(finite(dimg.data(), dimg.size()));
    g = 0;
    for (Index i = 0; i < dimg.size(); ++i) g += std::abs(dimg.data()[i]);
    CHECK(g > 0);
  }
}

TEST_CASE("DepthNet calls with separate caches share the network's scratch safely", "[nn][depthnet]") {
  // Three frames, as in a training step: all forwards, then the backwards in another order; the
  // parameter and input gradients are those of the calls run one by one.
  single_thread();
  nn::DepthNet<double> net(1.0 / 16, 2);
  init_params(net, 28);
  net.set_training(true);
  std::array<Tensor4<double>, 3> x, dx_alone, dx_together;
  std::array<nn::DepthNetCache<double>, 3> c;
  Rng rng(29);
  for (auto& t : x) {
    t.resize(2, 3, 40, 72);
    for (Index i = 0; i < t.size(); ++i) t.data()[i] = rng.uniform(-1, 1);
  }
  Tensor4<double> d0(2, 2, 40, 72), d1(2, 2, 20, 36);
  for (Index i = 0; i < d0.size(); ++i) d0.data()[i] = rng.uniform(-1, 1);
  for (Index i = 0; i < d1.size(); ++i) d1.data()[i] = rng.uniform(-1, 1);
  auto grads = [&]() {
    std::vector<double> g;
    for (auto& p : trainable(net)) g.insert(g.end(), p.grad, p.grad + p.size);
    return g;
  };
  std::vector<double> sum;
  for (int k = 0; k < 3; ++k) {
    nn::zero_grad<double>(net);
    net.forward(x[k], c[k]);
    resize_zero(dx_alone[k], dims_of(x[k]));
    net.backward(x[k], {&d0, &d1, nullptr, nullptr}, &dx_alone[k], c[k]);
    const auto g = grads();
    if (sum.empty()) sum.assign(g.size(), 0.0);
    for (size_t i = 0; i < g.size(); ++i) sum[i] += g[i];
  }
  nn::zero_grad<double>(net);
  for (int k = 0; k < 3; ++k) net.forward(x[k], c[k]);
  for (int k : {1, 2, 0}) {
    resize_zero(dx_together[k], dims_of(x[k]));
    net.backward(x[k], {&d0, &d1, nullptr, nullptr}, &dx_together[k], c[k]);
  }
  const auto g = grads();
  double worst = 0, worst_dx = 0, scale = 0;
  for (size_t i = 0; i < g.size(); ++i) {
    worst = std::max(worst, std::abs(g[i] - sum[i]));
    scale = std::max(scale, std::abs(sum[i]));
  }
  for (int k = 0; k < 3; ++k)
    for (Index i = 0; i < x[k].size(); ++i)
      worst_dx = std::max(worst_dx, std::abs(dx_together[k].data()[i] - dx_alone[k].data()[i]));
  CHECK(scale > 0);
  CHECK(worst <= 1e-12 * scale);
  CHECK(worst_dx == 0.0);  // each call's input gradient depends on its own cache only
}

TEST_CASE("depth from the sigmoid output: D = 1/(10 s + 0.01)", "[nn][depthnet]") {
  Tensor4<double> out(1, 2, 2, 3), depth, sigma, d_out;
  Rng rng(8);
  for (Index i = 0; i < out.size(); ++i) out.data()[i] = rng.uniform(0.05, 0.95);
  nn::split_depth_sigma_forward(out, depth, sigma);
  CHECK(depth(0, 0, 1, 2) == Approx(1.0 / (10 * out(0, 0, 1, 2) + 0.01)));
  CHECK(sigma(0, 0, 1, 2) == out(0, 1, 1, 2));
  Tensor4<double> dd(1, 1, 2, 3), ds(1, 1, 2, 3);
  const auto r = check_vjp(
      "depth/sigma split", out.data(), out.size(), 12,
      [&](double* y) {
        nn::split_depth_sigma_forward(out, depth, sigma);
        std::copy(depth.data(), depth.data() + 6, y);
        std::copy(sigma.data(), sigma.data() + 6, y + 6);
      },
      [&](const double* w, double* g) {
        std::copy(w, w + 6, dd.data());
        std::copy(w + 6, w + 12, ds.data());
        resize_zero(d_out, dims_of(out));
        nn::split_depth_sigma_backward(depth, &dd, &ds, d_out);
        std::copy(d_out.data(), d_out.data() + 12, g);
      });
  INFO(r.str());
  CHECK(r.ok);
}

TEST_CASE("DepthNet names follow DispResNet, weights round-trip through safetensors", "[nn][weights]") {
  nn::DepthNet<float> net(0.25);
  std::vector<std::string> names;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) { names.push_back(r.name); }));
  const std::set<std::string> all(names.begin(), names.end());
  CHECK(all.size() == names.size());
  CHECK(all.count("encoder.encoder.conv1.weight"));
  CHECK(all.count("encoder.encoder.layer4.1.bn2.num_batches_tracked"));
  CHECK(all.count("decoder.decoder.0.conv.conv.weight"));  // upconv(4,0)
  CHECK(all.count("decoder.decoder.9.conv.conv.bias"));    // upconv(0,1)
  CHECK(all.count("decoder.decoder.10.conv.weight"));      // dispconv(0)
  CHECK(all.count("decoder.decoder.13.conv.bias"));        // dispconv(3)
  nn::ParamRef<float> disp0;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.name == "decoder.decoder.10.conv.weight") disp0 = r;
  }));
  CHECK(disp0.shape == std::vector<int64_t>{2, 4, 3, 3});  // 2 outputs, 16·0.25 channels

  init_params<nn::DepthNet<float>, float>(net, 9);
  std::vector<double> before;
  std::vector<int64_t> counters;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.count) counters.push_back(*r.count);
    else before.insert(before.end(), r.value, r.value + r.size);
  }));
  for (auto dtype : {StDtype::F32, StDtype::F64}) {
    const std::string path = tmp_path(dtype == StDtype::F32 ? "depthnet_f32.safetensors" : "depthnet_f64.safetensors");
    nn::save_weights<float>(net, path, dtype);
    const auto file = read_safetensors(path);
    CHECK(file.get("encoder.encoder.bn1.num_batches_tracked").dtype == StDtype::I64);
    CHECK(file.get("encoder.encoder.bn1.num_batches_tracked").shape.empty());
    CHECK(file.get("decoder.decoder.10.conv.weight").dtype == dtype);
    CHECK(nn::infer_resnet_width(file) == 0.25);
    CHECK(nn::infer_depthnet_scales(file) == 4);
    nn::DepthNet<float> back(nn::infer_resnet_width(file), nn::infer_depthnet_scales(file));
    nn::load_weights<float>(back, file);
    std::vector<double> after;
    std::vector<int64_t> counters_after;
    back.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
      if (r.count) counters_after.push_back(*r.count);
      else after.insert(after.end(), r.value, r.value + r.size);
    }));
    CHECK(after == before);  // bit-identical (float → F32/F64 → float is exact)
    CHECK(counters_after == counters);
    // A network of another width reports the first mis-shaped tensor by name.
    nn::DepthNet<float> other(0.5);
    try {
      nn::load_weights<float>(other, file);
      FAIL("expected a shape error");
    } catch (const Error& e) {
      CHECK(std::string(e.what()).find("'encoder.encoder.conv1.weight' has shape [16,3,7,7], expected [32,3,7,7]") !=
            std::string::npos);
    }
    // A PoseNet does not have these tensors.
    nn::PoseNet<float> pose(0.25);
    CHECK_THROWS_WITH(nn::load_weights<float>(pose, file), Catch::Contains("encoder.encoder.conv1.weight"));
  }
}

TEST_CASE("PoseNet weights: names of the reference, fc ignored, missing tensors named", "[nn][weights]") {
  nn::PoseNet<float> net(0.125);
  init_params<nn::PoseNet<float>, float>(net, 10);
  const std::string path = tmp_path("posenet_small.safetensors");
  nn::save_weights<float>(net, path);
  auto file = read_safetensors(path);
  CHECK(file.find("decoder.net.3.bias"));
  CHECK(file.get("decoder.net.3.weight").shape == std::vector<int64_t>{6, 32, 1, 1});
  CHECK(file.find("encoder.encoder.layer2.0.downsample.1.running_var"));
  CHECK_FALSE(file.find("encoder.encoder.layer1.0.downsample.0.weight"));
  // Add the unused classifier and drop one tensor: fc is ignored, the missing one named.
  std::vector<StTensorOut> tensors;
  for (const auto& t : file.tensors) {
    if (t.name == "decoder.net.2.bias") continue;
    StTensorOut o;
    o.name = t.name;
    o.shape = t.shape;
    o.dtype = t.dtype;
    if (t.dtype == StDtype::I64) o.ints = file.int_values(t);
    else {
      o.values.resize(static_cast<size_t>(t.numel()));
      file.copy_values(t, o.values.data());
    }
    tensors.push_back(o);
  }
  StTensorOut fc;
  fc.name = "encoder.encoder.fc.bias";
  fc.shape = {3};
  fc.values = {1, 2, 3};
  tensors.push_back(fc);
  write_safetensors(tmp_path("posenet_fc.safetensors"), tensors);
  nn::PoseNet<float> back(0.125);
  CHECK_THROWS_WITH(nn::load_weights<float>(back, tmp_path("posenet_fc.safetensors")),
                    Catch::Contains("posenet_fc.safetensors: tensor 'decoder.net.2.bias' is missing"));
  StTensorOut bias;
  bias.name = "decoder.net.2.bias";
  bias.shape = {32};
  bias.values.assign(32, 0.5);
  tensors.push_back(bias);
  write_safetensors(tmp_path("posenet_fc.safetensors"), tensors);
  nn::load_weights<float>(back, tmp_path("posenet_fc.safetensors"));
  CHECK(back.pose1.bias.value(3) == 0.5f);
  CHECK(back.encoder.blocks[3].bn2.num_batches_tracked == net.encoder.blocks[3].bn2.num_batches_tracked);
}

TEST_CASE("forward and backward agree across thread counts", "[nn][threads]") {
#ifdef _OPENMP
  nn::DepthNet<double> net(0.125, 1);
  init_params(net, 12);
  net.set_training(true);
  Tensor4<double> x(2, 3, 64, 128), dx1, dx2;
  Rng rng(13);
  for (Index i = 0; i < x.size(); ++i) x.data()[i] = rng.uniform(-2, 2);
  nn::DepthNetCache<double> c;
  auto run = [&](int threads, Tensor4<double>& dx, std::vector<double>& out) {
    omp_set_num_threads(threads);
    net.forward(x, c);
    out.assign(c.output(0).data(), c.output(0).data() + c.output(0).size());
    Tensor4<double> d = c.output(0);
    d.setConstant(0.5);
    resize_zero(dx, dims_of(x));
    net.backward(x, {&d, nullptr, nullptr, nullptr}, &dx, c);
  };
  std::vector<double> o1, o2;
  run(1, dx1, o1);
  run(2, dx2, o2);
  double worst = 0, worst_dx = 0;
  for (size_t i = 0; i < o1.size(); ++i) worst = std::max(worst, std::abs(o1[i] - o2[i]));
  for (Index i = 0; i < x.size(); ++i) worst_dx = std::max(worst_dx, std::abs(dx1.data()[i] - dx2.data()[i]));
  CHECK(worst < 1e-12);
  CHECK(worst_dx < 1e-10);
#endif
}
