// `coprou nuscenes-import`: nuScenes tables and camera images → the KITTI layout
// (include/coprou/io/nuscenes_import.hpp, docs/datasets.md).
#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/io/nuscenes_import.hpp"

namespace {

const char* kUsage =
    "usage: coprou nuscenes-import --dataroot DIR --out ROOT [options]\n"
    "\n"
    "Reads the official nuScenes tables (DIR/VERSION/scene.json, sample, sample_data, ego_pose,\n"
    "calibrated_sensor, sensor, log) and writes each selected scene's camera video (key frames and\n"
    "sweeps, in timestamp order) as one KITTI-layout sequence under ROOT (see docs/datasets.md):\n"
    "sequences/NN/image_2/*.png, calib.txt, times.txt, poses/NN.txt (camera-to-world, G_0 = I) and\n"
    "scenes.json. Night scenes are left out unless --keep-night. ROOT must not exist yet.\n"
    "\n"
    "options:\n"
    "  --dataroot DIR         the nuScenes folder (holds VERSION/, samples/, sweeps/)\n"
    "  --version V            table folder (default v1.0-trainval)\n"
    "  --split S              '+'-joined items, each train, val, test (the official lists),\n"
    "                         paper-val, paper-test (the paper's: the day-time val scenes in official\n"
    "                         order, the first 70 and the remaining 65) or a comma list of scene\n"
    "                         names; e.g. train+paper-val (default: every scene of scene.json)\n"
    "  --split-file FILE      scene names, one a line ('#' comments), after those of --split\n"
    "  --camera CHANNEL       sensor channel (default CAM_FRONT)\n"
    "  --width W --height H   output image size (default 416 x 256, the paper's)\n"
    "  --keep-night           keep night scenes (their description mentions night)\n"
    "  --list                 check the selected scenes and print them; write nothing\n";

int run_nuscenes_import(const std::vector<std::string>& argv) {
  using namespace coprou;
  const cli::Args args("nuscenes-import", argv,
                       {"dataroot", "version", "split", "split-file", "camera", "width", "height", "out"},
                       {"keep-night", "list"});
  nuscenes::ImportOptions o;
  o.dataroot = args.require("dataroot");
  o.version = args.get("version", o.version);
  o.split = args.get("split", "");
  o.split_file = args.get("split-file", "");
  o.camera = args.get("camera", o.camera);
  o.keep_night = args.flag("keep-night");
  const bool list = args.flag("list");
  if (!list) o.out = args.require("out");
  const long long w = args.get_int("width", o.width), h = args.get_int("height", o.height);
  if (w < 16 || h < 16 || w > 4096 || h > 4096)
    fail("nuscenes-import: --width and --height must be between 16 and 4096 (got ", w, "x", h, ")");
  o.width = static_cast<int>(w);
  o.height = static_cast<int>(h);

  const auto start = std::chrono::steady_clock::now();
  auto note = [](const std::string& s) { std::cerr << s << "\n"; };
  std::cerr << "nuscenes-import: reading the tables of " << o.dataroot << "/" << o.version << "\n";
  const nuscenes::Tables tables = nuscenes::read_tables(o.dataroot, o.version, o.camera);
  const std::vector<nuscenes::Selected> selected = nuscenes::select_scenes(tables, o, note);
  if (list) {
    for (const auto& s : selected)
      std::printf("%s %s %zu %s\n", s.sequence.c_str(), s.video.scene->name.c_str(), s.video.frames.size(),
                  s.video.scene->description.c_str());
    return 0;
  }
  size_t frames = 0;
  for (const auto& s : selected) frames += s.video.frames.size();
  std::cerr << "nuscenes-import: " << selected.size() << " scene(s), " << frames << " frames\n";
  nuscenes::write_kitti_layout(tables, selected, o, note);
  std::fprintf(stderr, "nuscenes-import: wrote %zu sequence(s) to %s in %.1f s\n", selected.size(), o.out.c_str(),
               std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  return 0;
}

const coprou::cli::Command reg("nuscenes-import", "nuScenes tables and images -> KITTI-layout sequences", kUsage,
                               run_nuscenes_import);

}  // namespace
