// `coprou viz`: the maps of a pair of frames under saved weights (every file, its size, the JSON
// of ranges) and trajectory plots of pose files against ground truth; bad input is one line, a
// non-zero exit and no output folder.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_run.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/init.hpp"

using namespace coprou;
namespace fs = std::filesystem;

namespace {

// Two 64×32 frames of a striped texture moving by two pixels, saved weights and a calib.txt.
struct PairInputs {
  std::string weights, target, reference, calib;
  std::string args() const {
    return "--weights '" + weights + "' --target '" + target + "' --reference '" + reference + "' --calib '" + calib + "'";
  }
};

PairInputs make_pair_inputs(const std::string& dir) {
  for (int f = 0; f < 2; ++f) {
    Image8 img;
    img.width = 64, img.height = 32, img.channels = 3;
    img.pixels.resize(64 * 32 * 3);
    for (int y = 0; y < 32; ++y)
      for (int x = 0; x < 64; ++x)
        for (int c = 0; c < 3; ++c)
          img.at(y, x, c) = uint8_t(127 + 100 * std::sin(0.4 * (x + 2 * f) + c) * std::cos(0.3 * y));
    write_png(dir + "/frame" + std::to_string(f) + ".png", img);
  }
  write_file_atomic(dir + "/calib.txt", std::string("P2: 40 0 31.5 0 0 40 15.5 0 0 0 1 0\n"));
  train::VoModel<float> model(0.25, 0.25);
  train::init_weights(model, 3);
  fs::create_directories(dir + "/weights");
  nn::save_weights<float>(model.pose, dir + "/weights/posenet.safetensors");
  nn::save_weights<float>(model.depth, dir + "/weights/depthnet.safetensors");
  return {dir + "/weights", dir + "/frame0.png", dir + "/frame1.png", dir + "/calib.txt"};
}

}  // namespace

TEST_CASE("coprou viz maps writes every map, sized for a figure, with their ranges", "[cli][viz]") {
  const std::string dir = cli_test::scratch("test_cli_viz", "maps");
  const std::string in = make_pair_inputs(dir).args();
  const auto r = cli_test::run("viz maps " + in + " --out '" + dir + "/out'", dir);
  INFO(r.err);
  REQUIRE(r.status == 0);
  const nlohmann::json info = nlohmann::json::parse(cli_test::slurp(dir + "/out/maps.json"));
  CHECK(info["width"] == 64);
  CHECK(info["scale"] == 13);  // the smallest factor giving ≥ 800 px
  CHECK(info["preset"] == "coprou-official");
  CHECK(info["pose"].size() == 6);
  for (const char* name : {"target", "inverse_depth", "sigma_t", "sigma_eff", "residual", "valid_mask", "auto_mask",
                           "warped_reference"}) {
    INFO(name);
    const Image8 img = read_image(dir + "/out/" + std::string(name) + ".png", 3);
    CHECK(img.height == 32 * 13);
    CHECK(img.width >= 64 * 13);
    CHECK(info["maps"].contains(name));
  }
  CHECK(info["maps"]["sigma_t"]["hi"] == 1.0);
  CHECK(info["maps"]["inverse_depth"]["hi"].get<double>() > 0);
  const Image8 all = read_image(dir + "/out/maps.png", 3);
  CHECK(all.height == 8 * 32 * 13 + 7 * 2);
  // the colour-mapped maps carry a scale bar with labels: the column right of the map is not white
  const Image8 sig = read_image(dir + "/out/sigma_t.png", 3);
  CHECK(sig.width > 64 * 13 + 8 * 13);
  CHECK(int(sig.at(5, 64 * 13 + 4 * 13, 0)) + sig.at(5, 64 * 13 + 4 * 13, 1) + sig.at(5, 64 * 13 + 4 * 13, 2) < 3 * 255);

  // --scale and the network size
  const auto r2 = cli_test::run("viz maps " + in + " --width 32 --height 32 --scale 2 --out '" + dir + "/out2'", dir);
  REQUIRE(r2.status == 0);
  CHECK(read_image(dir + "/out2/residual.png", 3).height == 64);
}

TEST_CASE("coprou viz maps: bad input is one line, a non-zero exit and no output", "[cli][viz][errors]") {
  const std::string dir = cli_test::scratch("test_cli_viz", "maps_errors");
  const PairInputs good = make_pair_inputs(dir);
  const std::string in = good.args();
  write_file_atomic(dir + "/nocam.txt", std::string("P0: 40 0 31.5 0 0 40 15.5 0 0 0 1 0\n"));
  write_file_atomic(dir + "/broken.png", std::string("\x89PNG\r\n\x1a\n not really"));
  struct Case {
    std::string args, message;
  };
  const std::vector<Case> cases = {
      {[&] { PairInputs p = good; p.calib = dir + "/nocam.txt"; return p.args(); }(), "no 'P2:' line"},
      {[&] { PairInputs p = good; p.reference = dir + "/broken.png"; return p.args(); }(), "broken.png"},
      {[&] { PairInputs p = good; p.weights = dir + "/nowhere"; return p.args(); }(), "nowhere/posenet.safetensors"},
      {in + " --width 64", "give both --width and --height"},
      {in + " --scale 0", "--scale must be between 1 and 16"},
  };
  for (const auto& c : cases) {
    const std::string out = dir + "/out";
    const auto r = cli_test::run("viz maps " + c.args + " --out '" + out + "'", dir);
    INFO(c.args << "\n" << r.err);
    CHECK(r.status != 0);
    CHECK(cli_test::count_lines(r.err) == 1);
    CHECK(r.err.find(c.message) != std::string::npos);
    CHECK_FALSE(fs::exists(out));
  }
  const auto r = cli_test::run("viz pictures --out x", dir);
  CHECK(r.status != 0);
  CHECK(r.err.find("'maps' or 'trajectory'") != std::string::npos);
}

TEST_CASE("coprou viz trajectory: top view and per-axis plots of several pose files", "[cli][viz]") {
  const std::string dir = cli_test::scratch("test_cli_viz", "trajectory");
  std::vector<Eigen::Matrix4d> gt, a, b;
  for (int i = 0; i < 120; ++i) {
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    const double yaw = 0.004 * i;
    T(0, 0) = T(2, 2) = std::cos(yaw);
    T(0, 2) = std::sin(yaw), T(2, 0) = -std::sin(yaw);
    T(0, 3) = 20 * (1 - std::cos(yaw)), T(2, 3) = 1.0 * i;
    gt.push_back(T);
    Eigen::Matrix4d P = T;
    P(0, 3) *= 1.1;  // a drifting estimate
    a.push_back(P);
    Eigen::Matrix4d Q = Eigen::Matrix4d::Identity();
    Q(2, 3) = 1.0 * i;  // straight ahead
    b.push_back(Q);
  }
  write_kitti_poses(dir + "/gt.txt", gt);
  write_kitti_poses(dir + "/a.txt", a);
  write_kitti_poses(dir + "/b.txt", b);
  const auto r = cli_test::run("viz trajectory --gt '" + dir + "/gt.txt' --poses '" + dir + "/a.txt','" + dir +
                                   "/b.txt' --labels drift,straight --out '" + dir + "/out'",
                               dir);
  INFO(r.err);
  REQUIRE(r.status == 0);
  CHECK(r.out.find("drift") != std::string::npos);
  CHECK(r.out.find("straight") != std::string::npos);
  for (const char* f : {"trajectory_top.svg", "trajectory_axes.svg"}) {
    const std::string svg = cli_test::slurp(dir + "/out/" + f);
    INFO(f);
    CHECK(svg.rfind("<svg", 0) == 0);
    CHECK(svg.find("</svg>") != std::string::npos);
    CHECK(svg.find("straight") != std::string::npos);
  }
  // three panels, each with the ground truth and both estimates
  const std::string axes = cli_test::slurp(dir + "/out/trajectory_axes.svg");
  size_t lines = 0;
  for (size_t p = axes.find("<polyline"); p != std::string::npos; p = axes.find("<polyline", p + 1)) ++lines;
  CHECK(lines == 9);
  const auto bad = cli_test::run("viz trajectory --gt '" + dir + "/gt.txt' --poses '" + dir +
                                     "/a.txt' --labels x,y --out '" + dir + "/out3'",
                                 dir);
  CHECK(bad.status != 0);
  CHECK(bad.err.find("--labels has 2 names for 1 pose files") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/out3"));
}
