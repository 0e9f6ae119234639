// io/calib.hpp, io/image_prep.hpp and train/dataset.hpp on a tiny benchmark rendered by the
// library's own generator (2 sequences × 12 frames at 64×32, stereo): the calib reader and its
// errors, sample enumeration, K under resize / flip / scale-crop (checked against pixel content),
// the released-loader switch, determinism of batches, the epoch order, normalisation, and the
// one-line errors of a malformed layout.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <numeric>
#include <set>
#include <string>
#include <vector>

#include "coprou/io/calib.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/png16.hpp"
#include "coprou/synth/dataset.hpp"
#include "coprou/train/dataset.hpp"

using namespace coprou;
using namespace coprou::train;
namespace fs = std::filesystem;

namespace {

constexpr int kW = 64, kH = 32, kFrames = 12;

/// A per-process scratch folder (ctest runs test cases as parallel processes), removed at exit.
struct Scratch {
  std::string dir = std::string(COPROU_BINARY_DIR) + "/test_train_data_tmp/" + std::to_string(::getpid());
  Scratch() {
    fs::remove_all(dir);
    fs::create_directories(dir);
  }
  ~Scratch() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
};
const std::string& scratch() {
  static Scratch s;
  return s.dir;
}

/// The synthetic dataset, rendered once per process.
const std::string& synth_root() {
  static const std::string root = [] {
    synth::SynthOptions o;
    o.out = scratch() + "/synth";
    o.sequences = 2;
    o.frames = kFrames;
    o.width = kW;
    o.height = kH;
    o.seed = 3;
    o.moving_objects = 2;
    o.stereo = true;
    synth::write_dataset(o);
    return o.out;
  }();
  return root;
}

DatasetOptions synth_options() {
  DatasetOptions o;
  o.root = synth_root();
  o.sequences = {"00", "01"};
  o.cameras = {2, 3};
  o.width = kW;
  o.height = kH;
  return o;
}

/// Runs `fn`, which must throw coprou::Error; returns the message after checking it is one line.
template <typename Fn>
std::string error_of(Fn&& fn) {
  try {
    fn();
  } catch (const Error& e) {
    const std::string m = e.what();
    CHECK(m.find('\n') == std::string::npos);
    return m;
  }
  FAIL("no coprou::Error thrown");
  return "";
}

Image8 random_image(int w, int h, uint64_t seed) {
  Image8 img;
  img.width = w;
  img.height = h;
  img.channels = 3;
  Rng rng(seed);
  for (int i = 0; i < w * h * 3; ++i) img.pixels.push_back(static_cast<uint8_t>(rng.below(256)));
  return img;
}

const char* kCalib =
    "P0: 50 0 30 0 0 40 15 0 0 0 1 0\nP1: 50 0 30 -27 0 40 15 0 0 0 1 0\n"
    "P2: 50 0 30 0 0 40 15 0 0 0 1 0\nP3: 50 0 30 -27 0 40 15 0 0 0 1 0\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n";

/// A hand-made sequence ROOT/sequences/00 with image_2 frames `frames` (64×32 unless sized).
std::string mini_dataset(const std::string& name, const std::vector<int>& frames) {
  const std::string root = scratch() + "/" + name, dir = root + "/sequences/00";
  fs::create_directories(dir + "/image_2");
  write_file_atomic(dir + "/calib.txt", kCalib);
  for (int t : frames) {
    char file[32];
    std::snprintf(file, sizeof file, "/image_2/%06d.png", t);
    write_png(dir + file, random_image(kW, kH, static_cast<uint64_t>(t)));
  }
  return root;
}

DatasetOptions mini_options(const std::string& root) {
  DatasetOptions o;
  o.root = root;
  o.width = kW;
  o.height = kH;
  return o;
}

template <typename T>
bool same_bytes(const Tensor<T, 4>& a, const Tensor<T, 4>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), sizeof(T) * static_cast<size_t>(a.size())) == 0;
}

}  // namespace

TEST_CASE("calib: P2 of the synthetic benchmark reads back as the generator's K", "[train][calib]") {
  const std::string path = synth_root() + "/sequences/00/calib.txt";
  const KittiCalib calib = read_kitti_calib(path);
  for (bool p : calib.present) CHECK(p);
  const Eigen::Matrix3d K = camera_intrinsics(calib, 2, path), K_true = synth::kitti_intrinsics(kW, kH);
  CHECK((K - K_true).cwiseAbs().maxCoeff() < 1e-10);
  CHECK(calib.P[3](0, 3) == Approx(-K_true(0, 0) * synth::kStereoBaseline).epsilon(1e-10));
  CHECK(calib.P[2](0, 3) == 0);
}

TEST_CASE("calib: malformed files give one line naming the file and the line", "[train][calib]") {
  const std::string dir = scratch() + "/calib_errors";
  fs::create_directories(dir);
  auto write = [&](const std::string& name, const std::string& text) {
    write_file_atomic(dir + "/" + name, text);
    return dir + "/" + name;
  };
  const std::string no_p2 = write("no_p2.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\n");
  const KittiCalib c = read_kitti_calib(no_p2);
  CHECK(c.present[0]);
  CHECK_FALSE(c.present[2]);
  std::string m = error_of([&] { camera_intrinsics(c, 2, no_p2); });
  CHECK_THAT(m, Catch::Contains(no_p2) && Catch::Contains("P2"));

  const std::string eleven = write("eleven.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n\nP2: 1 0 0 0 0 1 0 0 0 0 1\n");
  m = error_of([&] { read_kitti_calib(eleven); });
  CHECK_THAT(m, Catch::Contains(eleven + ":3:") && Catch::Contains("expected 12 numbers, got 11"));

  const std::string text = write("text.txt", "Tr: a b c\nP2: 1 0 0 0 0 1 zero 0 0 0 1 0\n");
  m = error_of([&] { read_kitti_calib(text); });
  CHECK_THAT(m, Catch::Contains(text + ":2:") && Catch::Contains("'zero' is not a number"));

  const std::string nan = write("nan.txt", "P2: 1 0 0 0 0 1 nan 0 0 0 1 0\n");
  CHECK_THAT(error_of([&] { read_kitti_calib(nan); }), Catch::Contains(nan + ":1:") && Catch::Contains("non-finite"));

  const std::string neg = write("neg.txt", "P1: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: -5 0 0 0 0 1 0 0 0 0 1 0\n");
  const KittiCalib cn = read_kitti_calib(neg);
  CHECK(camera_intrinsics(cn, 1, neg)(0, 0) == 1);
  CHECK_THAT(error_of([&] { camera_intrinsics(cn, 2, neg); }), Catch::Contains(neg + ":2:") && Catch::Contains("focal"));

  const std::string twice = write("twice.txt", "P2: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: 1 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK_THAT(error_of([&] { read_kitti_calib(twice); }), Catch::Contains(twice + ":2:") && Catch::Contains("twice"));
  CHECK_THAT(error_of([&] { read_kitti_calib(dir + "/absent.txt"); }), Catch::Contains(dir + "/absent.txt"));
}

TEST_CASE("dataset: samples are every (sequence, camera, t) with k <= t < N-k", "[train][dataset]") {
  for (int k : {1, 2, 5}) {
    DatasetOptions o = synth_options();
    o.frame_interval = k;
    const KittiDataset data(o);
    REQUIRE(data.size() == 2 * 2 * (kFrames - 2 * k));
    std::set<std::tuple<int, int, int>> seen;
    for (int64_t i = 0; i < data.size(); ++i) {
      const SampleId& s = data.sample(i);
      CHECK(s.target >= k);
      CHECK(s.target < kFrames - k);
      CHECK((s.camera == 2 || s.camera == 3));
      seen.insert({s.sequence, s.camera, s.target});
    }
    CHECK(static_cast<int64_t>(seen.size()) == data.size());
  }
  DatasetOptions o = synth_options();
  o.cameras = {2};
  o.sequences.clear();  // every folder under sequences/
  const KittiDataset mono(o);
  CHECK(mono.sequence_names() == std::vector<std::string>{"00", "01"});
  CHECK(mono.size() == 2 * (kFrames - 2));
  CHECK(mono.frame_count(1, 2) == kFrames);
  CHECK_THROWS_WITH(mono.frame_count(0, 3), Catch::Contains("camera 3"));
}

TEST_CASE("dataset: resize on load scales K row 0 by W/W0 and row 1 by H/H0", "[train][dataset]") {
  DatasetOptions o = synth_options();
  o.width = 48;
  o.height = 16;
  KittiDataset data(o);
  const std::string path = synth_root() + "/sequences/01/calib.txt";
  const Eigen::Matrix3d K0 = camera_intrinsics(read_kitti_calib(path), 3, path);
  Eigen::Matrix3d expected = K0;
  expected.row(0) *= 48.0 / 64.0;
  expected.row(1) *= 16.0 / 32.0;
  CHECK(data.intrinsics(1, 3) == expected);
  CHECK(data.original_intrinsics(1, 3) == K0);
  const Image8 img = data.load_frame(1, 3, 4);
  CHECK(img.width == 48);
  CHECK(img.height == 16);
  const Image8 file = read_image(synth_root() + "/sequences/01/image_3/000004.png");
  CHECK(img.pixels == resize_image_bilinear(file, 48, 16).pixels);
  KittiDataset native(synth_options());
  CHECK(native.load_frame(1, 3, 4).pixels == file.pixels);
  CHECK(native.intrinsics(1, 3) == K0);
}

TEST_CASE("image_prep: flip twice is the identity, flip K sets cx to W - cx", "[train][augment]") {
  const Image8 img = random_image(kW, kH, 9);
  const Image8 f = flip_horizontal(img);
  CHECK(f.pixels != img.pixels);
  CHECK(f.at(3, 0, 1) == img.at(3, kW - 1, 1));
  CHECK(f.at(7, 10, 2) == img.at(7, kW - 11, 2));
  CHECK(flip_horizontal(f).pixels == img.pixels);

  const Eigen::Matrix3d K = synth::kitti_intrinsics(kW, kH);
  AugmentParams a;
  a.flip = true;
  a.scaled_width = kW;
  a.scaled_height = kH;
  const Eigen::Matrix3d Kf = augment_intrinsics(K, a, kW, kH);
  CHECK(Kf(0, 2) == kW - K(0, 2));
  Eigen::Matrix3d rest = Kf - K;
  rest(0, 2) = 0;
  CHECK(rest.isZero(0));
  CHECK((augment_intrinsics(Kf, a, kW, kH) - K).cwiseAbs().maxCoeff() < 1e-12);
  AugmentScratch s;
  CHECK(augment_image(img, a, s).pixels == f.pixels);
}

TEST_CASE("augment: scale-crop K maps a 3-D point to where its content went", "[train][augment]") {
  // An image whose red channel is 4x and green channel 8y: the content at a pixel is its position.
  Image8 img;
  img.width = kW;
  img.height = kH;
  img.channels = 3;
  img.pixels.resize(kW * kH * 3);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      img.at(y, x, 0) = static_cast<uint8_t>(4 * x);
      img.at(y, x, 1) = static_cast<uint8_t>(8 * y);
      img.at(y, x, 2) = 0;
    }
  const Eigen::Matrix3d K = synth::kitti_intrinsics(kW, kH);
  AugmentOptions opt;
  opt.flip = false;
  int tested = 0;
  for (uint64_t seed = 0; seed < 20; ++seed) {
    Rng rng(seed);
    const AugmentParams a = draw_augment(opt, kW, kH, rng);
    CHECK(a.scaled_width >= kW);
    CHECK(a.scaled_width <= std::lround(kW * 1.15));
    CHECK(a.scaled_height <= std::lround(kH * 1.15));
    CHECK(a.crop_x <= a.scaled_width - kW);
    CHECK(a.crop_y <= a.scaled_height - kH);
    const Eigen::Matrix3d Ka = augment_intrinsics(K, a, kW, kH);
    AugmentScratch s;
    const Image8& out = augment_image(img, a, s);
    REQUIRE(out.width == kW);
    REQUIRE(out.height == kH);
    for (const Eigen::Vector3d& X : {Eigen::Vector3d(0.3, -0.2, 4.0), Eigen::Vector3d(-1.0, 0.4, 9.0), Eigen::Vector3d(0.7, 0.6, 6.0)}) {
      const Eigen::Vector3d p = K * X, q = Ka * X;
      const double u = p.x() / p.z(), v = p.y() / p.z(), ua = q.x() / q.z(), va = q.y() / q.z();
      const int xi = static_cast<int>(std::lround(ua)), yi = static_cast<int>(std::lround(va));
      if (xi < 1 || yi < 1 || xi >= kW - 1 || yi >= kH - 1 || u < 1 || v < 1 || u > kW - 2 || v > kH - 2) continue;
      // pixel xi of the augmented image shows original position (xi + ox + 0.5)/s − 0.5 (s = the
      // realised scale); K says (xi + ox)/s = u + (xi − ua)/s. They differ by the half-pixel term
      // (< 0.07 px), and the content by its 8-bit rounding (0.125 px): 0.25 px catches a wrong
      // offset or scale (a 1 px crop error, or 15 % of the scale, far exceed it)
      const double sx = double(a.scaled_width) / kW, sy = double(a.scaled_height) / kH;
      CHECK(std::abs(out.at(yi, xi, 0) / 4.0 - (u + (xi - ua) / sx)) < 0.25);
      CHECK(std::abs(out.at(yi, xi, 1) / 8.0 - (v + (yi - va) / sy)) < 0.25);
      ++tested;
    }
  }
  CHECK(tested > 20);

  AugmentOptions none;
  none.flip = false;
  none.scale_crop = 0;
  Rng rng(1);
  const AugmentParams id = draw_augment(none, kW, kH, rng);
  AugmentScratch s;
  CHECK(&augment_image(img, id, s) == &img);
  CHECK(augment_intrinsics(K, id, kW, kH) == K);
  AugmentParams wide = id;  // the pipeline is resize then crop
  wide.scaled_width = kW + 3;
  wide.crop_x = 2;
  CHECK(augment_image(img, wide, s).pixels == crop_image(resize_image_bilinear(img, kW + 3, kH), 2, 0, kW, kH).pixels);
  // scale 1 and offset 0 leave the image unchanged through the resize and crop code too
  CHECK(crop_image(img, 0, 0, kW, kH).pixels == img.pixels);
  CHECK(resize_image_bilinear(img, kW, kH).pixels == img.pixels);
}

TEST_CASE("dataset: batches hold the augmented images with their K, the switch keeps the original K",
          "[train][batch]") {
  KittiDataset data(synth_options());
  const std::vector<int64_t> idx{0, 5, 17, 30, 39, 3, 22, 11};
  AugmentOptions aug;
  Batch<float> b;
  data.load_batch(idx, &aug, 42, 7, b);
  REQUIRE(b.tgt.dimension(0) == 8);
  REQUIRE(b.refs.size() == 2);
  const auto lut = normalization_lut<float>();
  std::vector<float> expect(3 * kW * kH);
  int augmented = 0, flipped = 0;
  for (size_t i = 0; i < idx.size(); ++i) {
    const SampleId& id = data.sample(idx[i]);
    CHECK(b.ids[i].target == id.target);
    const AugmentParams& a = b.augment[i];
    augmented += a.scaled_width != kW || a.scaled_height != kH;
    flipped += a.flip;
    const Eigen::Matrix3d Ka = augment_intrinsics(data.intrinsics(id.sequence, id.camera), a, kW, kH);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) CHECK(b.intrinsics(static_cast<Index>(i), r, c) == static_cast<float>(Ka(r, c)));
    const int frames[3] = {id.target, id.target - 1, id.target + 1};
    const Tensor4<float>* dst[3] = {&b.tgt, &b.refs[0], &b.refs[1]};
    for (int f = 0; f < 3; ++f) {
      AugmentScratch s;
      const Image8 raw = data.load_frame(id.sequence, id.camera, frames[f]);
      image_to_chw(augment_image(raw, a, s), lut, expect.data());
      CHECK(std::memcmp(expect.data(), dst[f]->data() + i * expect.size(), expect.size() * sizeof(float)) == 0);
    }
  }
  CHECK(augmented > 0);
  CHECK(flipped > 0);
  CHECK(flipped < 8);

  AugmentOptions released = aug;
  released.keep_original_intrinsics = true;
  Batch<float> r;
  data.load_batch(idx, &released, 42, 7, r);
  CHECK(same_bytes(r.tgt, b.tgt));  // same images, only K differs
  for (size_t i = 0; i < idx.size(); ++i) {
    const SampleId& id = data.sample(idx[i]);
    for (int rr = 0; rr < 3; ++rr)
      for (int c = 0; c < 3; ++c)
        CHECK(r.intrinsics(static_cast<Index>(i), rr, c) == static_cast<float>(data.intrinsics(id.sequence, id.camera)(rr, c)));
  }
}

TEST_CASE("dataset: same seed and step give identical bytes, another step another augmentation", "[train][batch]") {
  DatasetOptions uncached = synth_options();
  uncached.cache_bytes = 0;
  KittiDataset a(synth_options()), b(uncached);
  const std::vector<int64_t> idx{2, 9, 33, 14};
  AugmentOptions aug;
  Batch<float> x, y, z;
  a.load_batch(idx, &aug, 5, 100, x);
  b.load_batch(idx, &aug, 5, 100, y);
  CHECK(a.cache_bytes_used() > 0);
  CHECK(b.cache_bytes_used() == 0);
  CHECK(same_bytes(x.tgt, y.tgt));
  CHECK(same_bytes(x.refs[0], y.refs[0]));
  CHECK(same_bytes(x.refs[1], y.refs[1]));
  CHECK(std::memcmp(x.intrinsics.data(), y.intrinsics.data(), sizeof(float) * 36) == 0);
  const float* buffer = x.tgt.data();
  a.load_batch(idx, &aug, 5, 101, x);  // same shape: the buffers are reused
  CHECK(x.tgt.data() == buffer);
  CHECK_FALSE(same_bytes(x.tgt, y.tgt));
  CHECK(std::memcmp(x.intrinsics.data(), y.intrinsics.data(), sizeof(float) * 36) != 0);
  b.load_batch(idx, &aug, 6, 100, z);
  CHECK_FALSE(same_bytes(z.tgt, y.tgt));
  CHECK(augment_seed(5, 100, 1) != augment_seed(5, 101, 1));
  CHECK(augment_seed(5, 100, 1) != augment_seed(5, 100, 2));
}

TEST_CASE("order: epoch_order is a permutation per epoch, positions map to epoch and index", "[train][order]") {
  const int64_t n = 37;
  const std::vector<int64_t> e0 = epoch_order(9, 0, n), e1 = epoch_order(9, 1, n);
  std::vector<int64_t> sorted = e0, iota(static_cast<size_t>(n));
  std::iota(iota.begin(), iota.end(), 0);
  std::sort(sorted.begin(), sorted.end());
  CHECK(sorted == iota);
  sorted = e1;
  std::sort(sorted.begin(), sorted.end());
  CHECK(sorted == iota);
  CHECK(e0 != e1);
  CHECK(e0 != iota);
  CHECK(epoch_order(9, 0, n) == e0);
  CHECK(epoch_order(10, 0, n) != e0);
  SampleOrder order;
  for (int64_t p : {0, 5, 36, 37, 38, 80, 3, 111}) CHECK(order.sample_index_for(9, n, p) == epoch_order(9, p / n, n)[p % n]);
  std::vector<int64_t> batch;
  order.batch_indices(9, n, 4, 8, batch);  // positions 32..39 span epochs 0 and 1
  REQUIRE(batch.size() == 8);
  for (int i = 0; i < 8; ++i) CHECK(batch[static_cast<size_t>(i)] == epoch_order(9, (32 + i) / n, n)[(32 + i) % n]);
}

TEST_CASE("normalisation: batch values are (v/255 - 0.45)/0.225 per RGB channel", "[train][batch]") {
  for (int v = 0; v < 256; ++v) {
    CHECK(normalization_lut<float>()[static_cast<size_t>(v)] == normalize_pixel<float>(static_cast<uint8_t>(v)));
    CHECK(normalization_lut<double>()[static_cast<size_t>(v)] == (v / 255.0 - 0.45) / 0.225);
  }
  CHECK(normalize_pixel<float>(0) == Approx(-2.0).epsilon(1e-6));
  CHECK(normalize_pixel<float>(255) == Approx((1 - 0.45) / 0.225).epsilon(1e-6));
  KittiDataset data(synth_options());
  Batch<double> b;
  data.load_batch({7}, nullptr, 0, 0, b);
  const SampleId id = data.sample(7);
  const Image8 tgt = data.load_frame(id.sequence, id.camera, id.target), prev = data.load_frame(id.sequence, id.camera, id.target - 1);
  int checked = 0;
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < kH; y += 5)
      for (int x = 0; x < kW; x += 7) {
        CHECK(b.tgt(0, c, y, x) == (tgt.at(y, x, c) / 255.0 - 0.45) / 0.225);
        CHECK(b.refs[0](0, c, y, x) == (prev.at(y, x, c) / 255.0 - 0.45) / 0.225);
        ++checked;
      }
  CHECK(checked > 100);
  CHECK(b.augment[0].flip == false);
  CHECK(b.intrinsics(0, 0, 2) == data.intrinsics(id.sequence, id.camera)(0, 2));
}

TEST_CASE("dataset: ground truth of the benchmark, absent maps give nothing", "[train][dataset]") {
  DatasetOptions o = synth_options();
  o.load_ground_truth = true;
  o.width = 32;
  o.height = 16;
  const KittiDataset data(o);
  const auto poses = data.ground_truth_poses(1);
  REQUIRE(poses);
  CHECK(poses->size() == static_cast<size_t>(kFrames));
  CHECK(poses->front().isIdentity(0));
  CHECK_FALSE(poses->back().isIdentity(1e-6));
  const auto depth = data.ground_truth_depth(0, 3);
  REQUIRE(depth);
  CHECK(depth->dimension(0) == 16);
  CHECK(depth->dimension(1) == 32);
  const Image16 file = read_png16(synth_root() + "/sequences/00/depth_2/000003.png");
  CHECK((*depth)(5, 9) == static_cast<float>(file.at(11, 19) / 256.0));  // nearest: (2y + 1, 2x + 1)
  const auto mask = data.dynamic_mask(0, 3);
  REQUIRE(mask);
  CHECK(mask->channels == 1);
  CHECK(mask->width == 32);

  const std::string mini = mini_dataset("no_maps", {0, 1, 2});
  const KittiDataset plain(mini_options(mini));
  CHECK_FALSE(plain.ground_truth_poses(0));
  CHECK_FALSE(plain.ground_truth_depth(0, 1));
  CHECK_FALSE(plain.dynamic_mask(0, 1));
  DatasetOptions gt = mini_options(mini);
  gt.load_ground_truth = true;
  CHECK_THAT(error_of([&] { KittiDataset d(gt); }), Catch::Contains(mini + "/poses/00.txt"));
}

TEST_CASE("dataset: a malformed layout gives one line naming the file or folder", "[train][errors]") {
  const std::string gap = mini_dataset("gap", {0, 1, 2, 4, 5});
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(gap)); }),
             Catch::Contains(gap + "/sequences/00/image_2") && Catch::Contains("000003.png is missing"));
  const std::string late = mini_dataset("late", {1, 2, 3});
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(late)); }), Catch::Contains("000000.png is missing"));

  DatasetOptions missing = synth_options();
  missing.sequences = {"00", "07"};
  CHECK_THAT(error_of([&] { KittiDataset d(missing); }),
             Catch::Contains(synth_root() + "/sequences/07") && Catch::Contains("sequence not found"));
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(scratch() + "/nowhere")); }),
             Catch::Contains(scratch() + "/nowhere") && Catch::Contains("root"));

  const std::string nocalib = mini_dataset("nocalib", {0, 1, 2});
  fs::remove(nocalib + "/sequences/00/calib.txt");
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(nocalib)); }), Catch::Contains(nocalib + "/sequences/00/calib.txt"));

  const std::string empty = mini_dataset("empty", {});
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(empty)); }), Catch::Contains(empty + "/sequences/00/image_2") &&
                                                                          Catch::Contains("no .png"));
  DatasetOptions cam3 = mini_options(mini_dataset("cam3", {0, 1, 2}));
  cam3.cameras = {2, 3};
  CHECK_THAT(error_of([&] { KittiDataset d(cam3); }), Catch::Contains(cam3.root + "/sequences/00/image_3"));

  const std::string shortseq = mini_dataset("short", {0, 1});
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(shortseq)); }), Catch::Contains("no training samples"));

  const std::string sizes = mini_dataset("sizes", {0, 1, 2, 3});
  write_png(sizes + "/sequences/00/image_2/000002.png", random_image(kW + 2, kH, 1));
  KittiDataset mixed(mini_options(sizes));
  const std::string bad_frame = sizes + "/sequences/00/image_2/000002.png";
  CHECK_THAT(error_of([&] { mixed.load_frame(0, 2, 2); }), Catch::Contains(bad_frame) && Catch::Contains("66x32"));
  Batch<float> batch;
  CHECK_THAT(error_of([&] { mixed.load_batch({0}, nullptr, 0, 0, batch); }), Catch::Contains(bad_frame));

  const std::string badpng = mini_dataset("badpng", {0, 1, 2});
  write_file_atomic(badpng + "/sequences/00/image_2/000001.png", "not a png at all");
  KittiDataset corrupt(mini_options(badpng));
  CHECK_THAT(error_of([&] { corrupt.load_frame(0, 2, 1); }), Catch::Contains(badpng + "/sequences/00/image_2/000001.png"));
  write_file_atomic(badpng + "/sequences/00/image_2/000000.png", "not a png either");
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(badpng)); }),
             Catch::Contains(badpng + "/sequences/00/image_2/000000.png"));

  const std::string odd = mini_dataset("odd", {0, 1, 2});
  write_file_atomic(odd + "/sequences/00/image_2/frame.png", "x");
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(odd)); }), Catch::Contains("'frame.png' is not a frame name"));

  const std::string badcalib = mini_dataset("badcalib", {0, 1, 2});
  write_file_atomic(badcalib + "/sequences/00/calib.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n");
  CHECK_THAT(error_of([&] { KittiDataset d(mini_options(badcalib)); }),
             Catch::Contains(badcalib + "/sequences/00/calib.txt") && Catch::Contains("P2"));
}
