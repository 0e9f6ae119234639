// `coprou synth`: renders the synthetic dynamic street benchmark in the KITTI odometry layout
// (include/coprou/synth/dataset.hpp; docs/synthetic-benchmark.md).
#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/synth/dataset.hpp"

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
    "  --moving-objects M     moving cars in the route traffic around the camera, 0..40 (default 6);\n"
    "                         junctions also get max(1, M/4) crossing cars when M > 0\n"
    "  --highway              a straight highway: fast, sparse texture, more lanes of traffic\n"
    "  --speed MIN:MAX        camera speed range in metres per frame at 10 Hz\n"
    "                         (default 0.5:1.5, with --highway 1.8:2.8)\n"
    "  --texture-scale S      size of texture features relative to the default, 0.05..20 (default 1)\n"
    "  --lighting             a slow global exposure change (breaks brightness constancy)\n"
    "  --stereo               also render image_3, 0.54 m to the right\n";

int run_synth(const std::vector<std::string>& argv) {
  using namespace coprou;
  cli::Args args("synth", argv,
                 {"out", "sequences", "frames", "width", "height", "seed", "moving-objects", "speed", "texture-scale"},
                 {"highway", "lighting", "stereo"});
  synth::SynthOptions o;
  o.out = args.require("out");
  // range checks happen on the 64-bit values, so that huge numbers are reported, not wrapped
  auto bounded = [&](const char* key, long long fallback) {
    const long long v = args.get_int(key, fallback);
    if (v < -1000000000LL || v > 1000000000LL) fail("synth: --", key, " is out of range (got ", v, ")");
    return static_cast<int>(v);
  };
  o.sequences = bounded("sequences", o.sequences);
  o.frames = bounded("frames", o.frames);
  o.width = bounded("width", o.width);
  o.height = bounded("height", o.height);
  o.moving_objects = bounded("moving-objects", o.moving_objects);
  const long long seed = args.get_int("seed", 0);
  if (seed < 0) fail("synth: --seed must be a non-negative integer (got ", seed, ")");
  o.seed = static_cast<uint64_t>(seed);
  o.highway = args.flag("highway");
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
