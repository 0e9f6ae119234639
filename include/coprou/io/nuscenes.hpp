// nuScenes: the official metadata tables (DATAROOT/VERSION/<table>.json, each a JSON array of
// records), read and checked, and a scene's camera video (key frames and sweeps) with the
// camera-to-world pose of every frame. docs/datasets.md describes the import that uses it.
//
// Facts of the schema used here (nuScenes devkit documentation):
//   scene:             token, log_token, nbr_samples, first_sample_token, last_sample_token, name, description
//   sample:            token, timestamp (µs), scene_token, prev, next
//   sample_data:       token, sample_token, ego_pose_token, calibrated_sensor_token, filename (relative to
//                      DATAROOT), fileformat, is_key_frame, width, height, timestamp, prev, next
//   ego_pose:          token, translation [x y z], rotation [w x y z] (ego → world), timestamp
//   calibrated_sensor: token, sensor_token, translation, rotation [w x y z] (sensor → ego),
//                      camera_intrinsic (3×3; [] for sensors that are not cameras)
//   sensor:            token, channel (CAM_FRONT, …), modality
//   log:               token, logfile, vehicle, date_captured, location
// "" is "no token" (the ends of prev/next chains). Camera frames follow the same axes as KITTI's
// (x right, y down, z forward), so camera-to-world = ego_pose ∘ calibrated_sensor needs no change.
#pragma once

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <functional>
#include <map>
#include <set>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"

namespace coprou {
namespace nuscenes {

/// The tolerance on |q| − 1 of a table's rotation quaternion.
constexpr double kUnitQuaternionTolerance = 1e-6;

struct SceneRecord {
  std::string token, log_token, name, description, first_sample_token, last_sample_token;
  long long nbr_samples = 0;
};
struct SampleRecord {
  std::string token, scene_token, prev, next;
  long long timestamp = 0;
};
struct SampleDataRecord {
  std::string token, sample_token, ego_pose_token, calibrated_sensor_token, filename, fileformat, prev, next;
  bool is_key_frame = false;
  long long timestamp = 0, width = 0, height = 0;
};
struct EgoPoseRecord {
  std::string token;
  Eigen::Matrix4d ego_to_world = Eigen::Matrix4d::Identity();
  long long timestamp = 0;
};
struct CalibratedSensorRecord {
  std::string token, sensor_token;
  Eigen::Matrix4d sensor_to_ego = Eigen::Matrix4d::Identity();
  bool has_intrinsic = false;
  Eigen::Matrix3d intrinsic = Eigen::Matrix3d::Zero();
};
struct SensorRecord {
  std::string token, channel, modality;
};
struct LogRecord {
  std::string token, logfile, vehicle, date_captured, location;
};

namespace detail {

/// One record of a table, with accessors that fail with one line naming the file, the record
/// (its token once known) and the key.
class Record {
 public:
  Record(const nlohmann::json& j, const std::string& file, size_t index) : j_(j), file_(file), index_(index) {
    if (!j_.is_object()) fail(file_, ": record ", index_, ": not a JSON object");
    token_ = str("token", false);
  }
  const std::string& token() const { return token_; }
  [[noreturn]] void bad(const std::string& key, const std::string& what) const {
    if (token_.empty()) fail(file_, ": record ", index_, ": key '", key, "' ", what);
    fail(file_, ": token '", token_, "': key '", key, "' ", what);
  }
  const nlohmann::json& at(const std::string& key) const {
    auto it = j_.find(key);
    if (it == j_.end()) bad(key, "is missing");
    return *it;
  }
  std::string str(const std::string& key, bool may_be_empty = true) const {
    const auto& v = at(key);
    if (!v.is_string()) bad(key, "must be a string");
    std::string s = v.get<std::string>();
    if (!may_be_empty && s.empty()) bad(key, "must not be empty");
    return s;
  }
  long long integer(const std::string& key) const {
    const auto& v = at(key);
    if (!v.is_number_integer()) bad(key, "must be an integer");
    return v.get<long long>();
  }
  bool boolean(const std::string& key) const {
    const auto& v = at(key);
    if (!v.is_boolean()) bad(key, "must be true or false");
    return v.get<bool>();
  }
  /// An array of `n` finite numbers.
  std::vector<double> numbers(const std::string& key, size_t n) const {
    const auto& v = at(key);
    if (!v.is_array() || v.size() != n) bad(key, "must be an array of " + std::to_string(n) + " numbers");
    std::vector<double> out;
    for (const auto& x : v) {
      if (!x.is_number() || !std::isfinite(x.get<double>())) bad(key, "must hold finite numbers");
      out.push_back(x.get<double>());
    }
    return out;
  }
  /// translation [x y z] and rotation [w x y z] (a unit quaternion) as a rigid 4×4 matrix.
  Eigen::Matrix4d rigid(const std::string& translation, const std::string& rotation) const {
    const std::vector<double> t = numbers(translation, 3), q = numbers(rotation, 4);
    Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
    const double norm = quat.norm();
    if (!(std::abs(norm - 1) <= kUnitQuaternionTolerance))
      bad(rotation, "is not a unit quaternion (norm " + std::to_string(norm) + ")");
    quat.coeffs() /= norm;
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() = quat.toRotationMatrix();
    T.topRightCorner<3, 1>() = Eigen::Vector3d(t[0], t[1], t[2]);
    return T;
  }

 private:
  const nlohmann::json& j_;
  const std::string& file_;
  size_t index_;
  std::string token_;
};

/// Which records of a table to keep (all when empty): the large tables (sample_data, ego_pose) are
/// filtered while they are parsed, so only the camera's records are ever held in memory.
using RecordFilter = std::function<bool(const nlohmann::json&)>;

inline nlohmann::json read_table_json(const std::string& file, const RecordFilter& keep = {}) {
  std::string text;
  try {
    text = read_file_text(file);
  } catch (const Error&) {
    fail(file, ": missing table (cannot open for reading)");
  }
  nlohmann::json::parser_callback_t filter = nullptr;
  if (keep)
    filter = [&keep](int depth, nlohmann::json::parse_event_t event, nlohmann::json& parsed) {
      return !(depth == 1 && event == nlohmann::json::parse_event_t::object_end) || keep(parsed);
    };
  nlohmann::json j = nlohmann::json::parse(text, filter, false);
  if (j.is_discarded()) fail(file, ": not valid JSON");
  if (!j.is_array()) fail(file, ": a nuScenes table must be a JSON array of records");
  return j;
}

/// Reads one table into `out` (token → record), refusing a token that appears twice.
template <typename Rec, typename Make>
void read_table(const std::string& file, std::unordered_map<std::string, Rec>& out, Make&& make,
                std::vector<std::string>* order = nullptr, const RecordFilter& keep = {}) {
  const nlohmann::json j = read_table_json(file, keep);
  out.reserve(j.size());
  for (size_t i = 0; i < j.size(); ++i) {
    const Record r(j[i], file, i);  // i counts the kept records
    Rec rec = make(r);
    rec.token = r.token();
    if (!out.emplace(r.token(), std::move(rec)).second) fail(file, ": token '", r.token(), "' appears twice");
    if (order) order->push_back(r.token());
  }
}

inline bool mentions_night(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s.find("night") != std::string::npos;
}

}  // namespace detail

/// The seven tables of one version, checked record by record (keys, types, unit quaternions,
/// unique tokens); references between tables are checked where they are followed.
struct Tables {
  std::string dataroot, version, dir;
  std::vector<std::string> scene_order;  ///< scene tokens in scene.json order
  std::unordered_map<std::string, SceneRecord> scenes;
  std::unordered_map<std::string, SampleRecord> samples;
  std::unordered_map<std::string, SampleDataRecord> sample_data;
  std::unordered_map<std::string, EgoPoseRecord> ego_poses;
  std::unordered_map<std::string, CalibratedSensorRecord> calibrated_sensors;
  std::unordered_map<std::string, SensorRecord> sensors;
  std::unordered_map<std::string, LogRecord> logs;
  std::unordered_map<std::string, std::vector<std::string>> key_frames_of_sample;  ///< sample → its sample_data

  std::string file(const std::string& table) const { return dir + "/" + table + ".json"; }

  /// `token` of `table`, or one line naming the referring record, its key and the missing token.
  template <typename Rec>
  const Rec& get(const std::unordered_map<std::string, Rec>& map, const std::string& table, const std::string& token,
                 const std::string& from_table, const std::string& from_token, const std::string& key) const {
    auto it = map.find(token);
    if (it == map.end())
      fail(file(from_table), ": token '", from_token, "': ", key, " '", token, "' is not in ", table, ".json");
    return it->second;
  }
};

/// Reads the tables; with `camera` non-empty only the sample_data of that channel and the ego
/// poses those name are kept (and checked).
inline Tables read_tables(const std::string& dataroot, const std::string& version, const std::string& camera = "") {
  Tables t;
  t.dataroot = dataroot;
  t.version = version;
  t.dir = dataroot + "/" + version;
  std::error_code ec;
  if (!std::filesystem::is_directory(t.dir, ec))
    fail(t.dir, ": no such folder (the tables of version '", version, "' under the dataroot)");
  using detail::Record;
  detail::read_table(t.file("log"), t.logs, [](const Record& r) {
    return LogRecord{"", r.str("logfile"), r.str("vehicle"), r.str("date_captured"), r.str("location")};
  });
  detail::read_table(t.file("sensor"), t.sensors,
                     [](const Record& r) { return SensorRecord{"", r.str("channel", false), r.str("modality")}; });
  detail::read_table(t.file("calibrated_sensor"), t.calibrated_sensors, [](const Record& r) {
    CalibratedSensorRecord c;
    c.sensor_token = r.str("sensor_token", false);
    c.sensor_to_ego = r.rigid("translation", "rotation");
    const nlohmann::json& K = r.at("camera_intrinsic");
    if (!K.is_array() || (!K.empty() && K.size() != 3)) r.bad("camera_intrinsic", "must be [] or a 3x3 array");
    c.has_intrinsic = !K.empty();
    for (size_t i = 0; i < K.size(); ++i) {
      if (!K[i].is_array() || K[i].size() != 3) r.bad("camera_intrinsic", "must be [] or a 3x3 array");
      for (size_t j = 0; j < 3; ++j) {
        if (!K[i][j].is_number()) r.bad("camera_intrinsic", "must hold numbers");
        c.intrinsic(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = K[i][j].get<double>();
      }
    }
    return c;
  });
  std::set<std::string> camera_calibrations;  // of `camera`
  for (const auto& kv : t.calibrated_sensors) {
    auto sensor = t.sensors.find(kv.second.sensor_token);
    if (sensor != t.sensors.end() && sensor->second.channel == camera) camera_calibrations.insert(kv.first);
  }
  detail::read_table(
      t.file("scene"), t.scenes,
      [](const Record& r) {
        SceneRecord s;
        s.log_token = r.str("log_token", false);
        s.name = r.str("name", false);
        s.description = r.str("description");
        s.first_sample_token = r.str("first_sample_token", false);
        s.last_sample_token = r.str("last_sample_token", false);
        s.nbr_samples = r.integer("nbr_samples");
        return s;
      },
      &t.scene_order);
  detail::read_table(t.file("sample"), t.samples, [](const Record& r) {
    return SampleRecord{"", r.str("scene_token", false), r.str("prev"), r.str("next"), r.integer("timestamp")};
  });
  detail::read_table(t.file("sample_data"), t.sample_data, [](const Record& r) {
    SampleDataRecord d;
    d.sample_token = r.str("sample_token", false);
    d.ego_pose_token = r.str("ego_pose_token", false);
    d.calibrated_sensor_token = r.str("calibrated_sensor_token", false);
    d.filename = r.str("filename", false);
    d.fileformat = r.str("fileformat");
    d.is_key_frame = r.boolean("is_key_frame");
    d.width = r.integer("width");
    d.height = r.integer("height");
    d.timestamp = r.integer("timestamp");
    d.prev = r.str("prev");
    d.next = r.str("next");
    return d;
  }, nullptr, [&](const nlohmann::json& rec) {
    // kept: the camera's records, and those whose calibrated_sensor_token is missing or dangling (to be reported)
    auto it = rec.find("calibrated_sensor_token");
    if (camera.empty() || it == rec.end() || !it->is_string()) return true;
    const std::string& cs = it->get_ref<const std::string&>();
    return camera_calibrations.count(cs) > 0 || t.calibrated_sensors.count(cs) == 0;
  });
  std::set<std::string> used_ego_poses;
  for (const auto& kv : t.sample_data) used_ego_poses.insert(kv.second.ego_pose_token);
  detail::read_table(t.file("ego_pose"), t.ego_poses, [](const Record& r) {
    EgoPoseRecord e;
    e.ego_to_world = r.rigid("translation", "rotation");
    e.timestamp = r.integer("timestamp");
    return e;
  }, nullptr, [&](const nlohmann::json& rec) {
    auto it = rec.find("token");
    return camera.empty() || it == rec.end() || !it->is_string() || used_ego_poses.count(it->get<std::string>()) > 0;
  });
  for (const auto& kv : t.sample_data)
    if (kv.second.is_key_frame) t.key_frames_of_sample[kv.second.sample_token].push_back(kv.first);
  for (auto& kv : t.key_frames_of_sample) std::sort(kv.second.begin(), kv.second.end());  // hash order is not ours
  return t;
}

inline bool is_night(const SceneRecord& s) { return detail::mentions_night(s.description); }

/// One frame of a scene's camera video.
struct CameraFrame {
  const SampleDataRecord* data = nullptr;
  Eigen::Matrix4d camera_to_world = Eigen::Matrix4d::Identity();  ///< ego_pose ∘ calibrated_sensor
};

/// A scene's camera video: its frames (key frames and sweeps) in timestamp order, from the key
/// frame of the first sample to the key frame of the last, and the camera's intrinsics.
struct SceneVideo {
  const SceneRecord* scene = nullptr;
  const LogRecord* log = nullptr;
  std::vector<CameraFrame> frames;
  Eigen::Matrix3d intrinsic = Eigen::Matrix3d::Zero();
  long long width = 0, height = 0;  ///< of the camera images
  int key_frames = 0;
};

/// Follows `camera`'s sample_data chain through `scene`: start at the first sample's key frame of
/// that channel, then `next` up to the key frame of the last sample (or until `next` is "" or
/// belongs to another scene). A sample's timestamp is its LIDAR_TOP sweep's, not the camera's, so
/// the end is found by the key frame, not by time. Errors (one line each, naming the file and token): a dangling token, a chain that
/// returns to a frame (a cycle) or whose prev does not point back, timestamps that do not
/// increase, a frame of another channel, a chain that ends before the last sample, a key-frame
/// count other than nbr_samples, a camera without intrinsics or whose calibration changes.
inline SceneVideo scene_video(const Tables& t, const std::string& scene_token, const std::string& camera) {
  const SceneRecord& scene = t.get(t.scenes, "scene", scene_token, "scene", scene_token, "token");
  SceneVideo v;
  v.scene = &scene;
  v.log = &t.get(t.logs, "log", scene.log_token, "scene", scene.token, "log_token");
  const SampleRecord& first = t.get(t.samples, "sample", scene.first_sample_token, "scene", scene.token, "first_sample_token");
  const SampleRecord& last = t.get(t.samples, "sample", scene.last_sample_token, "scene", scene.token, "last_sample_token");
  for (const SampleRecord* s : {&first, &last})
    if (s->scene_token != scene.token)
      fail(t.file("sample"), ": token '", s->token, "': scene_token '", s->scene_token, "' is not its scene '", scene.name,
           "' (", scene.token, ")");
  auto channel_of = [&](const SampleDataRecord& d) -> const std::string& {
    const auto& cs = t.get(t.calibrated_sensors, "calibrated_sensor", d.calibrated_sensor_token, "sample_data", d.token,
                           "calibrated_sensor_token");
    return t.get(t.sensors, "sensor", cs.sensor_token, "calibrated_sensor", cs.token, "sensor_token").channel;
  };
  const SampleDataRecord* cur = nullptr;
  auto kf = t.key_frames_of_sample.find(first.token);
  if (kf != t.key_frames_of_sample.end())
    for (const std::string& tok : kf->second) {
      const SampleDataRecord& d = t.sample_data.at(tok);
      if (channel_of(d) != camera) continue;
      if (cur) fail(t.file("sample_data"), ": sample '", first.token, "' has two ", camera, " key frames ('", cur->token, "', '", tok, "')");
      cur = &d;
    }
  if (!cur)
    fail(t.file("sample_data"), ": no ", camera, " key frame for sample '", first.token, "', the first sample of scene '",
         scene.name, "'");
  const std::string& calib_token = cur->calibrated_sensor_token;
  const CalibratedSensorRecord& calib = t.calibrated_sensors.at(calib_token);
  if (!calib.has_intrinsic)
    fail(t.file("calibrated_sensor"), ": token '", calib.token, "': the ", camera, " calibration has no camera_intrinsic");
  v.intrinsic = calib.intrinsic;
  v.width = cur->width;
  v.height = cur->height;
  std::set<std::string> visited;
  while (true) {
    const SampleDataRecord& d = *cur;
    if (channel_of(d) != camera)
      fail(t.file("sample_data"), ": token '", d.token, "': in the ", camera, " chain of scene '", scene.name,
           "' but of channel '", channel_of(d), "'");
    if (d.calibrated_sensor_token != calib_token)
      fail(t.file("sample_data"), ": token '", d.token, "': the ", camera, " calibration changes within scene '", scene.name,
           "' ('", d.calibrated_sensor_token, "' after '", calib_token, "')");
    if (d.width != v.width || d.height != v.height)
      fail(t.file("sample_data"), ": token '", d.token, "': image size ", d.width, "x", d.height, " differs from the scene's ",
           v.width, "x", v.height);
    const EgoPoseRecord& ego = t.get(t.ego_poses, "ego_pose", d.ego_pose_token, "sample_data", d.token, "ego_pose_token");
    v.frames.push_back({&d, ego.ego_to_world * calib.sensor_to_ego});
    v.key_frames += d.is_key_frame;
    visited.insert(d.token);
    if (d.next.empty() || (d.is_key_frame && d.sample_token == last.token)) break;
    const SampleDataRecord& n = t.get(t.sample_data, "sample_data", d.next, "sample_data", d.token, "next");
    if (visited.count(n.token))
      fail(t.file("sample_data"), ": token '", d.token, "': next '", n.token, "' was already visited (a cycle in the ", camera,
           " chain of scene '", scene.name, "')");
    if (n.prev != d.token)
      fail(t.file("sample_data"), ": token '", n.token, "': prev is '", n.prev, "', not '", d.token,
           "' that names it as next (a broken chain)");
    const SampleRecord& ns = t.get(t.samples, "sample", n.sample_token, "sample_data", n.token, "sample_token");
    if (ns.scene_token != scene.token) break;
    if (n.timestamp <= d.timestamp)
      fail(t.file("sample_data"), ": token '", n.token, "': timestamp ", n.timestamp, " does not increase (previous frame '",
           d.token, "' at ", d.timestamp, ")");
    cur = &n;
  }
  const SampleDataRecord& end = *v.frames.back().data;
  if (!(end.is_key_frame && end.sample_token == last.token))
    fail(t.file("sample_data"), ": token '", end.token, "': the ", camera, " chain of scene '", scene.name,
         "' ends before the key frame of its last sample '", last.token, "'");
  if (v.key_frames != scene.nbr_samples)
    fail(t.file("scene"), ": token '", scene.token, "': nbr_samples is ", scene.nbr_samples, " but the ", camera, " chain has ",
         v.key_frames, " key frames");
  return v;
}

}  // namespace nuscenes
}  // namespace coprou
