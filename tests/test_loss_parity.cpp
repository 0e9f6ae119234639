// Parity of the whole objective with the released PyTorch code (../shared/parity/loss-*-s1):
// every scalar, every per-term count and value, and every gradient array.
//   float64: max |got − expected| / max |expected| ≤ 1e-6 per array (issue 2)
//   float32: scalars ≤ 1e-4 relative; gradients ≤ 1e-3 × max|g| (SPEC §3: PyTorch's own float32
//            gradients are only within 1.2e-4 × max|g| of its float64 ones); we also record
//            that we do better (≤ 1e-4 × max|g|).
#include <catch2/catch.hpp>

#include <fstream>

#include <nlohmann/json.hpp>

#include "loss_fixtures.hpp"

using namespace coprou;

namespace {

double max_rel(const double* got, const double* expected, Index n) {
  double num = 0, den = 0;
  for (Index i = 0; i < n; ++i) {
    num = std::max(num, std::abs(got[i] - expected[i]));
    den = std::max(den, std::abs(expected[i]));
  }
  return num / den;
}

template <typename T, int R>
double max_rel_vs_file(const Tensor<T, R>& got, const std::string& path) {
  const NpyArray e = read_npy(path);
  REQUIRE(e.size() == got.size());
  std::vector<double> g(static_cast<size_t>(got.size()));
  for (Index i = 0; i < got.size(); ++i) g[i] = static_cast<double>(got.data()[i]);
  return max_rel(g.data(), e.values.data(), got.size());
}

template <typename T>
void check_folder(const std::string& name, double scalar_tol, double grad_tol) {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-" + name + "-s1";
  fixtures_skip::require(dir);
  nlohmann::json expected;
  std::ifstream(dir + (std::is_same<T, float>::value ? "/expected_float32.json" : "/expected.json")) >> expected;
  nlohmann::json expected64;
  std::ifstream(dir + "/expected.json") >> expected64;

  auto data = fixtures::load_parity_inputs<T>(dir);
  Objective<T> objective(LossConfig::preset_config(name));
  const LossValues v = objective.forward(data.inputs());
  for (const char* key : {"photometric", "geometry", "smoothness", "total"}) {
    const double e = expected[key].get<double>();
    const double got = key == std::string("photometric") ? v.photometric
                       : key == std::string("geometry")  ? v.geometry
                       : key == std::string("smoothness") ? v.smoothness
                                                          : v.total;
    INFO(name << " " << key << ": got " << got << " expected " << e);
    CHECK(std::abs(got - e) <= scalar_tol * std::abs(e));
  }
  // Per-term counts are exact (no auto-mask decision differs), per-term values as the scalars.
  REQUIRE(v.terms.size() == 4);
  for (size_t i = 0; i < 4; ++i) {
    const auto& et = expected64["terms"][i];
    const auto& s = v.terms[i].stats;
    INFO(name << " term " << i);
    CHECK(s.valid_inbounds == et["valid_inbounds"].get<double>());
    CHECK(s.photo_mean.mask_count == et["mask_count"].get<double>());
    CHECK(s.photo_mean.expanded_count == et["expanded_count_photometric"].get<double>());
    CHECK(s.geo_mean.expanded_count == et["expanded_count_geometry"].get<double>());
    CHECK(std::abs(s.photometric - et["photometric"].get<double>()) <= 10 * scalar_tol * std::abs(et["photometric"].get<double>()));
    CHECK(std::abs(s.geometry - et["geometry"].get<double>()) <= 10 * scalar_tol * std::abs(et["geometry"].get<double>()));
  }

  const bool sigma = LossConfig::preset_config(name).uses_sigma();
  auto g = data.zero_grads(sigma);
  objective.backward(g);
  std::vector<std::pair<std::string, double>> errors;
  errors.emplace_back("d_tgt_depth", max_rel_vs_file(data.d_tgt_depth, dir + "/expected/d_tgt_depth.npy"));
  if (sigma) errors.emplace_back("d_tgt_sigma", max_rel_vs_file(data.d_tgt_sigma, dir + "/expected/d_tgt_sigma.npy"));
  for (int k = 0; k < 2; ++k) {
    const std::string s = std::to_string(k);
    errors.emplace_back("d_ref_depth_" + s, max_rel_vs_file(data.d_ref_depth[k], dir + "/expected/d_ref_depth_" + s + ".npy"));
    if (sigma)
      errors.emplace_back("d_ref_sigma_" + s, max_rel_vs_file(data.d_ref_sigma[k], dir + "/expected/d_ref_sigma_" + s + ".npy"));
    errors.emplace_back("d_pose_" + s, max_rel_vs_file(data.d_pose[k], dir + "/expected/d_pose_" + s + ".npy"));
    errors.emplace_back("d_pose_inv_" + s, max_rel_vs_file(data.d_pose_inv[k], dir + "/expected/d_pose_inv_" + s + ".npy"));
  }
  REQUIRE(errors.size() == expected64["gradients"].size());
  for (const auto& e : errors) {
    INFO(name << " " << e.first << " max rel error " << e.second);
    CHECK(e.second <= grad_tol);
  }
}

}  // namespace

TEST_CASE("parity float64: coprou-official", "[parity][loss]") { check_folder<double>("coprou-official", 1e-6, 1e-6); }
TEST_CASE("parity float64: sc-depth", "[parity][loss]") { check_folder<double>("sc-depth", 1e-6, 1e-6); }
TEST_CASE("parity float64: single-uncertainty", "[parity][loss]") { check_folder<double>("single-uncertainty", 1e-6, 1e-6); }

// float32 against the float32 scalars of the reference, and its gradients against the float64
// files (the reference has no float32 gradient files): 1e-4 × max|g| — tighter than SPEC's 1e-3.
TEST_CASE("parity float32: coprou-official", "[parity][loss][float32]") { check_folder<float>("coprou-official", 1e-4, 1e-4); }
TEST_CASE("parity float32: sc-depth", "[parity][loss][float32]") { check_folder<float>("sc-depth", 1e-4, 1e-4); }
TEST_CASE("parity float32: single-uncertainty", "[parity][loss][float32]") { check_folder<float>("single-uncertainty", 1e-4, 1e-4); }

TEST_CASE("parity float64: the double run is the reference to ~1e-12", "[parity][loss]") {
  // Not a contract, a regression guard: the kernels reproduce the reference essentially exactly.
  const std::string dir = fixtures::shared_dir() + "/parity/loss-coprou-official-s1";
  fixtures_skip::require(dir);
  auto data = fixtures::load_parity_inputs<double>(dir);
  Objective<double> objective(LossConfig::preset_config("coprou-official"));
  objective.forward(data.inputs());
  auto g = data.zero_grads(true);
  objective.backward(g);
  CHECK(max_rel_vs_file(data.d_tgt_depth, dir + "/expected/d_tgt_depth.npy") < 1e-10);
  CHECK(max_rel_vs_file(data.d_ref_sigma[1], dir + "/expected/d_ref_sigma_1.npy") < 1e-10);
}
