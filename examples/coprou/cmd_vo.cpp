// coprou vo — PoseNet visual odometry on a KITTI-layout sequence (SPEC §6, §9).
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <set>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/nn/vo.hpp"
#include "coprou/nn/weights.hpp"

namespace {

const char* kHelp =
    "usage: coprou vo --weights FILE.safetensors --sequence SEQ_DIR --out POSES.txt\n"
    "                 [--width W --height H] [--format kitti|tum] [--interval S]\n\n"
    "Runs the PoseNet (evaluation mode) on each consecutive pair of SEQ_DIR/image_2/*.png (name\n"
    "order), chains G_t+1 = G_t * inverse(T_t) from G_0 = I and writes the camera-to-world\n"
    "trajectory.\n"
    "  --weights   PoseNet weights with PyTorch names (encoder.encoder.*, decoder.net.*)\n"
    "  --width/--height  network input size (both or neither; default: the first image's size);\n"
    "              images of another size are resized (bilinear)\n"
    "  --format    kitti (12 numbers a line, %.8e; default) or tum (timestamps from\n"
    "              SEQ_DIR/times.txt, else 0.1 s per frame)\n"
    "  --interval  S: use every S-th frame (0, S, 2S, ...; default 1), the paper's inference\n"
    "              interval; score it with coprou eval --interval S\n";

namespace fs = std::filesystem;

std::vector<std::string> list_pngs(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) coprou::fail(dir, ": no such directory");
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
    if (e.is_regular_file() && ext == ".png") files.push_back(e.path().string());
  }
  if (ec) coprou::fail(dir, ": cannot list the directory (", ec.message(), ")");
  std::sort(files.begin(), files.end());
  return files;
}

int run_vo(const std::vector<std::string>& argv) {
  using namespace coprou;
  cli::Args args("vo", argv, {"weights", "sequence", "out", "width", "height", "format", "interval"}, {});
  const std::string weights = args.require("weights"), seq = args.require("sequence"),
                    out = args.require("out"), format = args.get("format", "kitti");
  if (format != "kitti" && format != "tum") fail("vo: --format must be kitti or tum, got '", format, "'");
  if (args.has("width") != args.has("height")) fail("vo: give both --width and --height, or neither");
  const long long interval = args.get_int("interval", 1);
  if (interval < 1 || interval > 1000) fail("vo: --interval must be between 1 and 1000 (got ", interval, ")");
  const std::vector<std::string> all_frames = list_pngs(seq + "/image_2");
  std::vector<std::string> frames;  // every interval-th frame
  for (size_t i = 0; i < all_frames.size(); i += static_cast<size_t>(interval)) frames.push_back(all_frames[i]);
  if (frames.size() < 2)
    fail(seq, "/image_2: needs at least two PNG frames",
         interval > 1 ? " at --interval " + std::to_string(interval) + " (every " + std::to_string(interval) + "-th)" : "",
         ", found ", frames.size(), interval > 1 ? " of " + std::to_string(all_frames.size()) : "");

  const SafeTensorsFile file = read_safetensors(weights);
  nn::PoseNet<float> net(nn::infer_resnet_width(file));  // any width multiplier (coprou train's)
  nn::load_weights<float>(net, file);
  net.set_training(false);

  const long long w_opt = args.get_int("width", 0), h_opt = args.get_int("height", 0);
  if (args.has("width") && (w_opt < 32 || h_opt < 32 || w_opt > 16384 || h_opt > 16384))
    fail("vo: --width and --height must be between 32 and 16384, got ", w_opt, "x", h_opt);
  int W = static_cast<int>(w_opt), H = static_cast<int>(h_opt);
  auto load = [&](const std::string& path) {
    Image8 img = read_image(path, 3);
    if (W == 0) {
      W = img.width;
      H = img.height;
    }
    if (img.width != W || img.height != H) img = nn::resize_image_bilinear(img, W, H);
    return img;
  };
  Image8 first = load(frames[0]);
  check(W >= 32 && H >= 32, "vo: input size ", W, "x", H, " is too small (needs at least 32x32)");
  const Index plane = static_cast<Index>(W) * H;
  Tensor4<float> input(1, 6, H, W);
  nn::normalize_image(first, input.data());
  nn::PoseNetCache<float> cache;
  nn::TrajectoryChain chain;
  for (size_t t = 0; t + 1 < frames.size(); ++t) {
    if (t > 0)  // frame t moves to channels 0-2 (its normalised planes were channels 3-5)
      std::copy(input.data() + 3 * plane, input.data() + 6 * plane, input.data());
    nn::normalize_image(load(frames[t + 1]), input.data() + 3 * plane);
    const Tensor2<float>& p = net.forward(input, cache);
    chain.push(nn::pose_vector_to_matrix<float>(p.data()));
    if ((t + 1) % 100 == 0 || t + 2 == frames.size())
      std::fprintf(stderr, "vo: %zu/%zu pairs\n", t + 1, frames.size() - 1);
  }
  if (format == "kitti") {
    write_kitti_poses(out, chain.top_rows());
  } else {
    std::vector<double> times;
    std::error_code ec;
    if (fs::is_regular_file(seq + "/times.txt", ec)) {
      const std::vector<double> all_times = read_timestamps(seq + "/times.txt");
      if (all_times.size() < all_frames.size())
        fail(seq, "/times.txt: ", all_times.size(), " timestamps for ", all_frames.size(), " frames");
      for (size_t i = 0; i < frames.size(); ++i) times.push_back(all_times[i * static_cast<size_t>(interval)]);
    } else {
      for (size_t i = 0; i < frames.size(); ++i) times.push_back(0.1 * static_cast<double>(i * static_cast<size_t>(interval)));
    }
    write_tum_poses(out, chain.top_rows(), times);
  }
  return 0;
}

static coprou::cli::Command reg("vo", "PoseNet visual odometry on an image sequence", kHelp, run_vo);

}  // namespace
