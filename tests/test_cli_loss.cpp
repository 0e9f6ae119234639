// `coprou loss` end to end: the JSON it prints and the gradient files it writes against the
// reference folders, and one-line errors with a non-zero exit and no output for bad inputs.
#include <catch2/catch.hpp>

#include <array>
#include <cstdio>
#include <fstream>
#include <string>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "loss_fixtures.hpp"

namespace {

struct Run {
  int status;
  std::string out, err;
};

std::string scratch(const std::string& name) {
  const std::string dir = std::string(COPROU_BINARY_DIR) + "/test_cli_loss." + std::to_string(getpid()) + "/" + name;
  std::system(("rm -rf '" + dir + "' && mkdir -p '" + dir + "'").c_str());
  return dir;
}

Run run(const std::string& args) {
  const std::string base = std::string(COPROU_BINARY_DIR) + "/test_cli_loss." + std::to_string(getpid());
  std::system(("mkdir -p '" + base + "'").c_str());
  const std::string cmd = std::string(COPROU_BINARY_DIR) + "/bin/coprou " + args + " >'" + base + "/stdout' 2>'" + base + "/stderr'";
  const int rc = std::system(cmd.c_str());
  auto slurp = [](const std::string& p) {
    std::ifstream in(p);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  return Run{WEXITSTATUS(rc), slurp(base + "/stdout"), slurp(base + "/stderr")};
}

int count_lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

}  // namespace

TEST_CASE("coprou loss reproduces the reference scalars and gradients", "[cli][parity]") {
  for (const std::string preset : {"coprou-official", "sc-depth"})
    fixtures_skip::require(fixtures::shared_dir() + "/parity/loss-" + preset + "-s1");
  for (const std::string preset : {"coprou-official", "sc-depth"}) {
    const std::string dir = fixtures::shared_dir() + "/parity/loss-" + preset + "-s1";
    const std::string out = scratch(preset);
    const Run r = run("loss --preset " + preset + " --inputs " + dir + "/inputs --out " + out);
    INFO(r.err);
    REQUIRE(r.status == 0);
    const auto got = nlohmann::json::parse(r.out);
    nlohmann::json expected;
    std::ifstream(dir + "/expected.json") >> expected;
    for (const char* key : {"photometric", "geometry", "smoothness", "total"})
      CHECK(std::abs(got[key].get<double>() - expected[key].get<double>()) <= 1e-6 * std::abs(expected[key].get<double>()));
    for (const auto& name : expected["gradients"]) {
      const auto e = coprou::read_npy(dir + "/expected/" + name.get<std::string>() + ".npy");
      const auto g = coprou::read_npy(out + "/" + name.get<std::string>() + ".npy");
      REQUIRE(g.shape == e.shape);
      REQUIRE_FALSE(g.was_float32);
      double num = 0, den = 0;
      for (size_t i = 0; i < e.values.size(); ++i) {
        num = std::max(num, std::abs(g.values[i] - e.values[i]));
        den = std::max(den, std::abs(e.values[i]));
      }
      INFO(name << " " << num / den);
      CHECK(num / den <= 1e-6);
    }
    // sc-depth ignores the uncertainty: no sigma gradients are written.
    CHECK(fixtures::exists(out + "/d_tgt_sigma.npy") == (preset != "sc-depth"));
  }
}

TEST_CASE("coprou loss --terms reports each pairwise term as the reference does", "[cli][parity]") {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-sc-depth-s1";
  fixtures_skip::require(dir);
  const Run r = run("loss --preset sc-depth --terms --inputs " + dir + "/inputs");
  REQUIRE(r.status == 0);
  const auto got = nlohmann::json::parse(r.out);
  nlohmann::json expected;
  std::ifstream(dir + "/expected.json") >> expected;
  REQUIRE(got["terms"].size() == 4);
  for (size_t i = 0; i < 4; ++i) {
    const auto &g = got["terms"][i], &e = expected["terms"][i];
    CHECK(g["direction"] == e["direction"]);
    CHECK(g["mask_count"].get<double>() == e["mask_count"].get<double>());
    CHECK(g["valid_inbounds"].get<double>() == e["valid_inbounds"].get<double>());
    CHECK(g["photometric"].get<double>() == Approx(e["photometric"].get<double>()).epsilon(1e-9));
  }
  CHECK(got["smoothness_terms"][1].get<double>() == Approx(expected["smoothness_terms"]["ref_0"].get<double>()).epsilon(1e-9));
}

TEST_CASE("coprou loss --dtype float32 writes float32 gradients", "[cli][parity]") {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-coprou-official-s1";
  fixtures_skip::require(dir);
  const std::string out = scratch("f32");
  const Run r = run("loss --preset coprou-official --dtype float32 --inputs " + dir + "/inputs --out " + out);
  REQUIRE(r.status == 0);
  nlohmann::json expected;
  std::ifstream(dir + "/expected_float32.json") >> expected;
  const auto got = nlohmann::json::parse(r.out);
  CHECK(std::abs(got["total"].get<double>() - expected["total"].get<double>()) <= 1e-4 * std::abs(expected["total"].get<double>()));
  CHECK(coprou::read_npy(out + "/d_pose_0.npy").was_float32);
}

TEST_CASE("coprou loss errors are one line, exit non-zero, and write nothing", "[cli][errors]") {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-coprou-official-s1";
  fixtures_skip::require(dir);
  // An input folder with one malformed and one missing file.
  const std::string bad = scratch("bad_inputs");
  std::system(("cp " + dir + "/inputs/*.npy '" + bad + "/'").c_str());
  std::ofstream(bad + "/tgt_depth.npy") << "not a numpy file";
  const std::string out = scratch("bad_out");
  Run r = run("loss --preset coprou-official --inputs " + bad + " --out " + out);
  CHECK(r.status != 0);
  CHECK(count_lines(r.err) == 1);
  CHECK(r.err.find("coprou: error: ") == 0);
  CHECK(r.err.find("tgt_depth.npy") != std::string::npos);
  CHECK(std::system(("test -z \"$(ls -A '" + out + "')\"").c_str()) == 0);  // nothing written

  std::system(("rm '" + bad + "/pose_inv_1.npy'").c_str());
  std::system(("cp " + dir + "/inputs/tgt_depth.npy '" + bad + "/'").c_str());
  r = run("loss --preset coprou-official --inputs " + bad);
  CHECK(r.status != 0);
  CHECK(r.err.find("pose_inv_1.npy") != std::string::npos);
  CHECK(count_lines(r.err) == 1);

  // A well-formed file with values the objective cannot take.
  std::system(("cp " + dir + "/inputs/pose_inv_1.npy '" + bad + "/'").c_str());
  std::vector<double> d(2 * 80 * 128, 5.0);
  d[17] = -1.0;
  coprou::write_npy(bad + "/tgt_depth.npy", d.data(), {2, 1, 80, 128});
  r = run("loss --preset sc-depth --inputs " + bad);
  CHECK(r.status != 0);
  CHECK(r.err.find("tgt_depth.npy: element 17 is -1, must be positive") != std::string::npos);
  d[17] = std::nan("");
  coprou::write_npy(bad + "/tgt_depth.npy", d.data(), {2, 1, 80, 128});
  r = run("loss --preset sc-depth --inputs " + bad);
  CHECK(r.err.find("element 17 is not finite") != std::string::npos);

  r = run("loss --preset nonsense --inputs " + dir + "/inputs");
  CHECK(r.status != 0);
  CHECK(r.err.find("nonsense") != std::string::npos);
  r = run("loss --preset sc-depth --inputs " + dir + "/inputs --dtype float16");
  CHECK(r.status != 0);
  CHECK(r.err.find("float16") != std::string::npos);
  r = run("loss --preset sc-depth --inputs /nonexistent/folder");
  CHECK(r.status != 0);
  CHECK(r.err.find("/nonexistent/folder") != std::string::npos);
  r = run("loss --inputs " + dir + "/inputs");
  CHECK(r.status != 0);
  CHECK(r.err.find("--preset") != std::string::npos);
  r = run("loss --preset sc-depth --inputs " + dir + "/inputs --bogus 1");
  CHECK(r.status != 0);
  CHECK(r.err.find("--bogus") != std::string::npos);
}

TEST_CASE("coprou loss --set overrides a switch, --help documents the command", "[cli]") {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-coprou-official-s1";
  fixtures_skip::require(dir);
  const Run plain = run("loss --preset coprou-official --inputs " + dir + "/inputs");
  const Run weighted = run("loss --preset coprou-official --set w_geo=0,w_smooth=0 --inputs " + dir + "/inputs");
  REQUIRE(plain.status == 0);
  REQUIRE(weighted.status == 0);
  const auto a = nlohmann::json::parse(plain.out), b = nlohmann::json::parse(weighted.out);
  CHECK(b["total"].get<double>() == Approx(b["photometric"].get<double>()));
  CHECK(a["photometric"].get<double>() == b["photometric"].get<double>());
  const Run help = run("loss --help");
  CHECK(help.status == 0);
  CHECK(help.out.find("--preset") != std::string::npos);
  const Run bad = run("loss --preset coprou-official --set sampling=cubic --inputs " + dir + "/inputs");
  CHECK(bad.status != 0);
  CHECK(bad.err.find("cubic") != std::string::npos);
}

TEST_CASE("coprou loss output does not depend on the thread count", "[cli][determinism]") {
  const std::string dir = fixtures::shared_dir() + "/parity/loss-coprou-official-s1";
  fixtures_skip::require(dir);
  const std::string one = scratch("threads1"), two = scratch("threads2");
  const Run a = run("loss --preset coprou-official --inputs " + dir + "/inputs --out " + one);
  const std::string cmd2 = "OMP_NUM_THREADS=1 " + std::string(COPROU_BINARY_DIR) + "/bin/coprou loss --preset coprou-official --inputs " +
                           dir + "/inputs --out " + two + " > " + two + "/stdout.txt";
  REQUIRE(a.status == 0);
  REQUIRE(std::system(cmd2.c_str()) == 0);
  std::ifstream s2(two + "/stdout.txt");
  const std::string out2((std::istreambuf_iterator<char>(s2)), std::istreambuf_iterator<char>());
  CHECK(a.out == out2);
  for (const char* f : {"d_tgt_depth.npy", "d_pose_0.npy", "d_ref_sigma_1.npy"})
    CHECK(std::system(("cmp -s '" + one + "/" + f + "' '" + two + "/" + f + "'").c_str()) == 0);
}
