// The fused pairwise kernel (loss/fused.hpp) against the op-by-op term it replaces
// (loss/pairwise.hpp, the oracle: gradient-checked in test_loss_ops, parity-checked against the
// released code in test_loss_parity). Double: every value and every gradient to 1e-10 under
// every preset and switch; float: within 1e-4 of double; thread count: identical bytes; the one
// pass of Objective::forward_backward against forward, then backward. Built twice:
// test_loss_fused (generic) and test_loss_fused_native (-march=native: the AVX-512 block path).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "coprou/core/parallel.hpp"
#include "coprou/core/rng.hpp"
#include "loss_fixtures.hpp"
#ifdef _OPENMP
#include <omp.h>
#endif

using namespace coprou;

namespace {

template <typename T>
struct Run {
  LossValues values;
  fixtures::ObjectiveData<T> data;
  bool all_fused = true;
};

/// forward + backward (d_total = 1.3, to see the scale pass through) with cfg.fused as given;
/// with `one_pass`, Objective::forward_backward instead.
template <typename T>
Run<T> run(LossConfig cfg, bool fused, const fixtures::ObjectiveData<double>& in, bool one_pass = false) {
  cfg.fused = fused;
  Run<T> r;
  r.data = fixtures::cast_inputs<T>(in);
  Objective<T> objective(cfg);
  auto g = r.data.zero_grads(cfg.uses_sigma());
  if (one_pass) {
    r.values = objective.forward_backward(r.data.inputs(), g, 1.3);
  } else {
    r.values = objective.forward(r.data.inputs());
    objective.backward(g, 1.3);
  }
  for (size_t i = 0; i < r.values.terms.size(); ++i) r.all_fused = r.all_fused && objective.term(i).fused();
  return r;
}

/// max|a − b| / max(max|b|, floor) over a tensor pair.
template <typename TA, typename TB>
double rel_diff(const TA& a, const TB& b, double floor = 1e-300) {
  REQUIRE(a.size() == b.size());
  double num = 0, den = floor;
  for (Index i = 0; i < a.size(); ++i) {
    num = std::max(num, std::abs(double(a.data()[i]) - double(b.data()[i])));
    den = std::max(den, std::abs(double(b.data()[i])));
  }
  return num / den;
}

template <typename T, typename U>
void compare(const Run<T>& got, const Run<U>& want, double value_tol, double grad_tol, bool with_sigma) {
  auto close = [&](const char* name, double a, double b) {
    INFO(name << ": got " << a << ", expected " << b);
    CHECK(std::abs(a - b) <= value_tol * std::max(1.0, std::abs(b)));
  };
  close("photometric", got.values.photometric, want.values.photometric);
  close("geometry", got.values.geometry, want.values.geometry);
  close("total", got.values.total, want.values.total);
  REQUIRE(got.values.terms.size() == want.values.terms.size());
  for (size_t t = 0; t < got.values.terms.size(); ++t) {
    const PairwiseStats &a = got.values.terms[t].stats, &b = want.values.terms[t].stats;
    INFO("term " << t);
    CHECK(a.photo_mean.taken == b.photo_mean.taken);
    CHECK(a.geo_mean.taken == b.geo_mean.taken);
    CHECK(a.photo_mean.mask_count == b.photo_mean.mask_count);
    CHECK(a.valid_inbounds == b.valid_inbounds);
    close("term photometric", a.photometric, b.photometric);
    close("term geometry", a.geometry, b.geometry);
  }
  auto grad = [&](const std::string& name, const auto& a, const auto& b) {
    const double d = rel_diff(a, b);
    INFO("d total / d " << name << ": max|Δ|/max|g| = " << d);
    CHECK(d <= grad_tol);
  };
  grad("tgt_depth", got.data.d_tgt_depth, want.data.d_tgt_depth);
  if (with_sigma) grad("tgt_sigma", got.data.d_tgt_sigma, want.data.d_tgt_sigma);
  for (size_t k = 0; k < got.data.d_pose.size(); ++k) {
    const std::string s = std::to_string(k);
    grad("ref_depth_" + s, got.data.d_ref_depth[k], want.data.d_ref_depth[k]);
    if (with_sigma) grad("ref_sigma_" + s, got.data.d_ref_sigma[k], want.data.d_ref_sigma[k]);
    grad("pose_" + s, got.data.d_pose[k], want.data.d_pose[k]);
    grad("pose_inv_" + s, got.data.d_pose_inv[k], want.data.d_pose_inv[k]);
  }
}

struct Case {
  std::string label;
  std::string preset;
  std::vector<std::pair<std::string, std::string>> set;
};

std::vector<Case> cases() {
  std::vector<Case> c;
  for (const auto& p : LossConfig::preset_names()) c.push_back({p, p, {{"masked_mean", "plain"}}});
  for (const auto& p : LossConfig::preset_names()) c.push_back({p + " (own mask rule)", p, {}});
  c.push_back({"constant self mask, no SSIM", "coprou-official", {{"self_mask", "constant"}, {"with_ssim", "off"}}});
  c.push_back({"self mask with gradient, L1 clamp", "coprou-paper", {{"self_mask", "with_gradient"}, {"clamp_l1", "on"}}});
  c.push_back({"no auto-mask, exact sampling", "coprou-official", {{"auto_mask", "off"}, {"sampling", "exact"}}});
  c.push_back({"sigma clamp and floor", "coprou-official", {{"sigma_eff_min", "0.5"}, {"masked_mean", "plain"}}});
  c.push_back({"single with floor", "single-uncertainty", {{"sigma_eff_min", "0.4"}, {"masked_mean", "plain"}}});
  c.push_back({"axis-angle, alpha, C1/C2", "coprou-official",
               {{"rotation", "axis_angle"}, {"alpha", "0.6"}, {"ssim_c1", "0.001"}, {"ssim_c2", "0.002"}}});
  c.push_back({"3-level pyramid", "coprou-official", {{"scales", "3"}, {"masked_mean", "plain"}}});
  return c;
}

LossConfig config_of(const Case& c) {
  LossConfig cfg = LossConfig::preset_config(c.preset);
  for (const auto& kv : c.set) cfg.set(kv.first, kv.second);
  return cfg;
}

}  // namespace

TEST_CASE("fused pairwise kernel == op-by-op terms in double, every preset and switch", "[objective][fused]") {
  struct Size {
    Index B, H, W;
    uint64_t seed;
  };
  // 3×2 and 2×3: reflection windows that overlap both borders; 16×24: the inner loops
  for (const Size& s : {Size{2, 9, 11, 41}, Size{1, 3, 2, 42}, Size{1, 2, 3, 43}, Size{2, 16, 24, 44}}) {
    const auto d = fixtures::random_inputs(s.seed, s.B, s.H, s.W);
    for (const Case& c : cases()) {
      LossConfig cfg = config_of(c);
      if (cfg.scales > 1 && (s.H < 8 || s.W < 8)) continue;
      INFO(c.label << ", " << s.B << "x" << s.H << "x" << s.W);
      const Run<double> ref = run<double>(cfg, false, d);
      const Run<double> got = run<double>(cfg, true, d);
      CHECK(got.all_fused);
      CHECK_FALSE(ref.all_fused);
      REQUIRE(std::isfinite(ref.values.total));
      compare(got, ref, 1e-12, 1e-10, cfg.uses_sigma());
    }
  }
}

TEST_CASE("forward_backward == forward then backward in double, every preset and switch", "[objective][fused]") {
  // One pass forms the gradients before the masked means' 1/count is known and scales them
  // after: the same values, gradients that differ by rounding only.
  for (const Index W : {Index(11), Index(24)}) {
    const auto d = fixtures::random_inputs(51, 2, 16, W);
    for (const Case& c : cases()) {
      const LossConfig cfg = config_of(c);
      INFO(c.label << ", width " << W);
      const Run<double> two = run<double>(cfg, true, d);
      const Run<double> one = run<double>(cfg, true, d, true);
      CHECK(one.all_fused);
      compare(one, two, 1e-15, 1e-13, cfg.uses_sigma());
      const Run<double> op = run<double>(cfg, false, d, true);  // fused off: forward, then backward
      CHECK_FALSE(op.all_fused);
      compare(op, two, 1e-12, 1e-10, cfg.uses_sigma());
    }
  }
}

TEST_CASE("forward_backward where one masked mean is taken and the other not", "[objective][fused]") {
  // The count rule compares C·count (photometric, C = 3) and count (geometry) with one
  // threshold: between the two, only the photometric mean is taken, and one pass cannot scale
  // both parts by one 1/count; it runs backward again. Checked against forward, backward.
  const auto d = fixtures::random_inputs(52, 1, 12, 16);
  LossConfig cfg = LossConfig::preset_config("coprou-official");
  cfg.masked_mean.rule = MaskedMeanRule::plain;
  const Run<double> plain = run<double>(cfg, true, d);
  const double count = plain.values.terms[0].stats.photo_mean.mask_count;
  REQUIRE(count > 2);
  cfg.masked_mean.rule = MaskedMeanRule::count;
  cfg.masked_mean.count_threshold = 2 * count;
  const Run<double> two = run<double>(cfg, true, d);
  const Run<double> one = run<double>(cfg, true, d, true);
  CHECK(two.values.terms[0].stats.photo_mean.taken);
  CHECK_FALSE(two.values.terms[0].stats.geo_mean.taken);
  CHECK(one.all_fused);
  compare(one, two, 1e-15, 1e-13, true);
  cfg.masked_mean.count_threshold = 4 * count;  // neither taken: only the smoothness has a gradient
  const Run<double> two_none = run<double>(cfg, true, d);
  const Run<double> one_none = run<double>(cfg, true, d, true);
  CHECK_FALSE(two_none.values.terms[0].stats.photo_mean.taken);
  compare(one_none, two_none, 1e-15, 1e-13, true);
  CHECK(rel_diff(one.data.d_tgt_depth, one_none.data.d_tgt_depth) > 1e-3);  // the photometric part is there
}

TEST_CASE("fused kernel in float: within 1e-4 of double", "[objective][fused]") {
  const auto d = fixtures::random_inputs(45, 2, 16, 24);
  for (const char* preset : {"coprou-official", "sc-depth"}) {
    LossConfig cfg = LossConfig::preset_config(preset);
    cfg.masked_mean.rule = MaskedMeanRule::plain;
    const Run<double> ref = run<double>(cfg, false, d);
    for (const bool one_pass : {false, true}) {
      INFO(preset << (one_pass ? ", forward_backward" : ""));
      const Run<float> got = run<float>(cfg, true, d, one_pass);
      CHECK(got.all_fused);
      compare(got, ref, 1e-4, 1e-4, cfg.uses_sigma());
    }
  }
}

TEST_CASE("fused kernel in float on smooth warps (the AVX-512 blocks where built): within 1e-4 of op-by-op float",
          "[objective][fused]") {
  // 96 columns: six blocks of 16 a row, most of whose cells lie in one or two rows of the
  // reference. The oracle is the op-by-op term in float: at this size float and double decide a
  // few pixels differently (a gradient differs by 9 % of its largest value there), the two float
  // paths decide them alike and differ by float rounding (≤ 9e-5 of a gradient's largest value,
  // in the generic and the AVX-512 build alike).
  const auto d = fixtures::random_inputs(48, 2, 40, 96);
  for (const char* preset : {"coprou-official", "sc-depth"})
    for (const char* sampling : {"official", "exact"}) {
      LossConfig cfg = LossConfig::preset_config(preset);
      cfg.masked_mean.rule = MaskedMeanRule::plain;
      cfg.set("sampling", sampling);
      const Run<float> ref = run<float>(cfg, false, d);
      for (const bool one_pass : {false, true}) {
        INFO(preset << ", " << sampling << " sampling" << (one_pass ? ", forward_backward" : ""));
        const Run<float> got = run<float>(cfg, true, d, one_pass);
        CHECK(got.all_fused);
        compare(got, ref, 1e-5, 1e-4, cfg.uses_sigma());
      }
    }
}

#if COPROU_FUSED_BLOCKS
TEST_CASE("AVX-512 blocks: the plan's rule, and permuted taps equal to the plane's values", "[objective][fused]") {
  const Index H = 9, W = 70;  // blocks at 0, 16, 32, 48; columns 64..69 are the scalar tail
  std::vector<float> plane(static_cast<size_t>(H * W));  // exactly sized: no slack past the end
  for (size_t i = 0; i < plane.size(); ++i) plane[i] = 0.25f * float(i) + 1.0f;
  Rng rng(7);
  int fast[3] = {0, 0, 0};
  for (int trial = 0; trial < 4000; ++trial) {
    int32_t X0[64], Y0[64];
    // cells near the identity with random steps, rows in a band of 1–3, sometimes a lane off
    for (int k = 0; k < 4; ++k) {
      const int32_t bx = int32_t(rng.uniform(-2, W - 14)), by = int32_t(rng.uniform(-1, H - 1));
      const double step = rng.uniform(0.0, 2.2), band = rng.uniform(0, 2.6);
      for (int j = 0; j < 16; ++j) {
        X0[16 * k + j] = bx + int32_t(step * j);
        Y0[16 * k + j] = by + int32_t(band * rng.uniform());
      }
      if (rng.uniform() < 0.1) X0[16 * k + int(rng.uniform(0, 15.99))] = -2;  // an invalid pixel
    }
    int32_t plan[12];
    detail::plan_blocks(X0, Y0, W, H, plan);
    for (int k = 0; k < 4; ++k) {
      const int32_t *x = X0 + 16 * k, *y = Y0 + 16 * k;
      const int32_t xmin = *std::min_element(x, x + 16), xmax = *std::max_element(x, x + 16);
      const int32_t ymin = *std::min_element(y, y + 16), ymax = *std::max_element(y, y + 16);
      const bool inside = xmin >= 0 && ymin >= 0 && xmax + 1 <= W - 1 && ymax + 1 <= H - 1;
      const int want = inside && xmax - xmin <= 30 && ymax - ymin <= 1 ? 1 + (ymax - ymin) : 0;
      INFO("trial " << trial << ", block " << k << ": x " << xmin << ".." << xmax << ", y " << ymin << ".." << ymax);
      REQUIRE(plan[3 * k + 2] == want);
      ++fast[want];
      if (want == 0) continue;
      const detail::Taps16 t = detail::block_taps(plane.data(), W, x, y, plan + 3 * k);
      alignas(64) float v[4][16];
      _mm512_store_ps(v[0], t.v00);
      _mm512_store_ps(v[1], t.v01);
      _mm512_store_ps(v[2], t.v10);
      _mm512_store_ps(v[3], t.v11);
      for (int j = 0; j < 16; ++j) {
        const float* p = plane.data() + y[j] * W + x[j];
        CHECK(v[0][j] == p[0]);
        CHECK(v[1][j] == p[1]);
        CHECK(v[2][j] == p[W]);
        CHECK(v[3][j] == p[W + 1]);
      }
    }
  }
  // every kind of block occurred, right and bottom borders included
  CHECK(fast[0] > 100);
  CHECK(fast[1] > 100);
  CHECK(fast[2] > 100);
}
#endif

#ifdef _OPENMP
TEST_CASE("fused kernel: the same bytes with 1 and 2 threads, in two passes and in one",
          "[objective][fused][threads]") {
  const auto d = fixtures::random_inputs(46, 2, 20, 28);
  const LossConfig cfg = LossConfig::preset_config("coprou-official");
  auto bytes = [&](int threads, bool one_pass) {
    const int saved = omp_get_max_threads();
    omp_set_num_threads(threads);
    Run<float> r = run<float>(cfg, true, d, one_pass);
    omp_set_num_threads(saved);
    std::vector<float> all;
    auto put = [&](const Tensor4<float>& t) { all.insert(all.end(), t.data(), t.data() + t.size()); };
    put(r.data.d_tgt_depth);
    put(r.data.d_tgt_sigma);
    for (size_t k = 0; k < 2; ++k) {
      put(r.data.d_ref_depth[k]);
      put(r.data.d_ref_sigma[k]);
      all.insert(all.end(), r.data.d_pose[k].data(), r.data.d_pose[k].data() + 6 * r.data.d_pose[k].dimension(0));
    }
    all.push_back(static_cast<float>(r.values.total));
    return all;
  };
  for (const bool one_pass : {false, true}) {
    INFO((one_pass ? "forward_backward" : "forward, backward"));
    const auto one = bytes(1, one_pass), two = bytes(2, one_pass);
    REQUIRE(one.size() == two.size());
    CHECK(std::memcmp(one.data(), two.data(), one.size() * sizeof(float)) == 0);
  }
}
#endif

TEST_CASE("a user term keeps the op-by-op path (it reads the term's maps)", "[objective][fused]") {
  struct Probe : ObjectiveTerm<double> {
    std::string name() const override { return "probe"; }
    double forward(const PairView<double>& p) override { return p.term->sigma_eff.size() > 0 ? 1.0 : 0.0; }
    void backward(const PairView<double>&, double, const PairwiseGrads<double>&) override {}
  };
  const auto d = fixtures::random_inputs(47, 1, 8, 10);
  Objective<double> objective(LossConfig::preset_config("coprou-official"));
  objective.add_term(std::make_shared<Probe>());
  const LossValues v = objective.forward(d.inputs());
  CHECK_FALSE(objective.term(0).fused());
  REQUIRE(v.custom.size() == 1);
  CHECK(v.custom[0].value == 4.0);  // every pair saw its σ_eff map
  auto data = fixtures::cast_inputs<double>(d);
  auto g = data.zero_grads(true);
  const LossValues w = objective.forward_backward(d.inputs(), g);  // forward, then backward
  CHECK_FALSE(objective.term(0).fused());
  REQUIRE(w.custom.size() == 1);
  CHECK(w.custom[0].value == 4.0);
}

#ifdef COPROU_FP_CONTRACT_OFF
// The project builds with -ffp-contract=off (CMakeLists.txt): a·b + c rounds twice, as written,
// so a result's bits do not depend on what the compiler inlines. Meaningful in the -march=native
// twin, where FMA exists: contracted, (1 + 2⁻¹²)² − (1 + 2⁻¹¹) is 2⁻²⁴; rounded twice, 0.
TEST_CASE("the build rounds a*b + c twice: no contraction into FMAs") {
  volatile float a = 1.0f + 1.0f / 4096, c = -(1.0f + 1.0f / 2048);
  const float x = a, y = a, z = c;
  const float r = x * y + z;
  CHECK(r == 0.0f);
}
#endif
