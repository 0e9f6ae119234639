// `coprou synth --layout nuscenes`: synthetic scenes written as a nuScenes dataset (the official
// tables under OUT/VERSION/, JPEG images under OUT/samples/ and OUT/sweeps/), so that the importer
// can be tested where no nuScenes data is reachable. Per scene: the synthetic street world of
// coprou synth, a 12 Hz CAM_FRONT video (every 6th frame a key frame with its sample, sweeps in
// between, one trailing sweep after the last sample that the import must drop), a LIDAR_TOP
// channel on the key frames, a camera mounted on the ego vehicle with a non-trivial rotation and
// translation, and the ego trajectory that follows from the synthetic camera poses:
//   ego_to_world_t = W · C_t · M⁻¹   (C_t the synthetic camera-to-world, M camera → ego, W a
//   synthetic-world → global map with z up), so the imported camera poses are C_0⁻¹ C_t exactly.
// The last scene is a night scene (darker images, "Night" in its description). Scene names are
// official ones (even scenes from the train list, odd from val) so that --split can be tested.
#pragma once

#include <cstdio>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/nuscenes_splits.hpp"
#include "coprou/synth/dataset.hpp"

namespace coprou {
namespace synth {

struct NuscenesFixtureOptions {
  std::string out, version = "v1.0-trainval";
  int scenes = 4, frames = 20, width = 160, height = 90, moving_objects = 2;
  uint64_t seed = 0;
};

constexpr int kKeyFrameEvery = 6;            ///< 12 Hz camera, 2 Hz samples (nuScenes)
constexpr long long kFramePeriodUs = 83333;  ///< 1/12 s in microseconds (plus a small jitter)
/// A sample's timestamp is its lidar sweep's, which precedes the camera's key frame (as in nuScenes).
constexpr long long kLidarLeadUs = 4500;

/// What the import of one fixture scene must reproduce.
struct FixtureScene {
  std::string name, description, token;
  bool night = false;
  Eigen::Matrix3d K;                       ///< camera_intrinsic at width × height
  std::vector<long long> timestamps;       ///< every camera frame, µs (the trailing sweep included)
  std::vector<Eigen::Matrix4d> camera_to_world;  ///< C_t of the synthetic world (the trailing sweep included)
  int imported_frames = 0;                 ///< frames up to the last key frame
};

inline void validate(const NuscenesFixtureOptions& o) {
  check(!o.out.empty(), "synth: --out must name a directory");
  check(o.scenes >= 1 && o.scenes <= 100, "synth: --sequences must be between 1 and 100 with --layout nuscenes (got ", o.scenes, ")");
  check(o.frames >= kKeyFrameEvery + 1 && o.frames <= 10000, "synth: --frames must be between ", kKeyFrameEvery + 1,
        " and 10000 with --layout nuscenes (got ", o.frames, ")");
  check(o.width >= 16 && o.width <= 4096 && o.height >= 16 && o.height <= 4096,
        "synth: --width and --height must be between 16 and 4096 (got ", o.width, "x", o.height, ")");
}

namespace fixture_detail {

inline SynthOptions synth_options(const NuscenesFixtureOptions& o) {
  SynthOptions s;
  s.out = o.out;
  s.width = o.width;
  s.height = o.height;
  s.frames = o.frames;
  s.seed = o.seed;
  s.moving_objects = o.moving_objects;
  s.speed_min = 0.4;  // metres per frame at 12 Hz: about 5 to 11 m/s
  s.speed_max = 0.9;
  return s;
}

/// The camera → ego mount: camera z forward along ego x, camera x right along −y, camera y down
/// along −z (nuScenes' ego frame: x forward, y left, z up), tilted by a small extra rotation.
inline Eigen::Matrix4d camera_mount() {
  Eigen::Matrix3d base;
  base << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
  M.topLeftCorner<3, 3>() = base * Eigen::AngleAxisd(0.031, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  M.topRightCorner<3, 1>() = Eigen::Vector3d(1.7007, 0.0159, 1.5110);
  return M;
}

/// Synthetic world (x right, y down, z forward) → a global map frame with z up, offset per scene.
inline Eigen::Matrix4d world_to_global(int scene) {
  Eigen::Matrix4d W = Eigen::Matrix4d::Identity();
  W.topLeftCorner<3, 3>() << 1, 0, 0, 0, 0, 1, 0, -1, 0;
  W.topRightCorner<3, 1>() = Eigen::Vector3d(411.3 + 37.1 * scene, 1180.9 - 12.7 * scene, 0.0);
  return W;
}

inline std::string token(uint64_t seed, uint64_t kind, int scene, int index) {
  const uint64_t a = hash64(hash64(seed, kind), static_cast<uint64_t>(scene) * 1000003ull + static_cast<uint64_t>(index));
  const uint64_t b = hash64(a, 0x70CE);
  char buf[40];
  std::snprintf(buf, sizeof buf, "%016llx%016llx", static_cast<unsigned long long>(a), static_cast<unsigned long long>(b));
  return buf;
}

enum Kind : uint64_t { kScene = 1, kSample, kCamData, kLidarData, kCamEgo, kLidarEgo, kCamCalib, kLidarCalib, kLog };

inline nlohmann::json rigid_json(const Eigen::Matrix4d& T, nlohmann::json j) {
  const Eigen::Quaterniond q(Eigen::Matrix3d(T.topLeftCorner<3, 3>()));
  j["translation"] = {T(0, 3), T(1, 3), T(2, 3)};
  j["rotation"] = {q.w(), q.x(), q.y(), q.z()};
  return j;
}

}  // namespace fixture_detail

/// The scenes of the fixture with what their import must give (no rendering).
inline std::vector<FixtureScene> nuscenes_fixture_scenes(const NuscenesFixtureOptions& o) {
  validate(o);
  const std::vector<std::string> train = nuscenes::official_split("train"), val = nuscenes::official_split("val");
  const SynthOptions so = fixture_detail::synth_options(o);
  std::vector<FixtureScene> out;
  for (int k = 0; k < o.scenes; ++k) {
    FixtureScene s;
    s.name = k % 2 == 0 ? train[static_cast<size_t>(k / 2)] : val[static_cast<size_t>(k / 2)];
    s.night = o.scenes >= 2 && k == o.scenes - 1;
    s.description = s.night ? "Night, synthetic street, parked cars" : "Synthetic street, parked cars, day";
    s.token = fixture_detail::token(o.seed, fixture_detail::kScene, k, 0);
    s.K << 1266.417203046554 * o.width / 1600.0, 0, 816.2670197447984 * o.width / 1600.0, 0,
        1266.417203046554 * o.width / 1600.0, 491.50706579294757 * o.height / 900.0, 0, 0, 1;
    const World world = generate_world(scene_params(so, k));
    const long long base = 1531883530412467LL + 3600000000LL * k;
    for (int t = 0; t < o.frames; ++t) {
      s.timestamps.push_back(base + kFramePeriodUs * t + (t * 7919) % 13);
      const CameraPose& c = world.cameras[static_cast<size_t>(t)];
      s.camera_to_world.push_back(to_homogeneous(c.R, c.p));
    }
    s.imported_frames = (o.frames - 1) / kKeyFrameEvery * kKeyFrameEvery + 1;
    out.push_back(std::move(s));
  }
  return out;
}

/// Renders and writes the fixture: OUT/VERSION/{scene,sample,sample_data,ego_pose,
/// calibrated_sensor,sensor,log}.json, OUT/samples/CAM_FRONT/*.jpg, OUT/sweeps/CAM_FRONT/*.jpg.
inline std::vector<FixtureScene> write_nuscenes_fixture(const NuscenesFixtureOptions& o,
                                                        const SynthProgress& progress = {}) {
  using namespace fixture_detail;
  const std::vector<FixtureScene> scenes = nuscenes_fixture_scenes(o);
  const SynthOptions so = synth_options(o);
  const std::string tables = o.out + "/" + o.version;
  dataset_detail::make_dir(tables);
  dataset_detail::make_dir(o.out + "/samples/CAM_FRONT");
  dataset_detail::make_dir(o.out + "/sweeps/CAM_FRONT");
  nlohmann::json scene_t = nlohmann::json::array(), sample_t = nlohmann::json::array(), data_t = nlohmann::json::array(),
                 ego_t = nlohmann::json::array(), calib_t = nlohmann::json::array(), log_t = nlohmann::json::array();
  const std::string cam_sensor = token(o.seed, 100, 0, 0), lidar_sensor = token(o.seed, 101, 0, 0);
  const nlohmann::json sensor_t = {{{"token", cam_sensor}, {"channel", "CAM_FRONT"}, {"modality", "camera"}},
                                   {{"token", lidar_sensor}, {"channel", "LIDAR_TOP"}, {"modality", "lidar"}}};
  const Eigen::Matrix4d M = camera_mount(), M_inv = M.inverse();
  for (int k = 0; k < o.scenes; ++k) {
    const FixtureScene& s = scenes[static_cast<size_t>(k)];
    const Eigen::Matrix4d W = world_to_global(k);
    const std::string logfile = "n015-2018-07-24-11-22-45+0800-synth" + std::to_string(k);
    log_t.push_back({{"token", token(o.seed, kLog, k, 0)}, {"logfile", logfile}, {"vehicle", "n015"},
                     {"date_captured", "2018-07-24"}, {"location", k % 2 ? "boston-seaport" : "singapore-onenorth"}});
    const std::string cam_calib = token(o.seed, kCamCalib, k, 0), lidar_calib = token(o.seed, kLidarCalib, k, 0);
    nlohmann::json K = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) K.push_back({s.K(r, 0), s.K(r, 1), s.K(r, 2)});
    calib_t.push_back(rigid_json(M, {{"token", cam_calib}, {"sensor_token", cam_sensor}, {"camera_intrinsic", K}}));
    Eigen::Matrix4d lidar = Eigen::Matrix4d::Identity();
    lidar.topRightCorner<3, 1>() = Eigen::Vector3d(0.94, 0.0, 1.84);
    calib_t.push_back(rigid_json(
        lidar, {{"token", lidar_calib}, {"sensor_token", lidar_sensor}, {"camera_intrinsic", nlohmann::json::array()}}));

    const int samples = (s.imported_frames - 1) / kKeyFrameEvery + 1;
    auto sample_tok = [&](int i) { return i < 0 || i >= samples ? std::string() : token(o.seed, kSample, k, i); };
    for (int i = 0; i < samples; ++i)
      sample_t.push_back({{"token", sample_tok(i)}, {"timestamp", s.timestamps[static_cast<size_t>(i * kKeyFrameEvery)] - kLidarLeadUs},
                          {"scene_token", s.token}, {"prev", sample_tok(i - 1)}, {"next", sample_tok(i + 1)}});
    scene_t.push_back({{"token", s.token}, {"log_token", token(o.seed, kLog, k, 0)}, {"nbr_samples", samples},
                       {"first_sample_token", sample_tok(0)}, {"last_sample_token", sample_tok(samples - 1)},
                       {"name", s.name}, {"description", s.description}});
    auto cam_tok = [&](int t) { return t < 0 || t >= o.frames ? std::string() : token(o.seed, kCamData, k, t); };
    std::vector<nlohmann::json> cam_records;
    for (int t = 0; t < o.frames; ++t) {
      const bool key = t % kKeyFrameEvery == 0 && t < s.imported_frames;
      const int sample = std::min(samples - 1, (t + kKeyFrameEvery - 1) / kKeyFrameEvery);  // sweeps: the next sample
      const long long ts = s.timestamps[static_cast<size_t>(t)];
      const std::string file = std::string(key ? "samples" : "sweeps") + "/CAM_FRONT/" + logfile + "__CAM_FRONT__" +
                               std::to_string(ts) + ".jpg";
      const Eigen::Matrix4d ego = W * s.camera_to_world[static_cast<size_t>(t)] * M_inv;
      ego_t.push_back(rigid_json(ego, {{"token", token(o.seed, kCamEgo, k, t)}, {"timestamp", ts}}));
      cam_records.push_back({{"token", cam_tok(t)}, {"sample_token", sample_tok(sample)},
                             {"ego_pose_token", token(o.seed, kCamEgo, k, t)}, {"calibrated_sensor_token", cam_calib},
                             {"timestamp", ts}, {"fileformat", "jpg"}, {"is_key_frame", key},
                             {"height", o.height}, {"width", o.width}, {"filename", file},
                             {"prev", cam_tok(t - 1)}, {"next", cam_tok(t + 1)}});
    }
    // the lidar's key frames first, the camera's in reverse: the import follows tokens, not file order
    auto lidar_tok = [&](int i) { return i < 0 || i >= samples ? std::string() : token(o.seed, kLidarData, k, i); };
    for (int i = 0; i < samples; ++i) {
      const long long ts = s.timestamps[static_cast<size_t>(i * kKeyFrameEvery)] - kLidarLeadUs;
      const Eigen::Matrix4d ego = W * s.camera_to_world[static_cast<size_t>(i * kKeyFrameEvery)] * M_inv;
      ego_t.push_back(rigid_json(ego, {{"token", token(o.seed, kLidarEgo, k, i)}, {"timestamp", ts}}));
      data_t.push_back({{"token", lidar_tok(i)}, {"sample_token", sample_tok(i)},
                        {"ego_pose_token", token(o.seed, kLidarEgo, k, i)}, {"calibrated_sensor_token", lidar_calib},
                        {"timestamp", ts}, {"fileformat", "pcd"}, {"is_key_frame", true}, {"height", 0}, {"width", 0},
                        {"filename", "samples/LIDAR_TOP/" + logfile + "__LIDAR_TOP__" + std::to_string(ts) + ".pcd.bin"},
                        {"prev", lidar_tok(i - 1)}, {"next", lidar_tok(i + 1)}});
    }
    for (auto it = cam_records.rbegin(); it != cam_records.rend(); ++it) data_t.push_back(*it);

    const World world = generate_world(scene_params(so, k));
    const Mat3<double> Kr = s.K;
    parallel_for(o.frames, [&](int64_t t) {
      Frame f;
      render_frame(world, static_cast<int>(t), world.cameras[static_cast<size_t>(t)], Kr, s.night ? 0.25 : 1.0, f);
      Image8 rgb;
      rgb.width = f.width;
      rgb.height = f.height;
      rgb.channels = 3;
      rgb.pixels = std::move(f.rgb);
      write_jpeg(o.out + "/" + cam_records[static_cast<size_t>(t)]["filename"].get<std::string>(), rgb, 90);
    });
    if (progress) progress(k, o.frames, o.frames);
  }
  const std::pair<const char*, const nlohmann::json*> files[] = {
      {"scene", &scene_t}, {"sample", &sample_t},   {"sample_data", &data_t}, {"ego_pose", &ego_t},
      {"calibrated_sensor", &calib_t}, {"sensor", &sensor_t}, {"log", &log_t}};
  for (const auto& f : files) write_file_atomic(tables + "/" + f.first + ".json", f.second->dump(1) + "\n");
  return scenes;
}

}  // namespace synth
}  // namespace coprou
