// loss/: a double-precision gradient check for every op and for the whole objective in every
// preset (stop-gradient weights frozen, SPEC §3), property tests, and error tests.
#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>

#include "coprou/loss/objective.hpp"
#include "coprou/testing/gradcheck.hpp"
#include "loss_fixtures.hpp"

using namespace coprou;
using testing::check_vjp;

namespace {

Tensor4<double> random_tensor(uint64_t seed, Index B, Index C, Index H, Index W, double lo, double hi) {
  Rng rng(seed);
  Tensor4<double> t(B, C, H, W);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = rng.uniform(lo, hi);
  return t;
}

/// Checks d(Σ w·f(x))/dx for a map-to-map op: f writes `out`, back accumulates into `dx`.
template <typename F, typename Bk>
testing::GradCheckReport check_map_op(const std::string& name, Tensor4<double>& x, Index m, F&& f, Bk&& back) {
  auto forward = [&](double* y) { f(y); };
  auto vjp = [&](const double* w, double* g) {
    Tensor4<double> gx(dims_of(x));
    gx.setZero();
    back(w, gx);
    for (Index i = 0; i < gx.size(); ++i) g[i] += gx.data()[i];
  };
  return check_vjp(name, x.data(), x.size(), m, forward, vjp);
}

#define REQUIRE_GRAD_OK(report)  \
  do {                           \
    const auto r_ = (report);    \
    INFO(r_.str());              \
    CHECK(r_.ok);                \
  } while (0)

}  // namespace

TEST_CASE("SSIM of an image with itself is 1 (loss 0) and is symmetric", "[ssim]") {
  Tensor4<double> x = random_tensor(1, 1, 3, 7, 9, -1, 1), y = random_tensor(2, 1, 3, 7, 9, -1, 1), out, out2;
  SsimCache<double> c;
  ssim_forward(x, x, SsimOptions{}, c, out);
  for (Index i = 0; i < out.size(); ++i) CHECK(std::abs(out.data()[i]) < 1e-12);
  for (Index i = 0; i < c.ssim.size(); ++i) CHECK(c.ssim.data()[i] == Approx(1.0));
  ssim_forward(x, y, SsimOptions{}, c, out);
  ssim_forward(y, x, SsimOptions{}, c, out2);
  for (Index i = 0; i < out.size(); ++i) CHECK(out.data()[i] == Approx(out2.data()[i]));
}

TEST_CASE("SSIM's separable window sums equal the direct 3x3 windows, at every small size", "[ssim]") {
  // The oracle: every window summed tap by tap, and its adjoint scattered tap by tap.
  auto refl = [](Index i, Index n) { return i < 0 ? -i : (i >= n ? 2 * n - 2 - i : i); };
  for (auto hw : std::vector<std::pair<Index, Index>>{{2, 2}, {2, 5}, {3, 3}, {4, 2}, {5, 4}, {6, 9}}) {
    const Index H = hw.first, W = hw.second;
    Tensor4<double> x = random_tensor(50 + H, 2, 2, H, W, -1, 1), y = random_tensor(60 + W, 2, 2, H, W, -1, 1);
    Tensor4<double> d = random_tensor(70, 2, 2, H, W, -1, 1), out, gx(dims_of(x)), gy(dims_of(x));
    gx.setZero();
    gy.setZero();
    SsimCache<double> c;
    ssim_forward(x, y, SsimOptions{}, c, out);
    ssim_backward(x, y, c, d, &gx, &gy);
    const double C1 = 1e-4, C2 = 9e-4;
    Tensor4<double> rgx(dims_of(x)), rgy(dims_of(x));
    rgx.setZero();
    rgy.setZero();
    for (Index b = 0; b < 2; ++b)
      for (Index ch = 0; ch < 2; ++ch)
        for (Index r = 0; r < H; ++r)
          for (Index q = 0; q < W; ++q) {
            double sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
            for (int dr = -1; dr <= 1; ++dr)
              for (int dq = -1; dq <= 1; ++dq) {
                const double a = x(b, ch, refl(r + dr, H), refl(q + dq, W)), v = y(b, ch, refl(r + dr, H), refl(q + dq, W));
                sx += a, sy += v, sxx += a * a, syy += v * v, sxy += a * v;
              }
            const double mx = sx / 9, my = sy / 9, exx = sxx / 9, eyy = syy / 9, exy = sxy / 9;
            const double A = 2 * mx * my + C1, Bn = 2 * (exy - mx * my) + C2, Cd = mx * mx + my * my + C1;
            const double D = exx - mx * mx + eyy - my * my + C2, S = A * Bn / (Cd * D);
            const double l = std::min(1.0, std::max(0.0, (1 - S) / 2));
            CHECK(out(b, ch, r, q) == Approx(l).margin(1e-13));
            if ((1 - S) / 2 < 0 || (1 - S) / 2 > 1) continue;
            const double dS = -d(b, ch, r, q) / 2;
            const double g_mx = dS * (2 * my * (Bn - A) / (Cd * D) - 2 * mx * S * (1 / Cd - 1 / D));
            const double g_my = dS * (2 * mx * (Bn - A) / (Cd * D) - 2 * my * S * (1 / Cd - 1 / D));
            const double g_e2 = dS * (-S / D), g_xy = dS * (2 * A / (Cd * D));
            for (int dr = -1; dr <= 1; ++dr)
              for (int dq = -1; dq <= 1; ++dq) {
                const Index rr = refl(r + dr, H), qq = refl(q + dq, W);
                rgx(b, ch, rr, qq) += (g_mx + 2 * x(b, ch, rr, qq) * g_e2 + y(b, ch, rr, qq) * g_xy) / 9;
                rgy(b, ch, rr, qq) += (g_my + 2 * y(b, ch, rr, qq) * g_e2 + x(b, ch, rr, qq) * g_xy) / 9;
              }
          }
    for (Index i = 0; i < gx.size(); ++i) {
      INFO("H " << H << " W " << W << " i " << i);
      CHECK(gx.data()[i] == Approx(rgx.data()[i]).margin(1e-12));
      CHECK(gy.data()[i] == Approx(rgy.data()[i]).margin(1e-12));
    }
  }
}

TEST_CASE("SSIM gradient w.r.t. both images", "[ssim][gradcheck]") {
  Tensor4<double> x = random_tensor(3, 2, 2, 6, 7, -1, 1), y = random_tensor(4, 2, 2, 6, 7, -1, 1), out;
  SsimCache<double> c;
  const Index m = x.size();
  auto f = [&](double* o) {
    ssim_forward(x, y, SsimOptions{}, c, out);
    std::copy(out.data(), out.data() + m, o);
  };
  auto bw = [&](const double* w, Tensor4<double>& g, bool wrt_x) {
    ssim_forward(x, y, SsimOptions{}, c, out);
    Tensor4<double> d(dims_of(out));
    std::copy(w, w + m, d.data());
    ssim_backward(x, y, c, d, wrt_x ? &g : nullptr, wrt_x ? nullptr : &g);
  };
  REQUIRE_GRAD_OK(check_map_op("ssim d/dx", x, m, f, [&](const double* w, Tensor4<double>& g) { bw(w, g, true); }));
  REQUIRE_GRAD_OK(check_map_op("ssim d/dy", y, m, f, [&](const double* w, Tensor4<double>& g) { bw(w, g, false); }));
}

TEST_CASE("residual gradient, with and without the L1 clamp", "[residual][gradcheck]") {
  for (bool clamp : {false, true}) {
    Tensor4<double> tgt = random_tensor(5, 1, 3, 4, 5, -1.5, 1.5), warped = random_tensor(6, 1, 3, 4, 5, -1.5, 1.5);
    Tensor4<double> s = random_tensor(7, 1, 3, 4, 5, 0, 1), l1, r;
    const Index m = tgt.size();
    auto f = [&](double* o) {
      residual_forward(tgt, warped, &s, 0.85, clamp, l1, r);
      std::copy(r.data(), r.data() + m, o);
    };
    REQUIRE_GRAD_OK(check_map_op(std::string("residual d/dwarped clamp=") + (clamp ? "on" : "off"), warped, m, f,
                                 [&](const double* w, Tensor4<double>& g) {
                                   Tensor4<double> d(dims_of(tgt));
                                   std::copy(w, w + m, d.data());
                                   residual_backward(tgt, warped, true, 0.85, clamp, d, g, static_cast<Tensor4<double>*>(nullptr));
                                 }));
    REQUIRE_GRAD_OK(check_map_op("residual d/dssim", s, m, f, [&](const double* w, Tensor4<double>& g) {
      Tensor4<double> d(dims_of(tgt)), dw(dims_of(tgt));
      std::copy(w, w + m, d.data());
      dw.setZero();
      residual_backward(tgt, warped, true, 0.85, clamp, d, dw, &g);
    }));
  }
}

TEST_CASE("sigma_eff (combined, single), Laplace NLL and the sigma clamp", "[photometric][gradcheck]") {
  Tensor4<double> st = random_tensor(8, 2, 1, 4, 5, 0.1, 0.9), sw = random_tensor(9, 2, 1, 4, 5, 0.1, 0.9), se;
  const Index m = st.size();
  for (UncertaintyMode mode : {UncertaintyMode::combined, UncertaintyMode::single}) {
    auto f = [&](double* o) {
      sigma_eff_forward(mode, st, &sw, se);
      std::copy(se.data(), se.data() + m, o);
    };
    auto back = [&](const double* w, Tensor4<double>* gt, Tensor4<double>* gw) {
      sigma_eff_forward(mode, st, &sw, se);
      Tensor4<double> d(dims_of(se));
      std::copy(w, w + m, d.data());
      sigma_eff_backward(mode, st, &sw, se, d, gt, gw);
    };
    REQUIRE_GRAD_OK(check_map_op("sigma_eff d/dtgt", st, m, f, [&](const double* w, Tensor4<double>& g) { back(w, &g, nullptr); }));
    if (mode == UncertaintyMode::combined)
      REQUIRE_GRAD_OK(check_map_op("sigma_eff d/dwarped", sw, m, f, [&](const double* w, Tensor4<double>& g) { back(w, nullptr, &g); }));
  }
  // with a floor: values below it are constant (zero gradient), the others unchanged
  for (UncertaintyMode mode : {UncertaintyMode::combined, UncertaintyMode::single}) {
    const double floor = 0.45;
    auto f = [&](double* o) {
      sigma_eff_forward(mode, st, &sw, se, floor);
      std::copy(se.data(), se.data() + m, o);
    };
    auto back = [&](const double* w, Tensor4<double>* gt, Tensor4<double>* gw) {
      sigma_eff_forward(mode, st, &sw, se, floor);
      Tensor4<double> d(dims_of(se));
      std::copy(w, w + m, d.data());
      sigma_eff_backward(mode, st, &sw, se, d, gt, gw, floor);
    };
    sigma_eff_forward(mode, st, &sw, se, floor);
    int floored = 0;
    for (Index i = 0; i < m; ++i) floored += se.data()[i] == floor;
    CHECK(floored > 0);      // the floor is active somewhere …
    CHECK(floored < m / 2);  // … and not everywhere
    REQUIRE_GRAD_OK(check_map_op("sigma_eff floor d/dtgt", st, m, f, [&](const double* w, Tensor4<double>& g) { back(w, &g, nullptr); }));
    if (mode == UncertaintyMode::combined)
      REQUIRE_GRAD_OK(check_map_op("sigma_eff floor d/dwarped", sw, m, f, [&](const double* w, Tensor4<double>& g) { back(w, nullptr, &g); }));
  }
  Tensor4<double> r = random_tensor(10, 2, 3, 4, 5, 0, 1), out;
  const Index mr = r.size();
  auto f = [&](double* o) {
    laplace_nll_forward(r, st, out);
    std::copy(out.data(), out.data() + mr, o);
  };
  auto back = [&](const double* w, Tensor4<double>* gr, Tensor4<double>* gs) {
    Tensor4<double> d(dims_of(r));
    std::copy(w, w + mr, d.data());
    laplace_nll_backward(r, st, d, gr, gs);
  };
  REQUIRE_GRAD_OK(check_map_op("laplace d/dr", r, mr, f, [&](const double* w, Tensor4<double>& g) { back(w, &g, nullptr); }));
  REQUIRE_GRAD_OK(check_map_op("laplace d/dsigma", st, mr, f, [&](const double* w, Tensor4<double>& g) { back(w, nullptr, &g); }));

  Tensor4<double> raw = random_tensor(11, 1, 1, 5, 6, -0.4, 1.4), clamped;
  auto fc = [&](double* o) {
    clamp_forward(raw, 0.0, 1.0, clamped);
    std::copy(clamped.data(), clamped.data() + raw.size(), o);
  };
  REQUIRE_GRAD_OK(check_map_op("clamp", raw, raw.size(), fc, [&](const double* w, Tensor4<double>& g) {
    Tensor4<double> d(dims_of(raw));
    std::copy(w, w + raw.size(), d.data());
    clamp_backward(raw, 0.0, 1.0, d, g);
  }));
  CHECK_THROWS_WITH(sigma_eff_forward(UncertaintyMode::none, st, &sw, se), Catch::Contains("none"));
}

TEST_CASE("geometry consistency gradient w.r.t. computed and sampled depth", "[geometry][gradcheck]") {
  Tensor4<double> Z4 = random_tensor(12, 2, 1, 4, 5, 1, 10), Dw = random_tensor(13, 2, 1, 4, 5, 1, 10), diff;
  const Index m = Dw.size();
  auto Z3 = [&] {
    Tensor3<double> z(2, 4, 5);
    std::copy(Z4.data(), Z4.data() + m, z.data());
    return z;
  };
  auto f = [&](double* o) {
    geometry_diff_forward(Z3(), Dw, diff);
    std::copy(diff.data(), diff.data() + m, o);
  };
  REQUIRE_GRAD_OK(check_map_op("geometry d/dZ", Z4, m, f, [&](const double* w, Tensor4<double>& g) {
    Tensor4<double> d(dims_of(Dw));
    std::copy(w, w + m, d.data());
    Tensor3<double> gz(2, 4, 5);
    gz.setZero();
    geometry_diff_backward(Z3(), Dw, d, &gz, static_cast<Tensor4<double>*>(nullptr));
    for (Index i = 0; i < m; ++i) g.data()[i] += gz.data()[i];
  }));
  REQUIRE_GRAD_OK(check_map_op("geometry d/dD~", Dw, m, f, [&](const double* w, Tensor4<double>& g) {
    Tensor4<double> d(dims_of(Dw));
    std::copy(w, w + m, d.data());
    geometry_diff_backward(Z3(), Dw, d, static_cast<Tensor3<double>*>(nullptr), &g);
  }));
}

TEST_CASE("masked means: rules and gradient", "[masks][gradcheck]") {
  Tensor4<double> V = random_tensor(14, 2, 3, 4, 5, -1, 1), M(2, 1, 4, 5);
  Rng rng(15);
  for (Index i = 0; i < M.size(); ++i) M.data()[i] = rng.uniform() < 0.3 ? 1.0 : 0.0;
  MaskedMeanOptions plain{MaskedMeanRule::plain, 0.05, 10000};
  const MaskedMean mm = masked_mean_forward(V, M, plain);
  REQUIRE(mm.taken);
  CHECK(mm.expanded_count == 3 * mm.mask_count);
  double manual = 0;
  for (Index b = 0; b < 2; ++b)
    for (Index c = 0; c < 3; ++c)
      for (Index y = 0; y < 4; ++y)
        for (Index x = 0; x < 5; ++x) manual += V(b, c, y, x) * M(b, 0, y, x);
  CHECK(mm.value == Approx(manual / mm.expanded_count));
  double w = 0.7;
  auto f = [&](double* o) { o[0] = masked_mean_forward(V, M, plain).value; };
  auto back = [&](const double* wv, double* g) {
    Tensor4<double> gv(dims_of(V));
    gv.setZero();
    masked_mean_backward(M, masked_mean_forward(V, M, plain), wv[0], gv);
    for (Index i = 0; i < gv.size(); ++i) g[i] += gv.data()[i];
  };
  (void)w;
  REQUIRE_GRAD_OK(check_vjp("masked mean", V.data(), V.size(), 1, f, back));
  // The releases' thresholds: too small a mask gives the constant 0.
  CHECK_FALSE(masked_mean_forward(V, M, MaskedMeanOptions{MaskedMeanRule::fraction, 0.5, 0}).taken);
  CHECK_FALSE(masked_mean_forward(V, M, MaskedMeanOptions{MaskedMeanRule::count, 0, 10000}).taken);
  CHECK(masked_mean_forward(V, M, MaskedMeanOptions{MaskedMeanRule::count, 0, 3}).taken);
  Tensor4<double> empty(2, 1, 4, 5);
  empty.setZero();
  CHECK(masked_mean_forward(V, empty, plain).value == 0.0);
}

TEST_CASE("auto-mask keeps pixels where warping beats the identity", "[masks]") {
  Tensor4<double> tgt(1, 3, 1, 2), ref(1, 3, 1, 2), l1(1, 3, 1, 2), mask;
  tgt.setConstant(0.5);
  ref.setConstant(0.0);   // identity error 0.5 everywhere
  l1.setValues({{{{0.1, 0.9}}, {{0.1, 0.9}}, {{0.1, 0.9}}}});
  Tensor3<double> valid(1, 1, 2);
  valid.setConstant(1.0);
  auto_mask_forward(true, tgt, ref, l1, valid, mask);
  CHECK(mask(0, 0, 0, 0) == 1.0);
  CHECK(mask(0, 0, 0, 1) == 0.0);
  valid(0, 0, 0) = 0;
  auto_mask_forward(true, tgt, ref, l1, valid, mask);
  CHECK(mask(0, 0, 0, 0) == 0.0);
  auto_mask_forward(false, tgt, ref, l1, valid, mask);
  CHECK(mask(0, 0, 0, 1) == 1.0);
}

TEST_CASE("smoothness gradient on mean-normalised depth, scale invariance", "[smoothness][gradcheck]") {
  Tensor4<double> D = random_tensor(16, 2, 1, 5, 6, 1, 5), img = random_tensor(17, 2, 3, 5, 6, -1, 1);
  SmoothnessCache<double> c;
  const double s1 = smoothness_forward(D, img, c);
  Tensor4<double> D3 = D * 3.0;
  CHECK(smoothness_forward(D3, img, c) == Approx(s1).epsilon(1e-6));  // d = D/mean(D)
  auto f = [&](double* o) { o[0] = smoothness_forward(D, img, c); };
  auto back = [&](const double* w, double* g) {
    smoothness_forward(D, img, c);
    Tensor4<double> gd(dims_of(D));
    gd.setZero();
    smoothness_backward(D, c, w[0], gd);
    for (Index i = 0; i < gd.size(); ++i) g[i] += gd.data()[i];
  };
  REQUIRE_GRAD_OK(check_vjp("smoothness", D.data(), D.size(), 1, f, back));
}

namespace {
// d total / d the named inputs of `d` (all differentiable ones when `names` is empty), checked
// by central differences with the stop-gradient weights frozen at the base point (SPEC §3).
// Tolerance 1e-4 with a floor of 1e-3·max|g|. The total is O(1), so a step h leaves a round-off
// of ~1e-16/h in each difference: h = 1e-5 for depths and sigmas (each moves one pixel). Poses
// move every pixel at once, so their step is 1e-7, to keep the bilinear cells (kinks of the
// sampler) from changing inside the difference.
void check_objective(const std::string& label, const LossConfig& cfg, fixtures::ObjectiveData<double>& d,
                     std::vector<std::string> names = {}) {
  Objective<double> objective(cfg);
  objective.forward(d.inputs());
  auto g = d.zero_grads(cfg.uses_sigma());
  objective.backward(g);
  objective.freeze_constant_weights();
  auto total = [&] { return objective.forward(d.inputs()).total; };
  struct Input {
    std::string name;
    double* x;
    Index n;
    const double* grad;
  };
  std::vector<Input> all{{"tgt_depth", d.tgt_depth.data(), d.tgt_depth.size(), d.d_tgt_depth.data()}};
  if (cfg.uses_sigma()) all.push_back({"tgt_sigma", d.tgt_sigma.data(), d.tgt_sigma.size(), d.d_tgt_sigma.data()});
  for (size_t k = 0; k < d.ref_img.size(); ++k) {
    const std::string s = std::to_string(k);
    all.push_back({"ref_depth_" + s, d.ref_depth[k].data(), d.ref_depth[k].size(), d.d_ref_depth[k].data()});
    if (cfg.uses_sigma()) all.push_back({"ref_sigma_" + s, d.ref_sigma[k].data(), d.ref_sigma[k].size(), d.d_ref_sigma[k].data()});
    all.push_back({"pose_" + s, d.pose[k].data(), d.pose[k].size(), d.d_pose[k].data()});
    all.push_back({"pose_inv_" + s, d.pose_inv[k].data(), d.pose_inv[k].size(), d.d_pose_inv[k].data()});
  }
  size_t checked = 0;
  for (const Input& in : all) {
    if (!names.empty() && std::find(names.begin(), names.end(), in.name) == names.end()) continue;
    testing::GradCheckOptions opts;
    opts.tolerance = 1e-4;
    opts.step = in.name.rfind("pose", 0) == 0 ? 1e-7 : 1e-5;
    auto r = testing::check_gradient(label + " d total/d " + in.name, in.x, in.n, in.grad, total, opts);
    INFO(r.str());
    CHECK(r.ok);
    ++checked;
  }
  CHECK(checked == (names.empty() ? all.size() : names.size()));
}

void check_preset(const std::string& preset, uint64_t seed) {
  LossConfig cfg = LossConfig::preset_config(preset);
  cfg.masked_mean.rule = MaskedMeanRule::plain;  // small inputs would fall below 5 % / 10000
  auto d = fixtures::random_inputs(seed, 2, 9, 11);
  Objective<double> objective(cfg);
  const LossValues base = objective.forward(d.inputs());
  REQUIRE(std::isfinite(base.total));
  double outside = 0;
  for (const auto& t : base.terms) {
    REQUIRE(t.stats.photo_mean.taken);
    outside += 2 * 9 * 11 - t.stats.valid_inbounds;
  }
  REQUIRE(outside > 10);  // some pixels project outside the image
  check_objective(preset, cfg, d);
}
}  // namespace

TEST_CASE("objective gradient: coprou-official", "[objective][gradcheck]") { check_preset("coprou-official", 21); }
TEST_CASE("objective gradient: coprou-paper", "[objective][gradcheck]") { check_preset("coprou-paper", 22); }
TEST_CASE("objective gradient: single-uncertainty", "[objective][gradcheck]") { check_preset("single-uncertainty", 23); }
TEST_CASE("objective gradient: sc-depth", "[objective][gradcheck]") { check_preset("sc-depth", 24); }

TEST_CASE("objective gradient: the constant self-discovered mask and no SSIM", "[objective][gradcheck]") {
  // Not a preset: the CoProU code's with_mask switch, and with_ssim off, checked on their own.
  LossConfig cfg = LossConfig::preset_config("coprou-official");
  cfg.set("self_mask", "constant");
  cfg.set("with_ssim", "off");
  cfg.masked_mean.rule = MaskedMeanRule::plain;
  auto d = fixtures::random_inputs(25, 1, 8, 10);
  check_objective("with_mask", cfg, d, {"tgt_depth", "ref_sigma_1"});
}

TEST_CASE("the stop-gradient is real: unfrozen finite differences differ", "[objective]") {
  // The released gradient treats (1 − σ_eff) as a constant, so it is *not* the derivative of
  // the total; a check that did not freeze the weight must see the difference.
  auto d = fixtures::random_inputs(21, 2, 9, 11);
  LossConfig cfg = LossConfig::preset_config("coprou-official");
  cfg.masked_mean.rule = MaskedMeanRule::plain;
  Objective<double> objective(cfg);
  objective.forward(d.inputs());
  auto g = d.zero_grads(true);
  objective.backward(g);
  auto total = [&] { return objective.forward(d.inputs()).total; };
  auto r = testing::check_gradient("unfrozen d/d tgt_sigma", d.tgt_sigma.data(), d.tgt_sigma.size(), d.d_tgt_sigma.data(), total);
  CHECK_FALSE(r.ok);
}

TEST_CASE("backward accumulates into the given gradients", "[objective]") {
  auto d = fixtures::random_inputs(30, 1, 8, 10);
  Objective<double> objective(LossConfig::preset_config("coprou-official"));
  objective.forward(d.inputs());
  auto g = d.zero_grads(true);
  objective.backward(g);
  const Tensor4<double> once = d.d_tgt_depth;
  objective.backward(g);
  for (Index i = 0; i < once.size(); ++i) CHECK(d.d_tgt_depth.data()[i] == Approx(2 * once.data()[i]));
}

TEST_CASE("float and double objectives agree", "[objective]") {
  auto d = fixtures::random_inputs(31, 2, 9, 11);
  Objective<double> od(LossConfig::preset_config("coprou-paper"));
  const double total = od.forward(d.inputs()).total;
  const fixtures::ObjectiveData<float> f = fixtures::cast_inputs<float>(d);
  Objective<float> of(LossConfig::preset_config("coprou-paper"));
  CHECK(of.forward(f.inputs()).total == Approx(total).epsilon(1e-4));
}

TEST_CASE("objective errors name the offending tensor", "[objective][errors]") {
  auto d = fixtures::random_inputs(40, 1, 8, 10);
  Objective<double> objective(LossConfig::preset_config("coprou-official"));
  d.ref_depth[1].resize(1, 1, 8, 9);
  CHECK_THROWS_WITH(objective.forward(d.inputs()), Catch::Contains("ref_depth_1") && Catch::Contains("[1,1,8,10]"));
  auto d2 = fixtures::random_inputs(41, 1, 8, 10);
  auto in = d2.inputs();
  in.tgt_sigma = nullptr;
  CHECK_THROWS_WITH(objective.forward(in), Catch::Contains("tgt_sigma"));
  Objective<double> sc(LossConfig::preset_config("sc-depth"));
  CHECK_NOTHROW(sc.forward(in));  // sc-depth needs no uncertainty
}

TEST_CASE("presets and switches", "[config][errors]") {
  for (const auto& name : LossConfig::preset_names()) CHECK(LossConfig::preset_config(name).preset == name);
  const LossConfig paper = LossConfig::preset_config("coprou-paper");
  CHECK(paper.warp.sampling == Sampling::exact);
  CHECK(paper.w_geo == 0.5);
  const LossConfig sc = LossConfig::preset_config("sc-depth");
  CHECK(sc.self_mask == SelfMask::with_gradient);
  CHECK(sc.clamp_l1);
  CHECK(sc.masked_mean.rule == MaskedMeanRule::count);
  CHECK_THROWS_WITH(LossConfig::preset_config("monodepth"), Catch::Contains("monodepth"));
  LossConfig c;
  for (const auto& key : LossConfig::option_names()) CHECK_THROWS_WITH(c.set(key, "not-a-value"), Catch::Contains("'not-a-value'"));
  c.set("w_geo", "0.25");
  CHECK(c.w_geo == 0.25);
  CHECK_THROWS_WITH(c.set("w_sky", "1"), Catch::Contains("w_sky"));
}

TEST_CASE("pyramid: 2x2 area means, their adjoint, and pixel-centre-exact intrinsics", "[pyramid][gradcheck]") {
  Tensor4<double> x = random_tensor(50, 2, 3, 6, 9, -1, 1), y;
  area_downsample2_forward(x, y);
  REQUIRE(y.dimension(2) == 3);
  REQUIRE(y.dimension(3) == 4);  // the odd last column is dropped
  CHECK(y(1, 2, 1, 3) == Approx((x(1, 2, 2, 6) + x(1, 2, 2, 7) + x(1, 2, 3, 6) + x(1, 2, 3, 7)) / 4));
  auto f = [&](double* o) {
    area_downsample2_forward(x, y);
    std::copy(y.data(), y.data() + y.size(), o);
  };
  REQUIRE_GRAD_OK(check_map_op("area downsample", x, 2 * 3 * 3 * 4, f, [&](const double* w, Tensor4<double>& g) {
    Tensor4<double> d(2, 3, 3, 4);
    std::copy(w, w + d.size(), d.data());
    area_downsample2_backward(d, g);
  }));
  // A 3-D point seen at fine pixel u is seen at coarse pixel (u − ½)/2.
  Tensor3<double> K(1, 3, 3), Kc;
  K.setValues({{{100.0, 0.0, 61.3}, {0.0, 90.0, 40.7}, {0.0, 0.0, 1.0}}});
  pyramid_intrinsics(K, Kc);
  const Vec3<double> X(0.7, -0.3, 5.0);
  const double u = (K(0, 0, 0) * X.x() + K(0, 0, 2) * X.z()) / X.z();
  const double uc = (Kc(0, 0, 0) * X.x() + Kc(0, 0, 2) * X.z()) / X.z();
  CHECK(uc == Approx((u - 0.5) / 2));
  Tensor4<double> tiny(1, 1, 3, 3);
  CHECK_THROWS_WITH(area_downsample2_forward(tiny, y), Catch::Contains("too small"));
}

TEST_CASE("objective gradient with a 3-level pyramid (coprou-official)", "[objective][pyramid][gradcheck]") {
  LossConfig cfg = LossConfig::preset_config("coprou-official");
  cfg.masked_mean.rule = MaskedMeanRule::plain;
  auto d = fixtures::random_inputs(60, 1, 16, 20);
  Objective<double> single(cfg);
  const double total1 = single.forward(d.inputs()).total;
  cfg.set("scales", "3");
  Objective<double> objective(cfg);
  const LossValues v = objective.forward(d.inputs());
  CHECK(v.total != Approx(total1));  // the coarse levels contribute
  check_objective("pyramid", cfg, d, {"tgt_depth", "ref_sigma_0", "pose_1"});
}

TEST_CASE("phase times: every phase timed, over every level, and the results unchanged", "[objective][timing]") {
  for (int scales : {1, 2}) {
    INFO("scales " << scales);
    LossConfig cfg = LossConfig::preset_config("coprou-official");
    cfg.scales = scales;
    auto d = fixtures::random_inputs(61, 2, 12, 14);
    Objective<double> plain(cfg), timed(cfg);
    ObjectivePhaseTimes times;
    timed.set_phase_times(&times);
    const LossValues a = plain.forward(d.inputs());
    auto ga = d.zero_grads(true);
    plain.backward(ga);
    const std::vector<double> plain_grad(d.d_tgt_depth.data(), d.d_tgt_depth.data() + d.d_tgt_depth.size());
    const double plain_pose = d.d_pose[1](0, 4);
    const auto t0 = std::chrono::steady_clock::now();
    const LossValues b = timed.forward(d.inputs());
    auto gb = d.zero_grads(true);
    timed.backward(gb);
    const double wall = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    CHECK(b.total == a.total);  // timing changes nothing
    CHECK(std::equal(plain_grad.begin(), plain_grad.end(), d.d_tgt_depth.data()));
    CHECK(d.d_pose[1](0, 4) == plain_pose);
    const double phases[] = {times.terms_forward, times.smoothness_forward, times.terms_backward, times.gradient_sum,
                             times.smoothness_backward};
    double sum = 0;
    for (double p : phases) {
      CHECK(p > 0);
      sum += p;
    }
    CHECK(sum <= wall);
    // a second forward adds to the same struct; without one, nothing is timed
    const double before = times.terms_forward;
    timed.forward(d.inputs());
    CHECK(times.terms_forward > before);
    timed.set_phase_times(nullptr);
    const double held = times.terms_forward;
    timed.forward(d.inputs());
    CHECK(times.terms_forward == held);
  }
}

namespace {
// A user term for the extension point: on each pair, the mean of the depth the pair warps with
// (D_t for t ← k, D_k for k ← t) plus the number of the pair, so the wiring of every pair shows.
struct MeanDepthTerm : ObjectiveTerm<double> {
  std::vector<size_t> seen;
  std::string name() const override { return "mean_depth"; }
  double forward(const PairView<double>& p) override {
    seen.push_back(p.index);
    CHECK(p.forward == (p.index % 2 == 0));
    CHECK(p.ref == int(p.index / 2));
    CHECK(p.term->warped_img.size() == p.inputs->tgt_img->size());  // the built-in forward ran
    const Tensor4<double>& D = *p.inputs->tgt_depth;
    double s = 0;
    for (Index i = 0; i < D.size(); ++i) s += D.data()[i];
    return s / double(D.size()) + double(p.index);
  }
  void backward(const PairView<double>& p, double d_value, const PairwiseGrads<double>& g) override {
    if (!g.tgt_depth) return;
    for (Index i = 0; i < g.tgt_depth->size(); ++i) g.tgt_depth->data()[i] += d_value / double(g.tgt_depth->size());
    (void)p;
  }
};
}  // namespace

TEST_CASE("a user term joins the objective: value, pair wiring and gradient", "[objective][custom]") {
  for (int scales : {1, 2}) {
    INFO("scales " << scales);
    auto d = fixtures::random_inputs(7, 1, 10, 12);
    LossConfig cfg = LossConfig::preset_config("coprou-official");
    cfg.scales = scales;
    // a user term makes the objective run op by op (the term reads that path's maps): the plain
    // objective too, so that the built-in values below compare exactly (the fused kernel sums in
    // another order: equal to ~1e-16, tests/test_loss_fused.cpp)
    cfg.fused = false;
    Objective<double> plain(cfg), joined(cfg);
    auto term = std::make_shared<MeanDepthTerm>();
    joined.add_term(term, 2.5);
    const LossValues a = plain.forward(d.inputs());
    const LossValues b = joined.forward(d.inputs());
    REQUIRE(b.custom.size() == 1);
    CHECK(b.custom[0].name == "mean_depth");
    CHECK(b.custom[0].weight == 2.5);
    CHECK(term->seen == std::vector<size_t>({0, 1, 2, 3}));  // full resolution only, in pair order
    auto mean = [](const Tensor4<double>& t) {
      double s = 0;
      for (Index i = 0; i < t.size(); ++i) s += t.data()[i];
      return s / double(t.size());
    };
    const double expected = mean(d.tgt_depth) + mean(d.ref_depth[0]) + 1 + mean(d.tgt_depth) + 2 + mean(d.ref_depth[1]) + 3;
    CHECK(b.custom[0].value == Approx(expected).epsilon(1e-14));
    CHECK(b.total == Approx(a.total + 2.5 * expected).epsilon(1e-14));
    CHECK(b.photometric == a.photometric);

    auto ga = d.zero_grads(true);
    plain.backward(ga);
    const std::vector<double> plain_tgt(d.d_tgt_depth.data(), d.d_tgt_depth.data() + d.d_tgt_depth.size());
    const std::vector<double> plain_ref(d.d_ref_depth[1].data(), d.d_ref_depth[1].data() + d.d_ref_depth[1].size());
    auto gb = d.zero_grads(true);
    joined.backward(gb);
    const double n = double(d.tgt_depth.size());
    // D_t is the warping depth of both forward pairs, D_k of pair k's backward pair
    for (Index i = 0; i < d.d_tgt_depth.size(); ++i)
      CHECK(d.d_tgt_depth.data()[i] == Approx(plain_tgt[size_t(i)] + 2 * 2.5 / n).epsilon(1e-12));
    for (Index i = 0; i < d.d_ref_depth[1].size(); ++i)
      CHECK(d.d_ref_depth[1].data()[i] == Approx(plain_ref[size_t(i)] + 2.5 / n).epsilon(1e-12));
  }
}

TEST_CASE("the geometry weight: 1 − σ_eff held constant, and the weighted map's backward", "[geometry][gradcheck]") {
  Tensor4<double> diff(2, 1, 3, 4), sigma_eff(2, 1, 3, 4), w, g;
  Rng rng(5);
  for (Index i = 0; i < diff.size(); ++i) {
    diff.data()[i] = rng.uniform(0.0, 1.0);
    sigma_eff.data()[i] = rng.uniform(0.1, 0.9);
  }
  geometry_weight_forward(&sigma_eff, diff, w);
  for (Index i = 0; i < w.size(); ++i) CHECK(w.data()[i] == 1.0 - sigma_eff.data()[i]);
  Tensor4<double> ones;
  geometry_weight_forward<double>(nullptr, diff, ones);
  for (Index i = 0; i < ones.size(); ++i) CHECK(ones.data()[i] == 1.0);
  const auto r = testing::check_vjp(
      "weighted geometry d/d diff", diff.data(), diff.size(), diff.size(),
      [&](double* y) {
        weighted_geometry_forward(diff, w, g);
        std::copy(g.data(), g.data() + g.size(), y);
      },
      [&](const double* cot, double* grad) {
        Tensor4<double> d_g(dims_of(diff)), d_diff(dims_of(diff));
        std::copy(cot, cot + d_g.size(), d_g.data());
        d_diff.setZero();
        weighted_geometry_backward(w, d_g, d_diff);
        std::copy(d_diff.data(), d_diff.data() + d_diff.size(), grad);
      });
  INFO(r.str());
  CHECK(r.ok);
}
