// The ViT-S/14 + DPT DepthNet (nn/vit.hpp, nn/dpt.hpp, nn/depthnet_vit.hpp): double-precision
// gradient checks of every head layer and of the head end to end on a tiny token grid, and the
// parity test against ../shared/parity/depthnet-vits-s5 (README §2: hash-rule weights, the input
// bit for bit, every intermediate ≤ 1e-4, Σ max abs ≤ 1e-4 and D max rel ≤ 1e-4; the float64
// build against the _float64 files, tighter).
#include <catch2/catch.hpp>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include <nlohmann/json.hpp>

#include "coprou/io/npy.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/image_prep_vit.hpp"
#include "coprou/io/safetensors.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/depthnet_vit.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/testing/gradcheck.hpp"
#include "coprou/testing/hash_weights.hpp"
#include "coprou/testing/sha256.hpp"
#include "skip.hpp"

#include "vjp_check.hpp"

using namespace coprou;
using coprou::testing::check_vjp;
using coprou::testing::GradCheckOptions;
using coprou::testing::GradCheckReport;

namespace {

const std::string kDir = std::string(COPROU_SHARED_DIR) + "/parity/depthnet-vits-s5";

void require_folder() {
  if (!fixtures_skip::exists(kDir + "/state_dict.txt")) fixtures_skip::skip(kDir + " not found");
}

template <int R>
void fill_uniform(Tensor<double, R>& t, Rng& rng, double lo = -1, double hi = 1) {
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = rng.uniform(lo, hi);
}
template <typename Module>
void randomize(Module& m, Rng& rng, double scale) {
  m.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    for (int64_t i = 0; i < r.size; ++i) r.value[i] = scale * rng.uniform(-1, 1);
  }));
}

GradCheckOptions opts(double tol = 1e-6, int64_t max_elements = 0) {
  GradCheckOptions o;
  o.tolerance = tol;
  o.max_elements = max_elements;
  return o;
}

/// The worst error of the gradient checks of one test case, printed when it ends.
struct WorstError {
  std::string what, where;
  double worst = 0;
  explicit WorstError(std::string w);
  ~WorstError();
};
WorstError* g_current = nullptr;
WorstError::WorstError(std::string w) : what(std::move(w)) { g_current = this; }
WorstError::~WorstError() {
  std::printf("gradient checks, %s: worst error %.3g (%s)\n", what.c_str(), worst, where.c_str());
  g_current = nullptr;
}

#define REQUIRE_GRAD(report)                                          \
  do {                                                                \
    const auto& rep_ = report;                                        \
    INFO(rep_.str());                                                 \
    if (g_current && rep_.max_error >= g_current->worst) {            \
      g_current->worst = rep_.max_error;                              \
      g_current->where = rep_.name;                                   \
    }                                                                 \
    CHECK(rep_.ok);                                                   \
  } while (0)

/// VJP check of y = f(x): fwd() recomputes y from the current x; bwd(dy, grad) writes Jᵀdy.
GradCheckReport vjp(const std::string& name, double* x, int64_t n, const std::function<const Tensor4<double>&()>& fwd,
                    const std::function<void(const Tensor4<double>&, double*)>& bwd, GradCheckOptions o = opts()) {
  return vjp_check::tensor_vjp<4>(name, x, n, fwd, bwd, o);
}

/// Checks every parameter gradient of `module`: bwd(dy) must accumulate into the module's grads.
template <typename Module>
void check_params(const std::string& name, Module& module, const std::function<const Tensor4<double>&()>& fwd,
                  const std::function<void(const Tensor4<double>&)>& bwd, GradCheckOptions o = opts(),
                  const std::string& unused = "") {
  std::vector<nn::ParamRef<double>> params;
  module.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) {
    if (r.kind == nn::ParamKind::parameter) params.push_back(r);
  }));
  REQUIRE(!params.empty());
  for (auto& p : params) {
    // a tensor that the forward never reads (refinenet4.resConfUnit1) must have a zero gradient
    GradCheckOptions po = o;
    po.allow_zero = !unused.empty() && p.name.find(unused) != std::string::npos;
    const auto rep = vjp(name + " d" + p.name, p.value, p.size, fwd, [&](const Tensor4<double>& dy, double* g) {
      nn::zero_grad<double>(module);
      bwd(dy);
      std::copy(p.grad, p.grad + p.size, g);
    }, po);
    REQUIRE_GRAD(rep);
    if (po.allow_zero) CHECK(rep.max_abs_numeric == 0.0);
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Gradient checks (double)

TEST_CASE("ConvTranspose2d (kernel = stride) gradients and the scatter rule", "[nn][vit][grad]") {
  WorstError worst("ConvTranspose2d");
  Rng rng(3);
  for (Index k : {2, 4}) {
    nn::ConvTranspose2d<double> ct(3, 2, k);
    randomize(ct, rng, 0.7);
    Tensor4<double> x(2, 3, 2, 3), y, dx;
    fill_uniform(x, rng);
    nn::ConvScratch<double> cols;
    ct.forward(x, y, cols);
    REQUIRE(shape_of(y) == std::vector<int64_t>{2, 2, 2 * k, 3 * k});
    // out[o, k·y+i, k·x+j] = b[o] + Σ_c in[c, y, x]·W[c, o, i, j]
    double worst = 0;
    for (Index b = 0; b < 2; ++b)
      for (Index o = 0; o < 2; ++o)
        for (Index yy = 0; yy < 2 * k; ++yy)
          for (Index xx = 0; xx < 3 * k; ++xx) {
            double s = ct.bias.value(o);
            for (Index c = 0; c < 3; ++c) s += x(b, c, yy / k, xx / k) * ct.weight.value(c, o, yy % k, xx % k);
            worst = std::max(worst, std::abs(s - y(b, o, yy, xx)));
          }
    CHECK(worst < 1e-13);
    auto fwd = [&]() -> const Tensor4<double>& {
      ct.forward(x, y, cols);
      return y;
    };
    const std::string name = "convT k" + std::to_string(k);
    REQUIRE_GRAD(vjp(name + " dx", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      ct.backward(x, dy, &dx, cols);
      std::copy(dx.data(), dx.data() + dx.size(), g);
    }));
    check_params(name, ct, fwd, [&](const Tensor4<double>& dy) { ct.backward(x, dy, nullptr, cols); });
  }
}

TEST_CASE("bilinear align_corners=True: the DPT sizes with values and gradients", "[nn][vit][grad]") {
  WorstError worst("bilinear align_corners=True");
  Rng rng(5);
  // ×2 of path_1 (step (h−1)/(2h−1)), a fusion resize to the next level, the 14× branch resize,
  // the final resize to another size
  const std::vector<std::array<Index, 4>> sizes = {{2, 3, 4, 6}, {1, 2, 2, 3}, {2, 3, 28, 42}, {5, 4, 7, 9}};
  for (const auto& s : sizes) {
    Tensor4<double> x(1, 2, s[0], s[1]), y, dx;
    fill_uniform(x, rng);
    nn::BilinearCache taps;
    auto fwd = [&]() -> const Tensor4<double>& {
      nn::upsample_bilinear_forward(x, y, s[2], s[3], true, taps);
      return y;
    };
    fwd();
    // corners are copied exactly (align_corners)
    CHECK(y(0, 1, 0, 0) == x(0, 1, 0, 0));
    CHECK(y(0, 1, s[2] - 1, s[3] - 1) == x(0, 1, s[0] - 1, s[1] - 1));
    const std::string name = "bilinear ac " + std::to_string(s[0]) + "x" + std::to_string(s[1]) + "→" +
                             std::to_string(s[2]) + "x" + std::to_string(s[3]);
    REQUIRE_GRAD(vjp(name, x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dx, dims_of(x));
      nn::upsample_bilinear_backward(dy, dx, true, taps);
      std::copy(dx.data(), dx.data() + dx.size(), g);
    }));
  }
}

TEST_CASE("ResidualConvUnit and FusionBlock gradients", "[nn][vit][grad]") {
  WorstError worst("ResidualConvUnit + FusionBlock");
  Rng rng(7);
  nn::ConvScratch<double> cols;
  {
    nn::ResidualConvUnit<double> rcu(3);
    randomize(rcu, rng, 0.5);
    Tensor4<double> z(2, 3, 4, 5), y, dz;
    fill_uniform(z, rng);
    nn::RcuCache<double> c;
    auto fwd = [&]() -> const Tensor4<double>& {
      rcu.forward(z, y, c, cols);
      return y;
    };
    REQUIRE_GRAD(vjp("RCU dz", z.data(), z.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      resize_zero(dz, dims_of(z));
      rcu.backward(dy, dz, c, cols);
      std::copy(dz.data(), dz.data() + dz.size(), g);
    }));
    check_params("RCU", rcu, fwd, [&](const Tensor4<double>& dy) {
      resize_zero(dz, dims_of(z));
      rcu.backward(dy, dz, c, cols);
    });
  }
  for (bool skip : {true, false}) {
    nn::FusionBlock<double> fb(3);
    randomize(fb, rng, 0.5);
    Tensor4<double> x0(1, 3, 3, 4), x1(1, 3, 3, 4), y, d0, d1;
    fill_uniform(x0, rng);
    fill_uniform(x1, rng);
    nn::FusionCache<double> c;
    const Index Ho = skip ? 6 : 5, Wo = skip ? 8 : 7;
    auto fwd = [&]() -> const Tensor4<double>& {
      fb.forward(x0, skip ? &x1 : nullptr, Ho, Wo, y, c, cols);
      return y;
    };
    auto bwd = [&](const Tensor4<double>& dy) {
      resize_zero(d0, dims_of(x0));
      resize_zero(d1, dims_of(x1));
      fb.backward(dy, d0, skip ? &d1 : nullptr, c, cols);
    };
    const std::string name = skip ? "fusion (skip)" : "fusion (no skip)";
    REQUIRE_GRAD(vjp(name + " dx0", x0.data(), x0.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
      bwd(dy);
      std::copy(d0.data(), d0.data() + d0.size(), g);
    }));
    if (skip)
      REQUIRE_GRAD(vjp(name + " dx1", x1.data(), x1.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
        bwd(dy);
        std::copy(d1.data(), d1.data() + d1.size(), g);
      }));
    // refinenet4's RCU1 is in the state_dict but unused: its gradient is legitimately zero
    check_params(name, fb, fwd, bwd, opts(), skip ? "" : "resConfUnit1.");
  }
}

TEST_CASE("DptHead end to end on a 2x3 token grid: feature and parameter gradients", "[nn][vit][grad]") {
  WorstError worst("DptHead end to end");
  Rng rng(13);
  nn::DptHead<double> head(6, 4, {{2, 3, 4, 5}}, 3);
  randomize(head, rng, 0.6);
  std::array<Tensor4<double>, 4> feat;
  for (auto& f : feat) {
    f.resize(1, 6, 2, 3);
    fill_uniform(f, rng);
  }
  nn::DptCache<double> c;
  const Index Ho = 32, Wo = 45;  // output size differs from 14·(2, 3) = 28×42
  // a smooth function of both outputs: the depth D = 1/(10 s + 0.01) and Σ
  Tensor4<double> depth, sigma, out2;
  auto fwd = [&]() -> const Tensor4<double>& {
    head.forward(feat, Ho, Wo, c);
    nn::split_depth_sigma_forward(c.out, depth, sigma);
    out2 = c.out;
    std::copy(depth.data(), depth.data() + depth.size(), out2.data());  // channel 0 ← D (B = 1)
    return out2;
  };
  fwd();
  REQUIRE(shape_of(c.out) == std::vector<int64_t>{1, 2, Ho, Wo});
  REQUIRE(shape_of(c.path[0]) == std::vector<int64_t>{1, 4, 16, 24});
  REQUIRE(shape_of(c.layer[3]) == std::vector<int64_t>{1, 5, 1, 2});
  std::array<Tensor4<double>, 4> dfeat;
  Tensor4<double> d_out, d_depth, d_sigma;
  auto bwd = [&](const Tensor4<double>& dy, const std::array<Tensor4<double>*, 4>& df) {
    d_depth.resize(1, 1, Ho, Wo);
    d_sigma.resize(1, 1, Ho, Wo);
    std::copy(dy.data(), dy.data() + Ho * Wo, d_depth.data());
    std::copy(dy.data() + Ho * Wo, dy.data() + 2 * Ho * Wo, d_sigma.data());
    resize_zero(d_out, dims_of(c.out));
    nn::split_depth_sigma_backward(depth, &d_depth, &d_sigma, d_out);
    head.backward(feat, d_out, df, c);
  };
  for (int k = 0; k < 4; ++k) {
    REQUIRE_GRAD(vjp("head d feat" + std::to_string(k), feat[size_t(k)].data(), feat[size_t(k)].size(), fwd,
                     [&](const Tensor4<double>& dy, double* g) {
                       for (auto& f : dfeat) resize_zero(f, {1, 6, 2, 3});
                       bwd(dy, {{&dfeat[0], &dfeat[1], &dfeat[2], &dfeat[3]}});
                       std::copy(dfeat[size_t(k)].data(), dfeat[size_t(k)].data() + dfeat[size_t(k)].size(), g);
                     }, opts(1e-5)));
  }
  // The Σ-branch parameter gradients are small next to D's: the central difference is limited by
  // the forward's rounding (≈ 2e-13 absolute on this scalar), about 1e-5 relative at step 1e-5.
  // A wrong gradient is off by far more (the planted 2 % case below).
  GradCheckOptions o = opts(1e-4, 24);
  o.step = 1e-5;
  check_params("head", head, fwd, [&](const Tensor4<double>& dy) { bwd(dy, {{nullptr, nullptr, nullptr, nullptr}}); },
               o, "refinenet4.resConfUnit1.");
}

TEST_CASE("a wrong head gradient fails the check", "[nn][vit][grad]") {
  Rng rng(17);
  nn::ConvTranspose2d<double> ct(2, 2, 2);
  randomize(ct, rng, 0.7);
  Tensor4<double> x(1, 2, 2, 2), y, dx;
  fill_uniform(x, rng);
  nn::ConvScratch<double> cols;
  auto fwd = [&]() -> const Tensor4<double>& {
    ct.forward(x, y, cols);
    return y;
  };
  auto rep = vjp("convT dx ×1.02", x.data(), x.size(), fwd, [&](const Tensor4<double>& dy, double* g) {
    resize_zero(dx, dims_of(x));
    ct.backward(x, dy, &dx, cols);
    for (Index i = 0; i < dx.size(); ++i) g[i] = 1.02 * dx.data()[i];
  });
  CHECK_FALSE(rep.ok);
  auto zero = vjp("convT dx zero", x.data(), x.size(), fwd, [&](const Tensor4<double>&, double* g) {
    for (Index i = 0; i < x.size(); ++i) g[i] = 0;
  });
  CHECK_FALSE(zero.ok);
}

TEST_CASE("DptHead backward accumulates into the parameter and feature gradients", "[nn][vit][grad]") {
  Rng rng(19);
  nn::DptHead<double> head(6, 4, {{2, 3, 4, 5}}, 3);
  randomize(head, rng, 0.6);
  std::array<Tensor4<double>, 4> feat, dfeat;
  for (int k = 0; k < 4; ++k) {
    feat[size_t(k)].resize(1, 6, 2, 3);
    fill_uniform(feat[size_t(k)], rng);
    resize_zero(dfeat[size_t(k)], {1, 6, 2, 3});
  }
  nn::DptCache<double> c;
  head.forward(feat, 28, 42, c);
  Tensor4<double> d_out(dims_of(c.out));
  fill_uniform(d_out, rng);
  const std::array<Tensor4<double>*, 4> df{{&dfeat[0], &dfeat[1], &dfeat[2], &dfeat[3]}};
  nn::zero_grad<double>(head);
  head.backward(feat, d_out, df, c);
  std::vector<double> once;
  head.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) { once.insert(once.end(), r.grad, r.grad + r.size); }));
  const Tensor4<double> f0 = dfeat[0];
  head.backward(feat, d_out, df, c);
  std::vector<double> twice;
  head.visit("", nn::ParamVisitor<double>([&](nn::ParamRef<double>& r) { twice.insert(twice.end(), r.grad, r.grad + r.size); }));
  double worst = 0, norm = 0;
  for (size_t i = 0; i < once.size(); ++i) {
    worst = std::max(worst, std::abs(twice[i] - 2 * once[i]));
    norm = std::max(norm, std::abs(once[i]));
  }
  CHECK(norm > 0);
  CHECK(worst <= 1e-12 * norm);
  for (Index i = 0; i < f0.size(); ++i) CHECK(dfeat[0].data()[i] == Approx(2 * f0.data()[i]).margin(1e-12));
}

namespace {
// A direct (loop) ViT forward in double for a tiny configuration: the oracle of the GEMM version.
std::vector<double> naive_vit_tokens(nn::Vit<double>& v, const Tensor4<double>& x, int block) {
  const Index d = v.embed_dim, H = x.dimension(2), W = x.dimension(3), p = v.patch, ph = H / p, pw = W / p;
  const Index n = ph * pw, T = n + 1, nh = v.num_heads, dh = d / nh;
  const auto& pos = v.pos_embed_for(H, W);
  std::vector<double> t(size_t(T * d));
  for (Index c = 0; c < d; ++c) t[size_t(c)] = v.cls_token.data()[c] + pos(0, c);
  for (Index py = 0; py < ph; ++py)
    for (Index px = 0; px < pw; ++px)
      for (Index o = 0; o < d; ++o) {
        double s = v.patch_embed.bias.value(o);
        for (Index c = 0; c < 3; ++c)
          for (Index i = 0; i < p; ++i)
            for (Index j = 0; j < p; ++j) s += v.patch_embed.weight.value(o, c, i, j) * x(0, c, py * p + i, px * p + j);
        t[size_t((1 + py * pw + px) * d + o)] = s + pos(1 + py * pw + px, o);
      }
  auto ln = [&](const nn::LayerNorm<double>& L, const std::vector<double>& a) {
    std::vector<double> y(a.size());
    for (Index r = 0; r < T; ++r) {
      double m = 0, var = 0;
      for (Index c = 0; c < d; ++c) m += a[size_t(r * d + c)] / double(d);
      for (Index c = 0; c < d; ++c) var += std::pow(a[size_t(r * d + c)] - m, 2) / double(d);
      for (Index c = 0; c < d; ++c)
        y[size_t(r * d + c)] = (a[size_t(r * d + c)] - m) / std::sqrt(var + 1e-6) * L.weight(c) + L.bias(c);
    }
    return y;
  };
  auto lin = [&](const nn::Linear<double>& L, const std::vector<double>& a) {
    std::vector<double> y(size_t(T * L.out));
    for (Index r = 0; r < T; ++r)
      for (Index o = 0; o < L.out; ++o) {
        double s = L.bias(o);
        for (Index i = 0; i < L.in; ++i) s += a[size_t(r * L.in + i)] * L.weight(o, i);
        y[size_t(r * L.out + o)] = s;
      }
    return y;
  };
  for (int b = 0; b <= block; ++b) {
    const auto& B = v.blocks[size_t(b)];
    const auto qkv = lin(B.qkv, ln(B.norm1, t));
    std::vector<double> o(size_t(T * d));
    for (Index h = 0; h < nh; ++h)
      for (Index i = 0; i < T; ++i) {
        std::vector<double> a(static_cast<size_t>(T));
        double mx = -1e300, sum = 0;
        for (Index j = 0; j < T; ++j) {
          double s = 0;
          for (Index k = 0; k < dh; ++k) s += qkv[size_t(i * 3 * d + h * dh + k)] * qkv[size_t(j * 3 * d + d + h * dh + k)];
          a[size_t(j)] = s / std::sqrt(double(dh));
          mx = std::max(mx, a[size_t(j)]);
        }
        for (auto& e : a) sum += (e = std::exp(e - mx));
        for (Index k = 0; k < dh; ++k) {
          double s = 0;
          for (Index j = 0; j < T; ++j) s += a[size_t(j)] / sum * qkv[size_t(j * 3 * d + 2 * d + h * dh + k)];
          o[size_t(i * d + h * dh + k)] = s;
        }
      }
    const auto att = lin(B.proj, o);
    for (Index i = 0; i < T * d; ++i) t[size_t(i)] += B.ls1(i % d) * att[size_t(i)];
    auto hid = lin(B.fc1, ln(B.norm2, t));
    for (auto& z : hid) z = 0.5 * z * (1 + std::erf(z / std::sqrt(2.0)));
    std::vector<double> m(size_t(T * d));
    for (Index r = 0; r < T; ++r)
      for (Index c = 0; c < d; ++c) {
        double s = B.fc2.bias(c);
        for (Index i = 0; i < B.fc2.in; ++i) s += hid[size_t(r * B.fc2.in + i)] * B.fc2.weight(c, i);
        m[size_t(r * d + c)] = s;
      }
    for (Index i = 0; i < T * d; ++i) t[size_t(i)] += B.ls2(i % d) * m[size_t(i)];
  }
  return ln(v.norm, t);
}
}  // namespace

TEST_CASE("Vit forward equals a direct loop implementation on a tiny configuration", "[nn][vit]") {
  Rng rng(29);
  // d 8, 2 heads, 4 blocks, patch 2, a 3×3 position grid
  nn::Vit<double> v(8, 4, 2, 2, 3, 2);
  v.set_out_indices({{0, 1, 2, 3}});
  v.pos_embed_float32 = false;
  randomize(v, rng, 0.5);
  for (auto& blk : v.blocks)
    for (Index c = 0; c < 8; ++c) blk.norm1.weight(c) += 1, blk.norm2.weight(c) += 1;
  for (const auto& hw : std::vector<std::array<Index, 2>>{{6, 6}, {4, 10}}) {
    Tensor4<double> x(2, 3, hw[0], hw[1]);
    fill_uniform(x, rng);
    nn::VitFeatures<double> out;
    v.forward(x, out);
    const Index ph = hw[0] / 2, pw = hw[1] / 2, n = ph * pw;
    for (int k = 0; k < 4; ++k) {
      Tensor4<double> x0(1, 3, hw[0], hw[1]);  // item 1 alone: the batch loop keeps items apart
      std::copy(x.data() + 3 * hw[0] * hw[1], x.data() + 6 * hw[0] * hw[1], x0.data());
      const auto want = naive_vit_tokens(v, x0, k);
      double worst = 0;
      for (Index p = 0; p < n; ++p)
        for (Index c = 0; c < 8; ++c)
          worst = std::max(worst, std::abs(out.feat[size_t(k)](1, c, p / pw, p % pw) - want[size_t((1 + p) * 8 + c)]));
      for (Index c = 0; c < 8; ++c) worst = std::max(worst, std::abs(out.cls[size_t(k)](1, c) - want[size_t(c)]));
      INFO(hw[0] << "x" << hw[1] << " block " << k << ": max abs " << worst);
      CHECK(worst < 1e-12);
    }
  }
  // a 3×3 patch grid on a square image is the released early return: the embedding unchanged
  const auto& same = v.pos_embed_for(6, 6);
  double worst = 0;
  for (Index i = 0; i < same.size(); ++i) worst = std::max(worst, std::abs(same.data()[i] - v.pos_embed.data()[i]));
  CHECK(worst == 0.0);
  // bicubic weights sum to 1: a constant grid stays constant after the resize
  for (Index i = 8; i < v.pos_embed.size(); ++i) v.pos_embed.data()[i] = 0.375;
  const auto& resized = v.pos_embed_for(4, 10);
  REQUIRE(resized.rows() == 1 + 2 * 5);
  for (Index r = 1; r < resized.rows(); ++r)
    for (Index c = 0; c < 8; ++c) CHECK(resized(r, c) == Approx(0.375).margin(1e-14));
}

// ---------------------------------------------------------------------------------------------
// Input preparation

TEST_CASE("released ViT network size: multiples of 14 with the lower bound S", "[vit][io]") {
  using P = std::pair<int, int>;
  CHECK(vit_net_size(416, 128, 256) == P(826, 266));
  CHECK(vit_net_size(832, 256, 256) == P(826, 266));
  CHECK(vit_net_size(1241, 376, 256) == P(840, 266));
  CHECK(vit_net_size(364, 112, 112) == P(364, 112));
  CHECK(vit_net_size(364, 112, 256) == P(826, 266));
}

TEST_CASE("INTER_AREA resize: a copy at the same size and a box mean for integer shrinking and constants kept when growing", "[vit][io]") {
  std::vector<float> src(4 * 6), dst(2 * 3);
  for (size_t i = 0; i < src.size(); ++i) src[i] = float(i);
  resize_area_f32(src.data(), 6, 4, 1, 3, 2, dst.data());
  CHECK(dst[0] == Approx((0 + 1 + 6 + 7) / 4.0));
  CHECK(dst[5] == Approx((16 + 17 + 22 + 23) / 4.0));
  std::vector<float> same(src.size());
  resize_area_f32(src.data(), 6, 4, 1, 6, 4, same.data());
  CHECK(same == src);
  std::vector<float> flat(3 * 5, 0.25f), big(7 * 11);
  resize_area_f32(flat.data(), 5, 3, 1, 11, 7, big.data());
  for (float v : big) CHECK(v == Approx(0.25f));
}

// ---------------------------------------------------------------------------------------------
// Parity

namespace {

struct DictRow {
  std::string name, sha;
  std::vector<int64_t> shape;
};
std::vector<DictRow> read_state_dict_rows() {
  std::ifstream in(kDir + "/state_dict.txt");
  std::vector<DictRow> rows;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    std::string name, dtype, shape, rule, center, scale, sha;
    ss >> name >> dtype >> shape >> rule >> center >> scale >> sha;
    DictRow r{name, sha, {}};
    std::stringstream sh(shape);
    std::string part;
    while (std::getline(sh, part, ',')) r.shape.push_back(std::stoll(part));
    rows.push_back(r);
  }
  return rows;
}

struct Diff {
  double max_abs = 0, max_rel = 0;
};
template <typename T>
Diff diff(const T* got, const std::vector<double>& want) {
  Diff d;
  for (size_t i = 0; i < want.size(); ++i) {
    const double e = std::abs(double(got[i]) - want[i]);
    d.max_abs = std::max(d.max_abs, e);
    d.max_rel = std::max(d.max_rel, e / std::max(std::abs(want[i]), 1e-30));
  }
  return d;
}

template <typename T>
struct Model {
  nn::VitDepthNet<T> net;
  Model() {
    const auto rules = testing::read_hash_rules(kDir + "/state_dict.txt");
    const int filled = testing::fill_hash_weights<T>(net, rules);
    REQUIRE(filled == 245);
  }
};

template <typename T>
Model<T>& model() {
  static Model<T> m;
  return m;
}

template <typename T>
void run_parity() {
  require_folder();
  const bool f32 = std::is_same<T, float>::value;
  const char* tname = f32 ? "float32" : "float64";
  auto& net = model<T>().net;
  const Image8 img = read_image(kDir + "/image.png");
  REQUIRE(img.width == 364);
  REQUIRE(img.height == 112);
  const auto size = vit_net_size(img.width, img.height, 112);
  REQUIRE(size == std::make_pair(364, 112));
  Tensor4<T> x(1, 3, 112, 364);
  prepare_vit_input<T>(img, 364, 112, x.data());
  {
    const NpyArray want = read_npy(kDir + "/expected_intermediate/input.npy");
    REQUIRE(want.shape == std::vector<int64_t>({1, 3, 112, 364}));
    int64_t mismatches = 0;
    for (Index i = 0; i < x.size(); ++i) mismatches += float(x.data()[i]) != float(want.values[size_t(i)]);
    std::printf("[%s] input: %lld of %lld values differ from input.npy (bit for bit)\n", tname,
                (long long)mismatches, (long long)x.size());
    CHECK(mismatches == 0);
  }
  std::map<std::string, std::vector<T>> taps;
  nn::VitTap<T> tap = [&](const std::string& name, const T* data, Index rows, Index cols) {
    taps[name].assign(data, data + rows * cols);
  };
  nn::VitDepthNetCache<T> cache;
  const auto t0 = std::chrono::steady_clock::now();
  net.forward(x, 128, 416, cache, tap);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("[%s] forward 364x112 → 416x128 (first call, with taps): %.2f s\n", tname, secs);
  if (f32) {  // a second call reuses every buffer: the backbone and the head timed apart
    nn::VitDepthNetCache<T> again;
    const auto t1 = std::chrono::steady_clock::now();
    net.pretrained.forward(x, again.vit);
    const auto t2 = std::chrono::steady_clock::now();
    net.depth_head.forward(again.vit.feat, 128, 416, again.head);
    const auto t3 = std::chrono::steady_clock::now();
    std::printf("[%s] second call: ViT %.2f s, head %.2f s (%d threads)\n", tname,
                std::chrono::duration<double>(t2 - t1).count(), std::chrono::duration<double>(t3 - t2).count(),
                max_threads());
    const Diff same = diff(again.head.out.data(),
                           std::vector<double>(cache.head.out.data(), cache.head.out.data() + cache.head.out.size()));
    CHECK(same.max_abs == 0.0);  // the same result from reused buffers
  }

  auto compare = [&](const std::string& file, const T* data, Index n, double tol) {
    const NpyArray want = read_npy(kDir + "/expected_intermediate/" + file + ".npy");
    REQUIRE(Index(want.values.size()) == n);
    const Diff d = diff(data, want.values);
    std::printf("[%s] %-20s max abs %.3g\n", tname, file.c_str(), d.max_abs);
    INFO(file << " max abs " << d.max_abs);
    CHECK(d.max_abs <= tol);
  };
  // pos_embed_added: PyTorch's float32 bicubic coordinates differ from exact ones by 3.5e-6 (§6.2)
  for (const char* n : {"patch_embed", "pos_embed_added", "tokens_in", "block00_norm1", "block00_attn",
                        "block00_mlp", "block00", "block02", "block05", "block08", "block11"}) {
    REQUIRE(taps.count(n));
    compare(n, taps[n].data(), Index(taps[n].size()), 1e-4);
  }
  const char* feats[4] = {"02", "05", "08", "11"};
  for (int k = 0; k < 4; ++k) {
    const auto& f = cache.vit.feat[size_t(k)];  // [1,384,8,26]; the file holds the tokens [1,208,384]
    std::vector<T> tokens(size_t(f.size()));
    for (Index c = 0; c < 384; ++c)
      for (Index p = 0; p < 208; ++p) tokens[size_t(p * 384 + c)] = f.data()[c * 208 + p];
    compare(std::string("feat_block") + feats[k], tokens.data(), f.size(), 1e-4);
    const auto& c = cache.vit.cls[size_t(k)];
    compare(std::string("cls_block") + feats[k], c.data(), c.size(), 1e-4);
  }
  const auto& h = cache.head;
  for (int k = 0; k < 4; ++k) {
    const std::string K = std::to_string(k + 1);
    compare("proj" + K, h.proj[size_t(k)].data(), h.proj[size_t(k)].size(), 1e-4);
    compare("layer" + K, h.layer_k(k).data(), h.layer_k(k).size(), 1e-4);
    compare("layer" + K + "_rn", h.rn[size_t(k)].data(), h.rn[size_t(k)].size(), 1e-4);
    compare("path_" + K, h.path[size_t(k)].data(), h.path[size_t(k)].size(), 1e-4);
  }
  compare("head_depth_sigmoid", h.branch[0].s.data(), h.branch[0].s.size(), 1e-4);
  compare("head_sigma_sigmoid", h.branch[1].s.data(), h.branch[1].s.size(), 1e-4);

  Tensor4<T> depth, sigma;
  nn::split_depth_sigma_forward(cache.output(), depth, sigma);
  REQUIRE(shape_of(depth) == std::vector<int64_t>({1, 1, 128, 416}));
  const std::string suffix = f32 ? "" : "_float64";
  const NpyArray wd = read_npy(kDir + "/expected_depth" + suffix + ".npy");
  const NpyArray ws = read_npy(kDir + "/expected_sigma" + suffix + ".npy");
  REQUIRE(Index(wd.values.size()) == depth.size());
  const Diff dd = diff(depth.data(), wd.values), ds = diff(sigma.data(), ws.values);
  std::printf("[%s] D max rel %.3g (max abs %.3g), Sigma max abs %.3g\n", tname, dd.max_rel, dd.max_abs, ds.max_abs);
  // float64: the released run interpolates pos_embed in float32 and so do we (§6.2): tighter
  const double tol = f32 ? 1e-4 : 1e-5;
  CHECK(dd.max_rel <= tol);
  CHECK(ds.max_abs <= tol);
}

}  // namespace

TEST_CASE("weight rule: the test vectors of weights_rule.md / expected.json", "[vit][parity]") {
  require_folder();
  nlohmann::json ex;
  std::ifstream(kDir + "/expected.json") >> ex;
  int checked = 0;
  for (const auto& tv : ex["weight_test_vectors"]) {
    const std::string name = tv["name"];
    const uint64_t h = testing::fnv1a64(name);
    CHECK(h == std::stoull(tv["fnv1a64"].get<std::string>(), nullptr, 16));
    const double center = std::strtod(tv["center"].get<std::string>().c_str(), nullptr);
    const double scale = std::strtod(tv["scale"].get<std::string>().c_str(), nullptr);
    for (const auto& e : tv["elements"]) {
      const uint64_t i = e["i"];
      const uint64_t u = testing::splitmix64_value(h ^ (i * 0x9E3779B97F4A7C15ull));
      CHECK(u == std::stoull(e["u"].get<std::string>(), nullptr, 16));
      CHECK(int64_t(u >> 40) == e["k"].get<int64_t>());
      const float v = testing::hash_weight(h, i, center, scale);
      uint32_t bits;
      std::memcpy(&bits, &v, 4);
      CHECK(bits == uint32_t(std::stoul(e["bits"].get<std::string>(), nullptr, 16)));
      ++checked;
    }
  }
  CHECK(checked == 25);
}

TEST_CASE("weight rule: every tensor's sha256 and the whole model's", "[vit][parity]") {
  require_folder();
  auto& net = model<float>().net;
  std::map<std::string, nn::ParamRef<float>> refs;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) { refs[r.name] = r; }));
  const auto rows = read_state_dict_rows();
  REQUIRE(rows.size() == 245);
  REQUIRE(refs.size() == 245);
  testing::Sha256 whole, one;
  int bad = 0;
  for (const auto& row : rows) {
    REQUIRE(refs.count(row.name));
    const auto& r = refs[row.name];
    CHECK(r.shape == row.shape);
    one.update(r.value, size_t(r.size) * 4);
    whole.update(r.value, size_t(r.size) * 4);
    const std::string got = one.hex();
    if (got != row.sha) {
      ++bad;
      INFO(row.name << ": sha256 " << got << ", expected " << row.sha);
      CHECK(got == row.sha);
    }
  }
  CHECK(bad == 0);
  nlohmann::json ex;
  std::ifstream(kDir + "/expected.json") >> ex;
  CHECK(whole.hex() == ex["weights_sha256"].get<std::string>());
  // the backbone is frozen (buffers), the head trained
  int64_t trained = 0, frozen = 0;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    (r.kind == nn::ParamKind::parameter ? trained : frozen) += r.size;
    if (r.name.rfind("pretrained.", 0) == 0) CHECK(r.kind == nn::ParamKind::buffer);
    if (r.name.rfind("depth_head.", 0) == 0) CHECK(r.kind == nn::ParamKind::parameter);
  }));
  CHECK(trained + frozen == 24812834);
}

TEST_CASE("position embedding: float32 bicubic variants against pos_embed_added.npy", "[vit][parity]") {
  require_folder();
  auto& vit = model<float>().net.pretrained;
  const NpyArray want = read_npy(kDir + "/expected_intermediate/pos_embed_added.npy");
  // PyTorch computes the coordinates and weights in float32 (3.5e-6 from exact, README §6.2); ours
  // in float32 are not PyTorch's to the bit either, both are well inside 1e-5
  for (int mode = 0; mode < 2; ++mode) {
    nn::Vit<double> v64(384, 1, 6);  // only the embedding matters here
    std::vector<double> got;
    if (mode == 0) {
      const auto& pe = vit.pos_embed_for(112, 364);
      got.assign(pe.data(), pe.data() + pe.size());
    } else {  // exact (float64) interpolation
      std::copy(vit.pos_embed.data(), vit.pos_embed.data() + vit.pos_embed.size(), v64.pos_embed.data());
      v64.pos_embed_float32 = false;
      const auto& pe = v64.pos_embed_for(112, 364);
      got.assign(pe.data(), pe.data() + pe.size());
    }
    REQUIRE(got.size() == want.values.size());
    const Diff d = diff(got.data(), want.values);
    int64_t differ = 0;
    for (size_t i = 0; i < got.size(); ++i) differ += float(got[i]) != float(want.values[i]);
    const char* names[2] = {"float32", "float64"};
    std::printf("pos_embed_added, %s interpolation: max abs %.3g, %lld values not bit-equal\n", names[mode], d.max_abs,
                (long long)differ);
    CHECK(d.max_abs <= 1e-5);
  }
}

TEST_CASE("DepthNet ViT-S/14 + DPT parity: float32", "[vit][parity]") { run_parity<float>(); }

TEST_CASE("DepthNet ViT-S/14 + DPT parity: float64", "[vit][parity]") { run_parity<double>(); }

TEST_CASE("ViT DepthNet weights: safetensors round trip with the released names", "[vit][parity]") {
  require_folder();
  auto& net = model<float>().net;
  const std::string path = std::string(COPROU_BINARY_DIR) + "/test_nn_vit_weights.safetensors";
  nn::save_weights<float>(net, path);
  nn::VitDepthNet<float> other;
  nn::load_weights<float>(other, path);
  int64_t differ = 0, n = 0;
  std::map<std::string, const float*> a;
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) { a[r.name] = r.value; }));
  other.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    for (int64_t i = 0; i < r.size; ++i) differ += a[r.name][i] != r.value[i];
    n += r.size;
  }));
  CHECK(n == 24812834);
  CHECK(differ == 0);
  std::remove(path.c_str());
}

TEST_CASE("coprou depth --arch vits-dpt reproduces the parity run", "[vit][cli]") {
  require_folder();
  const std::string tool = std::string(COPROU_BINARY_DIR) + "/bin/coprou";
  if (!fixtures_skip::exists(tool)) fixtures_skip::skip(tool + " not built");
  const std::string dir = std::string(COPROU_BINARY_DIR) + "/test_nn_vit_depth";
  const std::string weights = dir + ".safetensors";
  nn::save_weights<float>(model<float>().net, weights);
  const std::string base = tool + " depth --weights " + weights + " --image " + kDir + "/image.png";
  // the tool is built with -march=native (FMA): float32 rounding differs, the tolerances hold
  const std::string cmd = base + " --arch vits-dpt --net-size 364x112 --out-size 416x128 --out " + dir + " >/dev/null";
  REQUIRE(std::system(cmd.c_str()) == 0);
  const NpyArray d = read_npy(dir + "/depth.npy"), s = read_npy(dir + "/sigma.npy");
  REQUIRE(d.shape == std::vector<int64_t>({1, 1, 128, 416}));
  REQUIRE(s.shape == std::vector<int64_t>({1, 1, 128, 416}));
  const NpyArray wd = read_npy(kDir + "/expected_depth.npy"), ws = read_npy(kDir + "/expected_sigma.npy");
  const Diff dd = diff(d.values.data(), wd.values), ds = diff(s.values.data(), ws.values);
  std::printf("[coprou depth] D max rel %.3g, Sigma max abs %.3g\n", dd.max_rel, ds.max_abs);
  CHECK(dd.max_rel <= 1e-4);
  CHECK(ds.max_abs <= 1e-4);
  for (const char* png : {"/depth.png", "/sigma.png"}) {
    const Image8 img = read_image(dir + png);
    CHECK(img.width == 416 + 8);  // the map and its scale bar
    CHECK(img.height == 128);
  }
  // errors: one line, non-zero exit
  CHECK(std::system((base + " --arch vit --out " + dir + " 2>/dev/null").c_str()) != 0);
  CHECK(std::system((base + " --arch vits-dpt --net-size 360x112 --out " + dir + " 2>/dev/null").c_str()) != 0);
  std::remove(weights.c_str());
}

TEST_CASE("coprou depth --arch resnet equals the CNN DepthNet run directly", "[vit][cli]") {
  require_folder();
  const std::string tool = std::string(COPROU_BINARY_DIR) + "/bin/coprou";
  if (!fixtures_skip::exists(tool)) fixtures_skip::skip(tool + " not built");
  nn::DepthNet<float> net(0.25, 1);
  Rng rng(23);
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind == nn::ParamKind::counter) return;
    const bool var = r.name.find("running_var") != std::string::npos;
    const bool mean = r.name.find("running_mean") != std::string::npos;
    for (int64_t i = 0; i < r.size; ++i)
      r.value[i] = var ? float(0.5 + rng.uniform()) : mean ? float(rng.uniform(-0.1, 0.1)) : float(rng.uniform(-0.2, 0.2));
  }));
  const std::string dir = std::string(COPROU_BINARY_DIR) + "/test_nn_vit_depth_resnet";
  const std::string weights = dir + ".safetensors";
  nn::save_weights<float>(net, weights);
  const std::string cmd = tool + " depth --weights " + weights + " --arch resnet --image " + kDir +
                          "/image.png --net-size 192x64 --out-size 200x60 --out " + dir + " >/dev/null";
  REQUIRE(std::system(cmd.c_str()) == 0);
  // the same run here: (x/255 − 0.45)/0.225 of the bilinearly resized image, evaluation mode,
  // the sigmoid maps resized (align_corners) to the output size, then depth
  const Image8 img = resize_image_bilinear(read_image(kDir + "/image.png"), 192, 64);
  Tensor4<float> x(1, 3, 64, 192), up, depth, sigma;
  normalize_image(img, x.data());
  net.set_training(false);
  nn::DepthNetCache<float> cache;
  net.forward(x, cache);
  nn::upsample_bilinear_forward(cache.output(0), up, 60, 200, true);
  nn::split_depth_sigma_forward(up, depth, sigma);
  const NpyArray d = read_npy(dir + "/depth.npy"), s = read_npy(dir + "/sigma.npy");
  REQUIRE(d.shape == std::vector<int64_t>({1, 1, 60, 200}));
  std::vector<double> dv(depth.data(), depth.data() + depth.size()), sv(sigma.data(), sigma.data() + sigma.size());
  const Diff dd = diff(d.values.data(), dv), ds = diff(s.values.data(), sv);
  std::printf("[coprou depth --arch resnet] vs direct: D max rel %.3g, Sigma max abs %.3g\n", dd.max_rel, ds.max_abs);
  CHECK(dd.max_rel <= 1e-4);  // the tool is built with -march=native: float rounding differs
  CHECK(ds.max_abs <= 1e-4);
  std::remove(weights.c_str());
}
