// Writes the synthetic benchmark in the KITTI odometry layout (SPEC §5, §8):
//   OUT/sequences/NN/image_2/%06d.png   RGB            (image_3/ too with stereo)
//   OUT/sequences/NN/depth_2/%06d.png   uint16 z-depth in metres × 256, 0 = none (sky, > 255.99 m)
//   OUT/sequences/NN/dynamic_2/%06d.png uint8, 255 where a moving car is visible
//   OUT/sequences/NN/calib.txt          P0..P3 (P0 = P2 = K[I|0], P1 = P3 = K[I|(−fx·b, 0, 0)])
//   OUT/sequences/NN/times.txt          10 Hz
//   OUT/poses/NN.txt                    camera-to-world of image_2 relative to frame 0, 3×4 a line
//   OUT/synth.json                      the arguments, the seeds and per-sequence scene statistics
// Same options → the same bytes: every value comes from seeded generators, frames are rendered
// independently (parallel over frames with a static partition) and written atomically.
#pragma once

#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/geometry/pose.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/png16.hpp"
#include "coprou/synth/generate.hpp"
#include "coprou/synth/render.hpp"

namespace coprou {
namespace synth {

struct SynthOptions {
  std::string out;
  int sequences = 2, frames = 300, width = 416, height = 128;
  uint64_t seed = 0;
  int moving_objects = 6;
  bool highway = false;
  double speed_min = 0.5, speed_max = 1.5;
  double texture_scale = 1.0;
  bool lighting_change = false, stereo = false;
};

/// Throws a one-line coprou::Error for anything out of range.
inline void validate(const SynthOptions& o) {
  check(!o.out.empty(), "synth: --out must name a directory");
  check(o.sequences >= 1 && o.sequences <= 100, "synth: --sequences must be between 1 and 100 (got ", o.sequences, ")");
  check(o.frames >= 2 && o.frames <= 100000, "synth: --frames must be between 2 and 100000 (got ", o.frames, ")");
  check(o.width >= 16 && o.width <= 4096, "synth: --width must be between 16 and 4096 (got ", o.width, ")");
  check(o.height >= 16 && o.height <= 4096, "synth: --height must be between 16 and 4096 (got ", o.height, ")");
  check(o.moving_objects >= 0 && o.moving_objects <= 40, "synth: --moving-objects must be between 0 and 40 (got ",
        o.moving_objects, ")");
  check(o.speed_min > 0 && o.speed_min <= o.speed_max && o.speed_max <= 10,
        "synth: --speed MIN:MAX needs 0 < MIN <= MAX <= 10 metres per frame (got ", o.speed_min, ":", o.speed_max, ")");
  check(o.texture_scale >= 0.05 && o.texture_scale <= 20, "synth: --texture-scale must be between 0.05 and 20 (got ",
        o.texture_scale, ")");
}

/// The seed of sequence `index`: distinct per index, a pure function of the run seed.
inline uint64_t sequence_seed(uint64_t run_seed, int index) { return hash64(run_seed, 0x5E0000ull + static_cast<uint64_t>(index)); }

inline SceneParams scene_params(const SynthOptions& o, int index) {
  SceneParams p;
  p.width = o.width;
  p.height = o.height;
  p.frames = o.frames;
  p.seed = sequence_seed(o.seed, index);
  p.moving_objects = o.moving_objects;
  p.highway = o.highway;
  p.speed_min = o.speed_min;
  p.speed_max = o.speed_max;
  p.texture_scale = o.texture_scale;
  p.lighting_change = o.lighting_change;
  p.stereo = o.stereo;
  return p;
}

namespace dataset_detail {

inline void make_dir(const std::string& path) { make_directories(path); }

inline std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

inline std::string matrix_line(const Eigen::Matrix<double, 3, 4>& M) {
  std::string s;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) s += (s.empty() ? "" : " ") + fmt("%.12e", M(r, c));
  return s + "\n";
}

inline std::string frame_name(int t) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%06d.png", t);
  return buf;
}

inline void write_frame_files(const std::string& dir, int t, const Frame& f, bool with_maps, const std::string& image_dir) {
  Image8 rgb;
  rgb.width = f.width;
  rgb.height = f.height;
  rgb.channels = 3;
  rgb.pixels = f.rgb;
  write_png(dir + "/" + image_dir + "/" + frame_name(t), rgb);
  if (!with_maps) return;
  Image16 depth;
  depth.width = f.width;
  depth.height = f.height;
  depth.pixels.resize(f.depth.size());
  for (size_t i = 0; i < f.depth.size(); ++i) {
    const double q = std::round(static_cast<double>(f.depth[i]) * 256.0);
    depth.pixels[i] = q >= 1 && q <= 65535 ? static_cast<uint16_t>(q) : 0;  // beyond 255.99 m: no depth
  }
  write_png16(dir + "/depth_2/" + frame_name(t), depth);
  Image8 mask;
  mask.width = f.width;
  mask.height = f.height;
  mask.channels = 1;
  mask.pixels.resize(f.dynamic.size());
  for (size_t i = 0; i < f.dynamic.size(); ++i) mask.pixels[i] = f.dynamic[i] ? 255 : 0;
  write_png(dir + "/dynamic_2/" + frame_name(t), mask);
}

}  // namespace dataset_detail

/// Progress: (sequence index, frames done, frames in the sequence).
using SynthProgress = std::function<void(int, int, int)>;

/// Renders and writes every sequence; returns the JSON written to OUT/synth.json.
inline nlohmann::json write_dataset(const SynthOptions& o, const SynthProgress& progress = {}) {
  using namespace dataset_detail;
  validate(o);
  make_dir(o.out);
  make_dir(o.out + "/poses");
  nlohmann::json meta;
  meta["generator"] = "coprou synth";
  meta["seed"] = o.seed;
  meta["sequences"] = o.sequences;
  meta["frames"] = o.frames;
  meta["width"] = o.width;
  meta["height"] = o.height;
  meta["moving_objects"] = o.moving_objects;
  meta["highway"] = o.highway;
  meta["speed_min"] = o.speed_min;
  meta["speed_max"] = o.speed_max;
  meta["texture_scale"] = o.texture_scale;
  meta["lighting_change"] = o.lighting_change;
  meta["stereo"] = o.stereo;
  meta["frame_rate_hz"] = 10;
  meta["camera_height_m"] = kCameraHeight;
  meta["stereo_baseline_m"] = kStereoBaseline;
  meta["depth_png"] = "uint16, z-depth in metres x 256, 0 = none";
  meta["dynamic_png"] = "uint8, 255 = moving object";
  const Mat3<double> K = kitti_intrinsics(o.width, o.height);
  for (int seq = 0; seq < o.sequences; ++seq) {
    char nn[8];
    std::snprintf(nn, sizeof nn, "%02d", seq);
    const std::string dir = o.out + "/sequences/" + nn;
    make_dir(dir + "/image_2");
    make_dir(dir + "/depth_2");
    make_dir(dir + "/dynamic_2");
    if (o.stereo) make_dir(dir + "/image_3");
    const World world = generate_world(scene_params(o, seq));

    Eigen::Matrix<double, 3, 4> P2 = Eigen::Matrix<double, 3, 4>::Zero(), P3;
    P2.leftCols<3>() = K;
    P3 = P2;
    P3(0, 3) = -K(0, 0) * kStereoBaseline;
    write_file_atomic(dir + "/calib.txt", "P0: " + matrix_line(P2) + "P1: " + matrix_line(P3) + "P2: " + matrix_line(P2) +
                                              "P3: " + matrix_line(P3));
    std::string times, poses;
    const Eigen::Matrix4d C0_inv = invert_rigid(to_homogeneous(world.cameras[0].R, world.cameras[0].p));
    for (int t = 0; t < o.frames; ++t) {
      times += fmt("%.6e", 0.1 * t) + "\n";
      const CameraPose& c = world.cameras[static_cast<size_t>(t)];
      // G_t = C_0⁻¹ C_t (frame 0 written as the exact identity rather than C_0⁻¹C_0 in floating point)
      const Eigen::Matrix4d G = t == 0 ? Eigen::Matrix4d::Identity() : Eigen::Matrix4d(C0_inv * to_homogeneous(c.R, c.p));
      poses += matrix_line(G.topRows<3>());
    }
    write_file_atomic(dir + "/times.txt", times);
    write_file_atomic(o.out + "/poses/" + nn + ".txt", poses);

    // frames in chunks, each chunk parallel over frames; errors are kept per frame and the first
    // one (lowest frame index) rethrown, since exceptions must not leave an OpenMP region
    const int chunk = std::max(16, 4 * max_threads());
    for (int start = 0; start < o.frames; start += chunk) {
      const int n = std::min(chunk, o.frames - start);
      std::vector<std::string> errors(static_cast<size_t>(n));
      parallel_for(n, [&](int64_t i) {
        const int t = start + static_cast<int>(i);
        try {
          Frame f;
          const CameraPose& cam = world.cameras[static_cast<size_t>(t)];
          const double gain = world.exposure[static_cast<size_t>(t)];
          render_frame(world, t, cam, K, gain, f);
          write_frame_files(dir, t, f, true, "image_2");
          if (o.stereo) {
            CameraPose right = cam;
            right.p = cam.p + cam.R * Vec3d(kStereoBaseline, 0, 0);
            render_frame(world, t, right, K, gain, f);
            write_frame_files(dir, t, f, false, "image_3");
          }
        } catch (const std::exception& e) {
          errors[static_cast<size_t>(i)] = e.what();
        }
      });
      for (const std::string& e : errors)
        if (!e.empty()) throw Error(e);
      if (progress) progress(seq, start + n, o.frames);
    }
    nlohmann::json s;
    s["index"] = seq;
    s["seed"] = world.params.seed;
    s["mode"] = world.urban ? "urban" : "highway";
    s["block_pitch_m"] = world.urban ? world.block_pitch : 0.0;
    s["path_length_m"] = world.cameras.back().s - world.cameras.front().s;
    s["buildings"] = world.buildings;
    s["parked_cars"] = world.parked_cars;
    s["trees"] = world.trees;
    s["poles"] = world.poles;
    int route = 0, crossing = 0;
    for (const MovingCar& m : world.movers) (m.crossing ? crossing : route) += 1;
    s["moving_cars_route"] = route;
    s["moving_cars_crossing"] = crossing;
    meta["sequence_info"].push_back(s);
  }
  write_file_atomic(o.out + "/synth.json", meta.dump(2) + "\n");
  return meta;
}

}  // namespace synth
}  // namespace coprou
