// PoseNet parity against parity/posenet-s3 (the released PyTorch code): intermediate activations
// of the pair (0,1), the nine float32 pose vectors, and `coprou vo` against expected_poses.txt.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <unistd.h>

#include "coprou/io/npy.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/nn/vo.hpp"
#include "coprou/nn/weights.hpp"
#include "skip.hpp"

using namespace coprou;

namespace {
const std::string kDir = std::string(COPROU_SHARED_DIR) + "/parity/posenet-s3";
// max |a − b| / max |b|
double rel_error(const Tensor4<float>& a, const Tensor4<float>& b) {
  REQUIRE(shape_of(a) == shape_of(b));
  double m = 0, s = 0;
  for (Index i = 0; i < a.size(); ++i) {
    m = std::max(m, std::abs(double(a.data()[i]) - b.data()[i]));
    s = std::max(s, std::abs(double(b.data()[i])));
  }
  return m / s;
}
std::vector<double> read_numbers(const std::string& path) {
  std::ifstream in(path);
  std::vector<double> v;
  double x;
  while (in >> x) v.push_back(x);
  return v;
}
/// Runs a shell command; returns its exit status, and what it wrote to stderr in `err`.
int run_with_stderr(const std::string& cmd, std::string& err) {
  const std::string path = std::string(COPROU_BINARY_DIR) + "/posenet_s3_stderr." + std::to_string(getpid());
  const int status = std::system((cmd + " 2>'" + path + "'").c_str());
  std::ifstream in(path);
  err.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  std::remove(path.c_str());
  return status;
}
}  // namespace

TEST_CASE("posenet-s3: activations and pose vectors", "[posenet][parity]") {
  fixtures_skip::require(kDir + "/posenet.safetensors");
  nn::PoseNet<float> net;
  nn::load_weights<float>(net, kDir + "/posenet.safetensors");
  net.set_training(false);

  // Input: bit-exact normalisation.
  const auto lut = read_npy_tensor<float, 1>(kDir + "/expected_intermediate/input_lut.npy", {256});
  for (int v = 0; v < 256; ++v) REQUIRE(nn::normalize_pixel<float>(uint8_t(v)) == lut(v));
  const auto expected_input = read_npy_tensor<float, 4>(kDir + "/expected_intermediate/input.npy");
  Tensor4<float> input(1, 6, 64, 208);
  nn::normalize_image(read_image(kDir + "/sequence/image_2/000000.png"), input.data());
  nn::normalize_image(read_image(kDir + "/sequence/image_2/000001.png"), input.data() + 3 * 64 * 208);
  REQUIRE(rel_error(input, expected_input) == 0.0);

  nn::PoseNetCache<float> c;
  net.forward(input, c);
  auto expect = [&](const std::string& name, const Tensor4<float>& got) {
    const auto want = read_npy_tensor<float, 4>(kDir + "/expected_intermediate/" + name + ".npy");
    const double e = rel_error(got, want);
    INFO(name << ": max abs error / max abs value = " << e);
    CHECK(e <= 1e-5);
    std::printf("posenet-s3 %-12s rel error %.3g\n", name.c_str(), e);
  };
  expect("enc_conv1", c.enc.conv1_out);
  expect("enc_stem", c.enc.stem);
  expect("enc_maxpool", c.enc.pool);
  for (int s = 1; s <= 4; ++s) expect("enc_layer" + std::to_string(s), c.enc.feature(s));
  expect("dec_squeeze", c.squeeze);
  expect("dec_pose0", c.pose0);
  expect("dec_pose1", c.pose1);
  expect("dec_posemap", c.posemap);

  // All nine pairs against expected_pose_vectors.npy (≤ 2e-6 absolute, the README's suggestion).
  const auto vecs = read_npy_tensor<float, 2>(kDir + "/expected_pose_vectors.npy", {9, 6});
  Tensor4<float> pair(1, 6, 64, 208);
  double worst = 0;
  for (int t = 0; t < 9; ++t) {
    char a[64], b[64];
    std::snprintf(a, sizeof a, "/sequence/image_2/%06d.png", t);
    std::snprintf(b, sizeof b, "/sequence/image_2/%06d.png", t + 1);
    nn::normalize_image(read_image(kDir + a), pair.data());
    nn::normalize_image(read_image(kDir + b), pair.data() + 3 * 64 * 208);
    const auto& p = net.forward(pair, c);
    for (int k = 0; k < 6; ++k) worst = std::max(worst, std::abs(double(p(0, k)) - vecs(t, k)));
  }
  std::printf("posenet-s3 pose vectors max abs error %.3g\n", worst);
  CHECK(worst <= 2e-6);
}

TEST_CASE("posenet-s3: float64 pose vectors", "[posenet][parity]") {
  fixtures_skip::require(kDir + "/posenet.safetensors");
  nn::PoseNet<double> net;
  nn::load_weights<double>(net, kDir + "/posenet.safetensors");
  net.set_training(false);
  const auto vecs = read_npy_tensor<double, 2>(kDir + "/expected_pose_vectors_float64.npy", {9, 6});
  Tensor4<double> pair(1, 6, 64, 208);
  nn::PoseNetCache<double> c;
  double worst = 0;
  for (int t = 0; t < 9; ++t) {
    char a[64], b[64];
    std::snprintf(a, sizeof a, "/sequence/image_2/%06d.png", t);
    std::snprintf(b, sizeof b, "/sequence/image_2/%06d.png", t + 1);
    nn::normalize_image(read_image(kDir + a), pair.data());
    nn::normalize_image(read_image(kDir + b), pair.data() + 3 * 64 * 208);
    const auto& p = net.forward(pair, c);
    for (int k = 0; k < 6; ++k) worst = std::max(worst, std::abs(p(0, k) - vecs(t, k)));
  }
  std::printf("posenet-s3 float64 pose vectors max abs error %.3g\n", worst);
  CHECK(worst <= 1e-12);  // the README's suggestion for a float64 implementation
}

TEST_CASE("posenet-s3: coprou vo reproduces expected_poses.txt", "[posenet][parity][vo]") {
  fixtures_skip::require(kDir + "/posenet.safetensors");
  const std::string out = std::string(COPROU_BINARY_DIR) + "/posenet_s3_vo.txt";
  std::remove(out.c_str());
  const std::string cmd = std::string(COPROU_BINARY_DIR) + "/bin/coprou vo --weights " + kDir +
                          "/posenet.safetensors --sequence " + kDir + "/sequence --out " + out;
  REQUIRE(std::system(cmd.c_str()) == 0);
  const auto got = read_numbers(out), want = read_numbers(kDir + "/expected_poses.txt");
  REQUIRE(want.size() == 120);
  REQUIRE(got.size() == want.size());
  double worst = 0;
  for (size_t i = 0; i < got.size(); ++i) worst = std::max(worst, std::abs(got[i] - want[i]));
  std::printf("posenet-s3 trajectory max abs error %.3g\n", worst);
  CHECK(worst <= 1e-4);
  CHECK(worst <= 1e-5);  // the README's suggested tolerance, tighter than the issue's

  // TUM output: 10 lines of 8 numbers, timestamps from times.txt.
  const std::string tum = std::string(COPROU_BINARY_DIR) + "/posenet_s3_vo_tum.txt";
  REQUIRE(std::system((cmd.substr(0, cmd.size() - out.size()) + tum + " --format tum").c_str()) == 0);
  const auto t = read_numbers(tum);
  REQUIRE(t.size() == 80);
  CHECK(t[8] == Approx(0.1));
  CHECK(std::abs(t[8 + 1] - want[12 + 3]) < 1e-5);  // tx of frame 1

  // Resized input (bilinear to 104x32): still one pose per frame, finite.
  const std::string small = std::string(COPROU_BINARY_DIR) + "/posenet_s3_vo_small.txt";
  REQUIRE(std::system((cmd.substr(0, cmd.size() - out.size()) + small + " --width 104 --height 32 2>/dev/null").c_str()) == 0);
  const auto s = read_numbers(small);
  REQUIRE(s.size() == 120);
  for (double v : s) CHECK(std::isfinite(v));
  std::string err;
  CHECK(run_with_stderr(cmd + " --width 104", err) != 0);  // --height missing
  CHECK(err == "coprou: error: vo: give both --width and --height, or neither\n");

  // A missing weights file is one clear error with a non-zero exit.
  CHECK(run_with_stderr(std::string(COPROU_BINARY_DIR) + "/bin/coprou vo --weights /nonexistent.safetensors --sequence " +
                            kDir + "/sequence --out " + out,
                        err) != 0);
  CHECK(err == "coprou: error: /nonexistent.safetensors: cannot open for reading\n");
}

TEST_CASE("posenet-s3: the reference checkpoint is written back unchanged", "[posenet][weights]") {
  fixtures_skip::require(kDir + "/posenet.safetensors");
  const auto original = read_safetensors(kDir + "/posenet.safetensors");
  nn::PoseNet<float> net;
  nn::load_weights<float>(net, original);
  const std::string path = std::string(COPROU_BINARY_DIR) + "/posenet_s3_roundtrip.safetensors";
  nn::save_weights<float>(net, path);
  const auto back = read_safetensors(path);
  CHECK(back.tensors.size() == original.tensors.size() - 2);  // all but encoder.encoder.fc.*
  size_t j = 0;
  for (const auto& t : original.tensors) {
    if (t.name.rfind("encoder.encoder.fc.", 0) == 0) continue;
    REQUIRE(j < back.tensors.size());
    const auto& u = back.tensors[j++];
    CHECK(u.name == t.name);  // state_dict order
    CHECK(u.shape == t.shape);
    CHECK(u.dtype == t.dtype);
    if (t.dtype == StDtype::I64) {
      CHECK(back.int_values(u) == original.int_values(t));
    } else {
      std::vector<float> a(static_cast<size_t>(t.numel())), b(a.size());
      original.copy_values(t, a.data());
      back.copy_values(u, b.data());
      CHECK(a == b);
    }
  }
}
