// `coprou synth`: renders the synthetic dynamic street benchmark in the KITTI odometry layout
// (include/coprou/synth/dataset.hpp; docs/synthetic-benchmark.md).
#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/synth/dataset.hpp"
#include "coprou/synth/diagnostic.hpp"
#include "coprou/synth/nuscenes_fixture.hpp"

namespace {

const char* kUsage =
    "usage: coprou synth --out DIR [options]\n"
    "\n"
    "Renders a procedurally textured street world with moving cars, exact z-depth and\n"
    "moving-object masks, in the KITTI odometry layout under DIR (see docs/synthetic-benchmark.md).\n"
    "\n"
    "options:\n"
    "  --out DIR              output root (sequences/NN/..., poses/NN.txt, synth.json)\n"
    "  --sequences N          number of sequences, 1..100 (default 2)\n"
    "  --frames F             frames per sequence, 2..100000 (default 300)\n"
    "  --width W --height H   image size, 16..4096 (default 416 x 128)\n"
    "  --seed S               run seed, a non-negative integer (default 0); sequence k uses a seed\n"
    "                         derived from S and k\n"
    "  --moving-objects M     moving cars in the route traffic around the camera, 0..40 (default 6,\n"
    "                         with --highway 15); junctions also get max(1, M/4) crossing cars\n"
    "  --highway              a straight highway: fast, sparse texture, more lanes of traffic\n"
    "  --speed MIN:MAX        camera speed range in metres per frame at 10 Hz\n"
    "                         (default 0.5:1.5, with --highway 1.8:2.8)\n"
    "  --texture-scale S      size of texture features relative to the default, 0.05..20 (default 1)\n"
    "  --lighting             a slow global exposure change (breaks brightness constancy)\n"
    "  --stereo               also render image_3, 0.54 m to the right\n"
    "  --layout L             kitti (default) or nuscenes: the scenes as a nuScenes dataset (tables\n"
    "                         under DIR/v1.0-trainval/, JPEGs, 12 Hz, key frames every 6th frame,\n"
    "                         the last scene at night) to test coprou nuscenes-import; defaults there:\n"
    "                         --sequences 4 --frames 20 --width 160 --height 90 --moving-objects 2\n"
    "\n"
    "learnability diagnostic (writes nothing; prints one JSON object):\n"
    "  --basin                with ground-truth depth fixed, optimise the pose of frame pairs\n"
    "                         alone from zero with the library's objective; report the fraction\n"
    "                         whose translation ends within 20 % (uses sequence 0 of the scene)\n"
    "  --pairs N              frame pairs, spread over --frames (default 16)\n"
    "  --iterations I         Adam iterations per pair and level (default 200)\n"
    "  --levels L             coarse to fine over L sizes, halving each time (default 1)\n"
    "  --preset NAME          loss preset (default coprou-paper; constant sigma 0.1)\n"
    "  --auto-mask            keep the preset's auto-mask (it zeroes the gradient at zero pose)\n";

int run_basin(const coprou::cli::Args& args, const coprou::synth::SynthOptions& o) {
  using namespace coprou;
  synth::BasinOptions b;
  const long long pairs = args.get_int("pairs", b.pairs), iterations = args.get_int("iterations", 200);
  check(pairs >= 1 && pairs <= 10000, "synth: --pairs must be between 1 and 10000 (got ", pairs, ")");
  check(iterations >= 1 && iterations <= 100000, "synth: --iterations must be between 1 and 100000 (got ", iterations, ")");
  b.pairs = static_cast<int>(pairs);
  b.iterations = static_cast<int>(iterations);
  b.preset = args.get("preset", b.preset);
  const long long levels = args.get_int("levels", 1);
  check(levels >= 1 && levels <= 6, "synth: --levels must be between 1 and 6 (got ", levels, ")");
  b.levels = static_cast<int>(levels);
  b.auto_mask = args.flag("auto-mask");
  const synth::World world = synth::generate_world(synth::scene_params(o, 0));
  const auto start = std::chrono::steady_clock::now();
  const synth::BasinResult r = synth::pose_basin(world, b);
  nlohmann::json j;
  j["width"] = o.width;
  j["height"] = o.height;
  j["speed_min"] = o.speed_min;
  j["speed_max"] = o.speed_max;
  j["texture_scale"] = o.texture_scale;
  j["highway"] = o.highway;
  j["preset"] = b.preset;
  j["auto_mask"] = b.auto_mask;
  j["iterations"] = b.iterations;
  j["levels"] = b.levels;
  j["pairs"] = r.pairs;
  j["converged"] = r.converged;
  j["fraction"] = r.pairs ? static_cast<double>(r.converged) / r.pairs : 0.0;
  j["median_translation_error"] = r.median_error();
  j["translation_errors"] = r.translation_errors;
  j["true_translation_m"] = r.true_translation;
  std::cout << j.dump() << "\n";
  std::fprintf(stderr, "synth: basin diagnostic took %.1f s\n",
               std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  return 0;
}

// range checks happen on the 64-bit values, so that huge numbers are reported, not wrapped
int bounded_int(const coprou::cli::Args& args, const char* key, long long fallback) {
  const long long v = args.get_int(key, fallback);
  if (v < -1000000000LL || v > 1000000000LL) coprou::fail("synth: --", key, " is out of range (got ", v, ")");
  return static_cast<int>(v);
}

uint64_t seed_of(const coprou::cli::Args& args) {
  const long long seed = args.get_int("seed", 0);
  if (seed < 0) coprou::fail("synth: --seed must be a non-negative integer (got ", seed, ")");
  return static_cast<uint64_t>(seed);
}

int run_nuscenes_layout(const coprou::cli::Args& args) {
  using namespace coprou;
  for (const char* key : {"highway", "lighting", "stereo", "basin", "auto-mask", "speed", "texture-scale", "pairs",
                          "iterations", "preset", "levels"})
    if (args.has(key)) fail("synth: --", key, " does not apply to --layout nuscenes");
  synth::NuscenesFixtureOptions o;
  o.out = args.require("out");
  auto bounded = [&](const char* key, int fallback) { return bounded_int(args, key, fallback); };
  o.scenes = bounded("sequences", o.scenes);
  o.frames = bounded("frames", o.frames);
  o.width = bounded("width", o.width);
  o.height = bounded("height", o.height);
  o.moving_objects = bounded("moving-objects", o.moving_objects);
  o.seed = seed_of(args);
  const auto scenes = synth::write_nuscenes_fixture(o);
  for (const auto& s : scenes)
    std::fprintf(stderr, "synth: nuScenes scene %s%s: %d frames (%d up to the last key frame)\n", s.name.c_str(),
                 s.night ? " (night)" : "", o.frames, s.imported_frames);
  return 0;
}

int run_synth(const std::vector<std::string>& argv) {
  using namespace coprou;
  cli::Args args("synth", argv,
                 {"out", "sequences", "frames", "width", "height", "seed", "moving-objects", "speed", "texture-scale", "pairs",
                  "iterations", "preset", "levels", "layout"},
                 {"highway", "lighting", "stereo", "basin", "auto-mask"});
  const std::string layout = args.get("layout", "kitti");
  if (layout == "nuscenes") return run_nuscenes_layout(args);
  if (layout != "kitti") fail("synth: --layout must be kitti or nuscenes, got '", layout, "'");
  synth::SynthOptions o;
  const bool basin = args.flag("basin");
  o.out = basin ? args.get("out", "-") : args.require("out");
  auto bounded = [&](const char* key, long long fallback) { return bounded_int(args, key, fallback); };
  o.sequences = bounded("sequences", o.sequences);
  o.frames = bounded("frames", o.frames);
  o.width = bounded("width", o.width);
  o.height = bounded("height", o.height);
  o.highway = args.flag("highway");
  o.moving_objects = bounded("moving-objects", o.highway ? 15 : o.moving_objects);
  o.seed = seed_of(args);
  o.lighting_change = args.flag("lighting");
  o.stereo = args.flag("stereo");
  if (o.highway) {
    o.speed_min = 1.8;
    o.speed_max = 2.8;
  }
  if (args.has("speed")) {
    const std::string s = args.get("speed", "");
    const size_t colon = s.find(':');
    if (colon == std::string::npos) fail("synth: --speed expects MIN:MAX in metres per frame, got '", s, "'");
    o.speed_min = args.parse_double("speed", s.substr(0, colon));
    o.speed_max = args.parse_double("speed", s.substr(colon + 1));
  }
  o.texture_scale = args.get_double("texture-scale", 1.0);
  synth::validate(o);
  if (basin) return run_basin(args, o);

  const auto start = std::chrono::steady_clock::now();
  int last_percent = -1;
  synth::write_dataset(o, [&](int seq, int done, int total) {
    const int percent = static_cast<int>(100LL * done / total);
    if (percent / 10 != last_percent / 10 || done == total) {
      std::fprintf(stderr, "synth: sequence %02d: %d/%d frames\n", seq, done, total);
      last_percent = percent;
    }
    if (done == total) last_percent = -1;
  });
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::fprintf(stderr, "synth: wrote %d sequence(s) of %d frames at %dx%d to %s in %.1f s\n", o.sequences, o.frames,
               o.width, o.height, o.out.c_str(), seconds);
  return 0;
}

static coprou::cli::Command reg("synth", "render the synthetic dynamic street benchmark (KITTI layout)", kUsage, run_synth);

}  // namespace
