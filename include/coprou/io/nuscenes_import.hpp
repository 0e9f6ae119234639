// `coprou nuscenes-import`: nuScenes scenes (their camera videos, key frames and sweeps) written
// in the KITTI odometry layout (SPEC §5), one sequence per scene:
//   OUT/sequences/NN/image_2/%06d.png  the decoded JPEG, resized (bilinear) to the output size
//   OUT/sequences/NN/calib.txt         P0..P3 = K[I|0], K = camera_intrinsic scaled to the output size
//   OUT/sequences/NN/times.txt         seconds since the scene's first frame (exact: µs / 1e6)
//   OUT/poses/NN.txt                   camera-to-world relative to the first frame (G_0 = I)
//   OUT/scenes.json                    NN → scene name, token, description, location, frames
// Everything is read and checked before anything is written, and the output is built in a
// temporary folder beside OUT that is renamed to OUT at the end: a failure leaves no OUT.
#pragma once

#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/parse.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/nuscenes.hpp"
#include "coprou/io/nuscenes_splits.hpp"

namespace coprou {
namespace nuscenes {

struct ImportOptions {
  std::string dataroot, version = "v1.0-trainval", camera = "CAM_FRONT", out;
  /// '+'-joined items, each train, val, test, paper-val, paper-test or a comma list of scene
  /// names; empty: every scene of scene.json, in its order.
  std::string split;
  std::string split_file;  ///< scene names, one a line ('#' comments), after those of `split`
  int width = 416, height = 256;
  bool keep_night = false;
};

/// A selected scene and where it goes.
struct Selected {
  std::string sequence, split;  ///< "NN"; the split item that named it
  SceneVideo video;
};

namespace import_detail {

inline std::vector<std::string> read_name_file(const std::string& path) {
  std::vector<std::string> names;
  const std::string text = read_file_text(path);
  size_t pos = 0;
  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) nl = text.size();
    std::string line = text.substr(pos, nl - pos);
    pos = nl + 1;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    const size_t a = line.find_first_not_of(" \t\r"), b = line.find_last_not_of(" \t\r");
    if (a != std::string::npos) names.push_back(line.substr(a, b - a + 1));
  }
  if (names.empty()) fail(path, ": no scene names (--split-file)");
  return names;
}

inline std::string sequence_name(size_t index, size_t count) {
  int digits = 2;
  for (size_t n = count > 0 ? count - 1 : 0; n >= 100; n /= 10) ++digits;
  char buf[24];
  std::snprintf(buf, sizeof buf, "%0*zu", digits, index);
  return buf;
}

inline std::string number_line(const char* key, const Eigen::Matrix<double, 3, 4>& M) {
  std::string s = key;
  char buf[40];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) {
      std::snprintf(buf, sizeof buf, " %.16e", M(r, c));  // 17 significant digits: the double itself
      s += buf;
    }
  return s + "\n";
}

/// Seconds since the first frame, written from the integer microseconds (so it is exact).
inline std::string seconds_line(long long micros) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%lld.%06lld\n", micros / 1000000, micros % 1000000);
  return buf;
}

}  // namespace import_detail

/// The intrinsics of the output images: row 0 of K times out_w / w, row 1 times out_h / h (SPEC §2).
inline Eigen::Matrix3d scaled_intrinsics(const Eigen::Matrix3d& K, long long w, long long h, int out_w, int out_h) {
  Eigen::Matrix3d S = K;
  S.row(0) *= static_cast<double>(out_w) / static_cast<double>(w);
  S.row(1) *= static_cast<double>(out_h) / static_cast<double>(h);
  return S;
}

/// G_t = T_0⁻¹ T_t of the camera-to-world poses T_t (G_0 written as the exact identity).
inline std::vector<Eigen::Matrix4d> relative_poses(const std::vector<CameraFrame>& frames) {
  std::vector<Eigen::Matrix4d> G(frames.size(), Eigen::Matrix4d::Identity());
  if (frames.empty()) return G;
  const Eigen::Matrix4d& T0 = frames[0].camera_to_world;
  Eigen::Matrix4d T0_inv = Eigen::Matrix4d::Identity();
  T0_inv.topLeftCorner<3, 3>() = T0.topLeftCorner<3, 3>().transpose();
  T0_inv.topRightCorner<3, 1>() = -T0.topLeftCorner<3, 3>().transpose() * T0.topRightCorner<3, 1>();
  for (size_t i = 1; i < frames.size(); ++i) G[i] = T0_inv * frames[i].camera_to_world;
  return G;
}

/// The scenes `o` selects, each with its video checked and its images present. Progress and
/// notes (night scenes left out, list names absent from this version) go to `note`.
inline std::vector<Selected> select_scenes(const Tables& t, const ImportOptions& o,
                                           const std::function<void(const std::string&)>& note) {
  using namespace import_detail;
  std::map<std::string, std::string> token_of_name;
  for (const std::string& tok : t.scene_order) {
    const SceneRecord& s = t.scenes.at(tok);
    if (!token_of_name.emplace(s.name, tok).second) fail(t.file("scene"), ": scene name '", s.name, "' appears twice");
  }
  std::vector<std::pair<std::string, std::string>> wanted;  // (scene name, split item)
  auto add_list = [&](const std::vector<std::string>& names, const std::string& item, bool official) {
    size_t absent = 0;
    for (const std::string& n : names) {
      if (!token_of_name.count(n)) {
        if (!official) fail(t.file("scene"), ": no scene named '", n, "' (from --split ", item, ")");
        ++absent;
        continue;
      }
      wanted.push_back({n, item});
    }
    if (absent)
      note("nuscenes-import: " + std::to_string(absent) + " of the " + std::to_string(names.size()) + " scenes of '" + item +
           "' are not in " + t.version + " and are skipped");
  };
  if (o.split.empty() && o.split_file.empty()) {
    for (const std::string& tok : t.scene_order) wanted.push_back({t.scenes.at(tok).name, "all"});
  }
  if (!o.split.empty())
    for (const std::string& item : split_items(o.split, '+', "nuscenes-import: --split")) {
      if (item == "train" || item == "val" || item == "test") {
        add_list(official_split(item), item, true);
      } else if (item == "paper-val" || item == "paper-test") {
        std::vector<std::string> day_val;
        size_t absent = 0;
        for (const std::string& n : official_split("val")) {
          auto it = token_of_name.find(n);
          if (it == token_of_name.end())
            ++absent;
          else if (!is_night(t.scenes.at(it->second)))
            day_val.push_back(n);
        }
        if (absent || day_val.size() != 135)
          note("nuscenes-import: " + item + ": " + std::to_string(day_val.size()) + " day-time validation scenes in " +
               t.version + " (" + std::to_string(absent) +
               " of the official 150 absent); the paper's split has 135, its first 70 for paper-val");
        add_list(paper_split(day_val, item == "paper-test"), item, true);
      } else {
        add_list(split_items(item, ',', "nuscenes-import: --split"), item, false);
      }
    }
  if (!o.split_file.empty()) add_list(read_name_file(o.split_file), o.split_file, false);

  std::set<std::string> seen;
  std::vector<Selected> out;
  std::vector<std::string> night;
  for (const auto& w : wanted) {
    if (!seen.insert(w.first).second) fail("nuscenes-import: scene '", w.first, "' is selected twice");
    const SceneRecord& s = t.scenes.at(token_of_name.at(w.first));
    if (is_night(s) && !o.keep_night) {
      night.push_back(s.name);
      continue;
    }
    Selected sel;
    sel.split = w.second;
    sel.video = scene_video(t, s.token, o.camera);
    for (const CameraFrame& f : sel.video.frames) {
      const std::string path = t.dataroot + "/" + f.data->filename;
      std::error_code ec;
      if (!std::filesystem::is_regular_file(path, ec))
        fail(t.file("sample_data"), ": token '", f.data->token, "': image ", path, " is missing");
    }
    out.push_back(std::move(sel));
  }
  if (!night.empty()) {
    std::string list;
    for (const auto& n : night) list += (list.empty() ? "" : ", ") + n;
    note("nuscenes-import: left out " + std::to_string(night.size()) + " night scene(s) (--keep-night keeps them): " + list);
  }
  if (out.empty()) fail("nuscenes-import: no scenes selected");
  for (size_t i = 0; i < out.size(); ++i) out[i].sequence = sequence_name(i, out.size());
  return out;
}

/// scenes.json: {"dataset", "version", "camera", "width", "height", "sequences": {NN: {...}}}.
inline nlohmann::ordered_json scenes_json(const std::vector<Selected>& sel, const ImportOptions& o) {
  nlohmann::ordered_json j;
  j["dataset"] = "nuScenes";
  j["version"] = o.version;
  j["camera"] = o.camera;
  j["width"] = o.width;
  j["height"] = o.height;
  j["night_scenes"] = o.keep_night ? "kept" : "left out";
  j["sequences"] = nlohmann::ordered_json::object();
  for (const Selected& s : sel) {
    const SceneVideo& v = s.video;
    j["sequences"][s.sequence] = {{"scene", v.scene->name},       {"token", v.scene->token},
                                  {"description", v.scene->description}, {"location", v.log->location},
                                  {"split", s.split},           {"frames", v.frames.size()},
                                  {"key_frames", v.key_frames}, {"first_timestamp_us", v.frames.front().data->timestamp}};
  }
  return j;
}

/// Writes the selected scenes under o.out (which must not exist yet); returns the scenes.json.
inline nlohmann::ordered_json write_kitti_layout(const Tables& t, const std::vector<Selected>& sel, const ImportOptions& o,
                                                 const std::function<void(const std::string&)>& note) {
  namespace fs = std::filesystem;
  using namespace import_detail;
  std::error_code ec;
  if (fs::exists(o.out, ec)) fail(o.out, ": already exists; nuscenes-import writes a new folder (remove it or choose another --out)");
  const std::string tmp = o.out + ".coprou-tmp." + std::to_string(static_cast<long>(::getpid()));
  fs::remove_all(tmp, ec);
  const nlohmann::ordered_json meta = scenes_json(sel, o);
  try {
    make_directories(tmp + "/poses");
    for (size_t k = 0; k < sel.size(); ++k) {
      const SceneVideo& v = sel[k].video;
      const std::string dir = tmp + "/sequences/" + sel[k].sequence;
      make_directories(dir + "/image_2");
      Eigen::Matrix<double, 3, 4> P = Eigen::Matrix<double, 3, 4>::Zero();
      P.leftCols<3>() = scaled_intrinsics(v.intrinsic, v.width, v.height, o.width, o.height);
      write_file_atomic(dir + "/calib.txt",
                        number_line("P0:", P) + number_line("P1:", P) + number_line("P2:", P) + number_line("P3:", P));
      std::string times, poses;
      const long long t0 = v.frames.front().data->timestamp;
      for (const CameraFrame& f : v.frames) times += seconds_line(f.data->timestamp - t0);
      for (const Eigen::Matrix4d& G : relative_poses(v.frames)) poses += number_line("", G.topRows<3>()).substr(1);
      write_file_atomic(dir + "/times.txt", times);
      write_file_atomic(tmp + "/poses/" + sel[k].sequence + ".txt", poses);
      parallel_for(static_cast<int64_t>(v.frames.size()), [&](int64_t i) {
        const SampleDataRecord& d = *v.frames[static_cast<size_t>(i)].data;
        const std::string src = t.dataroot + "/" + d.filename;
        Image8 img = read_image(src, 3);
        if (img.width != d.width || img.height != d.height)
          fail(t.file("sample_data"), ": token '", d.token, "': ", src, " is ", img.width, "x", img.height, ", the table says ",
               d.width, "x", d.height);
        if (img.width != o.width || img.height != o.height) img = resize_image_bilinear(img, o.width, o.height);
        char name[24];
        std::snprintf(name, sizeof name, "/image_2/%06lld.png", static_cast<long long>(i));
        write_png(dir + name, img);
      });
      note("nuscenes-import: sequence " + sel[k].sequence + " (" + std::to_string(k + 1) + "/" + std::to_string(sel.size()) +
           "): " + v.scene->name + ", " + std::to_string(v.frames.size()) + " frames");
    }
    write_file_atomic(tmp + "/scenes.json", meta.dump(2) + "\n");
    fs::rename(tmp, o.out, ec);
    if (ec) fail(o.out, ": cannot move the finished import into place (", ec.message(), ")");
  } catch (...) {
    fs::remove_all(tmp, ec);
    throw;
  }
  return meta;
}

}  // namespace nuscenes
}  // namespace coprou
