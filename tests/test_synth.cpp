// synth/ and io/png16.hpp: the 16-bit PNG encoder against stb's decoder; the geometric
// exactness of the rendered benchmark through the library's own warp (static pixels reproduce,
// moving cars do not); determinism; distinct sequences; value ranges; the tool's errors.
// Everything runs the real `coprou synth` binary on small sizes.
#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/geometry/pose.hpp"
#include "coprou/geometry/warp.hpp"
#include "coprou/io/calib.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/png16.hpp"
#include "coprou/synth/dataset.hpp"

using namespace coprou;
namespace fs = std::filesystem;

namespace {

std::string scratch(const std::string& name) { return std::string(COPROU_BINARY_DIR) + "/test_synth_tmp/" + name; }

/// Runs `coprou synth ARGS`; returns the exit status and leaves stderr in `err`.
int run_synth(const std::string& args, std::string* err = nullptr, const std::string& env = "") {
  fs::create_directories(scratch(""));
  // one file per process: ctest may run the test cases (separate processes) in parallel
  const std::string err_path = scratch("stderr_" + std::to_string(::getpid()) + ".txt");
  const std::string cmd = env + " \"" COPROU_BINARY_DIR "/bin/coprou\" synth " + args + " 2> \"" + err_path + "\"";
  const int status = std::system(cmd.c_str());
  if (err) *err = read_file_text(err_path);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

std::vector<double> numbers(const std::string& line) {
  std::istringstream in(line);
  std::vector<double> v;
  double x;
  while (in >> x) v.push_back(x);
  return v;
}

std::vector<Eigen::Matrix4d> read_poses(const std::string& path) {
  std::vector<Eigen::Matrix4d> out;
  std::istringstream in(read_file_text(path));
  std::string line;
  while (std::getline(in, line)) {
    const std::vector<double> v = numbers(line);
    REQUIRE(v.size() == 12);
    Eigen::Matrix4d G = Eigen::Matrix4d::Identity();
    for (int i = 0; i < 12; ++i) G(i / 4, i % 4) = v[static_cast<size_t>(i)];
    out.push_back(G);
  }
  return out;
}

Mat3<double> read_p2(const std::string& calib) { return camera_intrinsics(read_kitti_calib(calib), 2, calib); }

std::string frame(const std::string& seq_dir, const std::string& kind, int t) {
  char name[32];
  std::snprintf(name, sizeof name, "/%s/%06d.png", kind.c_str(), t);
  return seq_dir + name;
}

/// Every regular file under `root` (relative path → bytes).
std::map<std::string, std::string> tree(const std::string& root) {
  std::map<std::string, std::string> files;
  for (const auto& e : fs::recursive_directory_iterator(root))
    if (e.is_regular_file()) files[fs::relative(e.path(), root).string()] = read_file_text(e.path().string());
  return files;
}

}  // namespace

TEST_CASE("png16: CRC-32 and Adler-32 known values, encoder round trips through stb", "[synth][png16]") {
  const std::string iend = "IEND", wiki = "Wikipedia";
  CHECK(png16_detail::crc32(reinterpret_cast<const uint8_t*>(iend.data()), 4) == 0xAE426082u);
  CHECK(png16_detail::adler32(reinterpret_cast<const uint8_t*>(wiki.data()), wiki.size()) == 0x11E60398u);
  Image16 img;
  img.width = 37;
  img.height = 11;
  Rng rng(5);
  for (int i = 0; i < img.width * img.height; ++i)
    img.pixels.push_back(static_cast<uint16_t>(i % 3 == 0 ? rng.below(65536) : (i * 977) & 0xFFFF));
  img.pixels[0] = 0;
  img.pixels[1] = 65535;
  for (bool compress : {true, false}) {
    const std::vector<uint8_t> bytes = encode_png16(img, compress);
    const Image16 back = decode_png16(bytes.data(), bytes.size(), "round trip");
    REQUIRE(back.width == img.width);
    REQUIRE(back.height == img.height);
    CHECK(back.pixels == img.pixels);
    int channels = 0, w = 0, h = 0;
    CHECK(stbi_is_16_bit_from_memory(bytes.data(), static_cast<int>(bytes.size())) == 1);
    stbi_info_from_memory(bytes.data(), static_cast<int>(bytes.size()), &w, &h, &channels);
    CHECK(channels == 1);
  }
  img.pixels.pop_back();
  CHECK_THROWS_WITH(encode_png16(img), Catch::Contains("pixel count"));
}

TEST_CASE("synth: warping frame t+1 into t with the written depth, pose and P2 is exact on static pixels",
          "[synth][geometry]") {
  const std::string out = scratch("geo");
  fs::remove_all(out);
  std::string err;
  REQUIRE(run_synth("--out \"" + out + "\" --sequences 1 --frames 10 --seed 11 --moving-objects 10", &err) == 0);
  const std::string seq = out + "/sequences/00";
  const Mat3<double> K = read_p2(seq + "/calib.txt");
  const std::vector<Eigen::Matrix4d> G = read_poses(out + "/poses/00.txt");
  REQUIRE(G.size() == 10);
  const int W = 416, H = 128;

  auto load = [&](int t, Tensor4<double>& img, Tensor4<double>& depth, Tensor4<double>& dyn, Tensor4<double>& has_depth) {
    const Image8 rgb = read_image(frame(seq, "image_2", t), 3);
    const Image16 d = read_png16(frame(seq, "depth_2", t));
    const Image8 m = read_image(frame(seq, "dynamic_2", t), 1);
    REQUIRE(rgb.width == W);
    REQUIRE(rgb.height == H);
    img.resize(1, 3, H, W);
    depth.resize(1, 1, H, W);
    dyn.resize(1, 1, H, W);
    has_depth.resize(1, 1, H, W);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        for (int c = 0; c < 3; ++c) img(0, c, y, x) = rgb.at(y, x, c) / 255.0;
        depth(0, 0, y, x) = d.at(y, x) / 256.0;
        has_depth(0, 0, y, x) = d.at(y, x) > 0 ? 1.0 : 0.0;
        dyn(0, 0, y, x) = m.at(y, x, 0) > 0 ? 1.0 : 0.0;
      }
  };

  double static_err = 0, moving_err = 0;
  long static_n = 0, moving_n = 0, candidates = 0, depth_ok = 0, occluded_nearer = 0;
  std::vector<double> rel_errors;
  Tensor4<double> img_t, dep_t, dyn_t, has_t, img_r, dep_r, dyn_r, has_r;
  Tensor4<double> w_img, w_dep, w_dyn, w_has, w_min;
  for (int t = 0; t + 1 < 10; ++t) {
    load(t, img_t, dep_t, dyn_t, has_t);
    load(t + 1, img_r, dep_r, dyn_r, has_r);
    // T_{t→t+1} = G_{t+1}⁻¹ G_t maps a point of camera t into camera t+1
    const Eigen::Matrix4d T = invert_rigid(G[static_cast<size_t>(t + 1)]) * G[static_cast<size_t>(t)];
    const Vec6<double> pv = mat2pose_vec<double>(T.topLeftCorner<3, 3>(), T.topRightCorner<3, 1>());
    Tensor2<double> pose(1, 6);
    for (int k = 0; k < 6; ++k) pose(0, k) = pv(k);
    Tensor3<double> Kt(1, 3, 3);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) Kt(0, r, c) = K(r, c);
    WarpOptions opts;
    opts.sampling = Sampling::exact;
    WarpCache<double> cache;
    warp_forward(dep_t, pose, Kt, opts, cache);
    sample_forward(img_r, cache, w_img);
    sample_forward(dep_r, cache, w_dep);
    sample_forward(dyn_r, cache, w_dyn);
    sample_forward(has_r, cache, w_has);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        if (dep_t(0, 0, y, x) <= 0 || cache.valid(0, y, x) == 0) continue;
        double photo = 0;
        for (int c = 0; c < 3; ++c) photo += std::abs(img_t(0, c, y, x) - w_img(0, c, y, x)) / 3;
        if (dyn_t(0, 0, y, x) > 0) {
          moving_err += photo;
          ++moving_n;
          continue;
        }
        // static, with all four reference taps on static surfaces with depth
        if (w_dyn(0, 0, y, x) != 0 || w_has(0, 0, y, x) < 1) continue;
        // and not straddling a depth edge of the reference (there bilinear depth means nothing)
        const int x0 = cache.x0(0, y, x), y0 = cache.y0(0, y, x);
        double lo = 1e30, hi = 0;
        for (int dy = 0; dy < 2; ++dy)
          for (int dx = 0; dx < 2; ++dx) {
            const int xx = std::min(W - 1, x0 + dx), yy = std::min(H - 1, y0 + dy);
            lo = std::min(lo, dep_r(0, 0, yy, xx));
            hi = std::max(hi, dep_r(0, 0, yy, xx));
          }
        if (hi > 1.05 * lo) continue;
        ++candidates;
        const double computed = cache.computed_depth(0, y, x);
        const double rel = std::abs(w_dep(0, 0, y, x) - computed) / computed;
        rel_errors.push_back(rel);
        if (rel < 0.01) {  // unoccluded: the point is what camera t+1 sees there
          ++depth_ok;
          static_err += photo;
          ++static_n;
        } else if (w_dep(0, 0, y, x) < computed) {
          ++occluded_nearer;  // a nearer static surface covers the point in frame t+1
        }
      }
  }
  REQUIRE(candidates > 100000);
  REQUIRE(moving_n > 500);
  std::sort(rel_errors.begin(), rel_errors.end());
  const double median_rel = rel_errors[rel_errors.size() / 2];
  const double agree = static_cast<double>(depth_ok) / candidates;
  static_err /= static_n;
  moving_err /= moving_n;
  WARN("static pixels " << candidates << ": depth within 1% for " << agree * 100 << "%, median relative depth error "
                        << median_rel << "; photometric |I_t - I_t+1->t| static " << static_err << ", moving " << moving_err
                        << " over " << moving_n << " pixels");
  // The ~2 % that disagree are thin strips beside silhouettes (poles, crowns, building edges)
  // that the nearer surface covers in the next frame — occlusions, nearly all with a nearer
  // sampled depth — and sub-pixel poles that the point-sampled renderer draws in one frame only.
  CHECK(agree > 0.95);
  CHECK(occluded_nearer > 0.8 * (candidates - depth_ok));
  CHECK(median_rel < 0.001);
  CHECK(static_err < 0.02);
  CHECK(moving_err > 0.04);
  CHECK(moving_err > 5 * static_err);
}

TEST_CASE("synth: the same arguments give the same bytes, whatever the thread count", "[synth][determinism]") {
  const std::string a = scratch("det_a"), b = scratch("det_b"), c = scratch("det_c");
  for (const std::string& d : {a, b, c}) fs::remove_all(d);
  const std::string args = " --sequences 2 --frames 4 --width 96 --height 32 --seed 3 --stereo --lighting";
  REQUIRE(run_synth("--out \"" + a + "\"" + args, nullptr, "OMP_NUM_THREADS=2") == 0);
  REQUIRE(run_synth("--out \"" + b + "\"" + args, nullptr, "OMP_NUM_THREADS=1") == 0);
  REQUIRE(run_synth("--out \"" + c + "\"" + " --sequences 2 --frames 4 --width 96 --height 32 --seed 4 --stereo --lighting") == 0);
  const auto ta = tree(a), tb = tree(b), tc = tree(c);
  // 2 × (4 × (image_2, image_3, depth, dynamic) + calib + times + poses) + synth.json
  CHECK(ta.size() == 2 * (4 * 4 + 3) + 1);
  CHECK(ta == tb);
  CHECK(ta.at("sequences/00/image_2/000000.png") != ta.at("sequences/01/image_2/000000.png"));
  CHECK(ta.at("poses/00.txt") != ta.at("poses/01.txt"));
  CHECK(ta.at("sequences/00/image_2/000003.png") != tc.at("sequences/00/image_2/000003.png"));
  CHECK(ta.at("sequences/00/image_2/000002.png") != ta.at("sequences/00/image_3/000002.png"));
  // the scene description names the seeds, which differ between sequences
  const nlohmann::json meta = nlohmann::json::parse(ta.at("synth.json"));
  CHECK(meta.at("seed") == 3);
  REQUIRE(meta.at("sequence_info").size() == 2);
  CHECK(meta["sequence_info"][0]["seed"] != meta["sequence_info"][1]["seed"]);
  CHECK(meta["sequence_info"][0]["seed"] == synth::sequence_seed(3, 0));
}

TEST_CASE("synth: value ranges of images, depth, masks, poses, times and calib", "[synth][ranges]") {
  for (const bool highway : {false, true}) {
    const std::string out = scratch(highway ? "range_hw" : "range");
    fs::remove_all(out);
    REQUIRE(run_synth("--out \"" + out + "\" --sequences 1 --frames 6 --width 208 --height 64 --seed 2" +
                      (highway ? " --highway" : "")) == 0);
    const std::string seq = out + "/sequences/00";
    const Mat3<double> K = read_p2(seq + "/calib.txt");
    CHECK(K(0, 0) == Approx(718.856 * 208 / 1241).epsilon(1e-9));
    CHECK(K(1, 2) == Approx(185.2157 * 64 / 376).epsilon(1e-9));
    const std::vector<Eigen::Matrix4d> G = read_poses(out + "/poses/00.txt");
    REQUIRE(G.size() == 6);
    CHECK((G[0] - Eigen::Matrix4d::Identity()).norm() < 1e-12);
    const double lo = highway ? 1.8 : 0.5, hi = highway ? 2.8 : 1.5;
    for (size_t t = 1; t < G.size(); ++t) {
      const Eigen::Matrix4d T = invert_rigid(G[t - 1]) * G[t];
      const double step = T.topRightCorner<3, 1>().norm();
      CHECK(step > 0.95 * lo);
      CHECK(step < 1.05 * hi);
      CHECK(T(2, 3) > 0.9 * step);  // forward-looking: the motion is along +z of the camera
      const Eigen::Matrix3d R = G[t].topLeftCorner<3, 3>();
      CHECK((R.transpose() * R - Eigen::Matrix3d::Identity()).norm() < 1e-9);
    }
    const std::vector<double> times = numbers(read_file_text(seq + "/times.txt"));
    REQUIRE(times.size() == 6);
    CHECK(times[5] == Approx(0.5));
    long sky = 0, ground = 0, moving = 0, n = 0;
    for (int t = 0; t < 6; ++t) {
      const Image8 rgb = read_image(frame(seq, "image_2", t), 3);
      const Image16 d = read_png16(frame(seq, "depth_2", t));
      const Image8 m = read_image(frame(seq, "dynamic_2", t), 1);
      REQUIRE(d.width == 208);
      REQUIRE(d.height == 64);
      int vmin = 255, vmax = 0;
      for (uint8_t v : rgb.pixels) {
        vmin = std::min<int>(vmin, v);
        vmax = std::max<int>(vmax, v);
      }
      CHECK(vmax - vmin > 100);  // textured, not flat
      for (size_t i = 0; i < d.pixels.size(); ++i) {
        ++n;
        if (d.pixels[i] == 0) {
          ++sky;
          CHECK(m.pixels[i] == 0);  // a moving car always has depth
        } else {
          CHECK(d.pixels[i] >= 256);  // nothing nearer than 1 m to the camera
        }
        if (i >= d.pixels.size() - 208 && d.pixels[i] > 0) ++ground;
        CHECK((m.pixels[i] == 0 || m.pixels[i] == 255));
        if (m.pixels[i] == 255) ++moving;
      }
    }
    CHECK(sky > 0);
    CHECK(sky < n / 2);
    CHECK(ground == 6 * 208);  // the bottom row always sees the road (or a car on it)
    CHECK(moving > 0);
  }
}

TEST_CASE("synth: bad arguments give one clear error line and a non-zero exit", "[synth][errors]") {
  // valid arguments with one of them replaced (an option may be given only once)
  auto ok = [&](const std::string& key, const std::string& value) {
    std::map<std::string, std::string> a = {
        {"frames", "2"}, {"width", "32"}, {"height", "16"}, {"out", "\"" + scratch("err") + "\""}};
    a[key] = value;
    std::string s;
    for (const auto& kv : a) s += " --" + kv.first + " " + kv.second;
    return s;
  };
  const std::string file = scratch("plain_file");
  fs::create_directories(scratch(""));
  write_file_atomic(file, std::string("not a directory"));
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"--frames 2", "missing required option --out"},
      {ok("width", "0"), "--width must be between"},
      {ok("height", "0"), "--height must be between"},
      {ok("frames", "0"), "--frames must be between"},
      {ok("sequences", "0"), "--sequences must be between"},
      {ok("sequences", "1000"), "--sequences must be between"},
      {ok("frames", "99999999999"), "out of range"},
      {ok("moving-objects", "500"), "--moving-objects must be between"},
      {ok("speed", "2:1"), "--speed MIN:MAX"},
      {ok("speed", "fast"), "--speed expects MIN:MAX"},
      {ok("texture-scale", "0"), "--texture-scale"},
      {ok("seed", "-1"), "--seed"},
      {ok("width", "abc"), "integer"},
      {ok("bogus", "1"), "unknown option --bogus"},
      {ok("width", "32") + " --width 64", "option --width is given twice"},
      {ok("out", "\"" + file + "/sub\""), "cannot create directory"},
  };
  for (const auto& c : cases) {
    std::string err;
    INFO("args: " << c.first);
    CHECK(run_synth(c.first, &err) != 0);
    INFO("stderr: " << err);
    CHECK(err.rfind("coprou: error: ", 0) == 0);
    CHECK(err.find(c.second) != std::string::npos);
    CHECK(std::count(err.begin(), err.end(), '\n') == 1);
  }
}

TEST_CASE("synth: the route and the lanes are continuous and the camera clears every car", "[synth][world]") {
  synth::SceneParams p;
  p.frames = 400;
  p.seed = 99;
  p.moving_objects = 12;
  const synth::World w = synth::generate_world(p);
  // a step of 0.25 m along s moves 0.25 m (chords of the r ≥ 10 m fillets are shorter by < 1e-4)
  double worst_step = 0, worst_tangent = 0;
  for (double s = -50; s < w.route.length() + 50; s += 0.25) {
    worst_step = std::max(worst_step, std::abs((w.route.point(s + 0.25) - w.route.point(s)).norm() - 0.25));
    worst_tangent = std::max(worst_tangent, std::abs(w.route.tangent(s).norm() - 1));
  }
  CHECK(worst_step < 1e-4);
  CHECK(worst_tangent < 1e-12);
  double nearest = 1e30;
  for (int t = 0; t < p.frames; ++t) {
    const Vec3<double>& c = w.cameras[static_cast<size_t>(t)].p;
    for (const synth::MovingCar& m : w.movers)
      nearest = std::min(nearest, (w.place(m, t).pos - synth::Vec2d(c.x(), c.z())).norm());
  }
  CHECK(nearest > 2.5);
  CHECK(w.movers.size() > 12);  // route traffic plus crossing cars
}

TEST_CASE("synth --basin: the pose-basin diagnostic runs and reports per-pair errors", "[synth][basin]") {
  fs::create_directories(scratch(""));
  const std::string json_path = scratch("basin_" + std::to_string(::getpid()) + ".json");
  REQUIRE(run_synth("--basin --width 104 --height 32 --speed 1:1 --frames 20 --pairs 2 --iterations 40 > \"" + json_path +
                    "\"") == 0);
  const nlohmann::json j = nlohmann::json::parse(read_file_text(json_path));
  CHECK(j.at("pairs") == 2);
  CHECK(j.at("preset") == "coprou-paper");
  REQUIRE(j.at("translation_errors").size() == 2);
  for (double t : j.at("true_translation_m")) CHECK(t == Approx(1.0).epsilon(0.05));  // 1 m/frame plus the lane drift
  // converged counts the pairs whose error is below BasinOptions::converged_below (0.2), and
  // fraction is converged / pairs: the summary agrees with the per-pair errors it summarises.
  int below = 0;
  for (double e : j.at("translation_errors")) below += e < 0.2;
  CHECK(j.at("converged").get<int>() == below);
  CHECK(j.at("fraction").get<double>() == Approx(below / 2.0));
  // 40 iterations from zero must already have moved the pose towards the truth
  for (double e : j.at("translation_errors")) CHECK(e < 0.99);
}
