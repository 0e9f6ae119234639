// coprou depth — one image through a DepthNet: the paper's ViT-S/14 + DPT (`--arch vits-dpt`,
// released state_dict names, released input preparation) or the CNN DepthNet (`--arch resnet`).
// Writes depth.npy and sigma.npy ([1,1,H,W] float32) and colour-mapped pictures with a scale bar.
#include <algorithm>
#include <cctype>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include <unistd.h>

#include "cli.hpp"
#include "coprou/io/npy.hpp"
#include "coprou/eval/colormap.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/image_prep_vit.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/depthnet_vit.hpp"
#include "coprou/nn/weights.hpp"

namespace {

const char* kHelp =
    "usage: coprou depth --weights FILE.safetensors --arch vits-dpt|resnet --image IMG.png|FOLDER\n"
    "                    [--net-size WxH] [--out-size WxH] --out DIR\n\n"
    "Runs one image through a DepthNet and writes DIR/depth.npy and DIR/sigma.npy ([1,1,H,W]\n"
    "float32, H x W = --out-size) and DIR/depth.png (inverse depth, bright = near) and\n"
    "DIR/sigma.png (bright = uncertain), each with a scale bar (2nd to 98th percentile).\n"
    "  --image FOLDER    every .png/.jpg in it (sorted), one output set each in DIR/<name>/,\n"
    "                    a progress line on stderr; all are decoded before anything is written\n"
    "  --arch vits-dpt   DINOv2 ViT-S/14 + DPT head, the released names pretrained.* and\n"
    "                    depth_head.*; the input prepared as released (RGB/255, ImageNet mean/std,\n"
    "                    INTER_AREA resize); --net-size defaults to the released size for S = 256\n"
    "                    (each side a multiple of 14, e.g. 416x128 -> 826x266)\n"
    "  --arch resnet     the CNN DepthNet (ResNet-18 encoder; width and scales from the file);\n"
    "                    input (x/255 - 0.45)/0.225, bilinear resize; --net-size defaults to the\n"
    "                    image size\n"
    "  --out-size WxH    output size (default: the image size); the sigmoid maps are resized\n"
    "                    (bilinear, align_corners) and depth = 1/(10 s + 0.01) computed after\n";

std::pair<int, int> parse_size(const coprou::cli::Args& args, const std::string& key) {
  const std::string s = args.get(key, "");
  const size_t x = s.find('x');
  if (x == std::string::npos) coprou::fail("depth: --", key, " must be WxH, got '", s, "'");
  const long long w = args.parse_int(key, s.substr(0, x)), h = args.parse_int(key, s.substr(x + 1));
  if (w <= 0 || h <= 0 || w > 100000 || h > 100000) coprou::fail("depth: --", key, " must be positive, got '", s, "'");
  return {int(w), int(h)};
}

void write_outputs(const std::string& dir, const coprou::Tensor4<float>& depth, const coprou::Tensor4<float>& sigma) {
  using namespace coprou;
  std::filesystem::create_directories(dir);
  write_npy(dir + "/depth.npy", depth);
  write_npy(dir + "/sigma.npy", sigma);
  const int H = int(depth.dimension(2)), W = int(depth.dimension(3));
  std::vector<float> disp(depth.data(), depth.data() + depth.size()), sig(sigma.data(), sigma.data() + sigma.size());
  for (float& v : disp) v = 1.0f / v;
  write_png(dir + "/depth.png", eval::colorize(disp, W, H, eval::percentile(disp, 2), eval::percentile(disp, 98)));
  write_png(dir + "/sigma.png", eval::colorize(sig, W, H, eval::percentile(sig, 2), eval::percentile(sig, 98)));
}

/// The network, loaded once; `predict` runs one image.
struct Predictor {
  using T = float;
  std::string arch;
  bool have_net_size = false, have_out_size = false;
  std::pair<int, int> net_size, out_size;
  coprou::nn::VitDepthNet<T> vit;
  std::unique_ptr<coprou::nn::DepthNet<T>> cnn;
  coprou::Tensor4<T> x, sig_out, depth, sigma;
  coprou::nn::VitDepthNetCache<T> vit_cache;
  coprou::nn::DepthNetCache<T> cnn_cache;

  Predictor(const coprou::cli::Args& args, const std::string& weights) : arch(args.require("arch")) {
    using namespace coprou;
    have_net_size = args.has("net-size"), have_out_size = args.has("out-size");
    if (have_net_size) net_size = parse_size(args, "net-size");
    if (have_out_size) out_size = parse_size(args, "out-size");
    if (arch == "vits-dpt") {
      if (have_net_size && (net_size.first % 14 || net_size.second % 14))
        fail("depth: --net-size ", net_size.first, "x", net_size.second, " must be multiples of 14 for vits-dpt");
      nn::load_weights<T>(vit, weights);
    } else if (arch == "resnet") {
      const SafeTensorsFile file = read_safetensors(weights);
      cnn.reset(new nn::DepthNet<T>(nn::infer_resnet_width(file), nn::infer_depthnet_scales(file)));
      nn::load_weights<T>(*cnn, file);
      cnn->set_training(false);
    } else {
      fail("depth: --arch must be vits-dpt or resnet, got '", arch, "'");
    }
  }

  /// D and Σ of one image at --out-size (default: the image's size).
  void predict(const coprou::Image8& img) {
    using namespace coprou;
    const auto os = have_out_size ? out_size : std::make_pair(img.width, img.height);
    if (cnn) {
      const auto ns = have_net_size ? net_size : std::make_pair(img.width, img.height);
      const Image8 resized = resize_image_bilinear(img, ns.first, ns.second);
      ensure_shape(x, {1, 3, ns.second, ns.first});
      normalize_image(resized, x.data());
      cnn->forward(x, cnn_cache);
      nn::upsample_bilinear_forward(cnn_cache.output(0), sig_out, os.second, os.first, true);
      nn::split_depth_sigma_forward(sig_out, depth, sigma);
    } else {
      const auto ns = have_net_size ? net_size : vit_net_size(img.width, img.height, 256);
      ensure_shape(x, {1, 3, ns.second, ns.first});
      prepare_vit_input<T>(img, ns.first, ns.second, x.data());
      vit.forward(x, os.second, os.first, vit_cache);
      nn::split_depth_sigma_forward(vit_cache.output(), depth, sigma);
    }
  }
};

/// The images of a folder (.png, .jpg, .jpeg), sorted by name.
std::vector<std::string> folder_images(const std::string& dir) {
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    std::string ext = e.path().extension().string();
    for (char& c : ext) c = char(std::tolower(static_cast<unsigned char>(c)));
    if (e.is_regular_file() && (ext == ".png" || ext == ".jpg" || ext == ".jpeg")) files.push_back(e.path().string());
  }
  std::sort(files.begin(), files.end());
  if (files.empty()) coprou::fail(dir, ": no .png or .jpg images in the folder");
  return files;
}

int run_depth(const std::vector<std::string>& argv) {
  using namespace coprou;
  cli::Args args("depth", argv, {"weights", "arch", "image", "net-size", "out-size", "out"}, {});
  const std::string weights = args.require("weights"), out = args.require("out"), image = args.require("image");
  args.require("arch");
  if (!std::filesystem::is_directory(image)) {
    const Image8 img = read_image(image, 3);
    Predictor p(args, weights);
    p.predict(img);
    write_outputs(out, p.depth, p.sigma);
    std::cout << "depth: wrote " << out << "/depth.npy, sigma.npy, depth.png, sigma.png (" << p.depth.dimension(3)
              << "x" << p.depth.dimension(2) << ")\n";
    return 0;
  }
  // A folder: every image is decoded once before anything is written (a bad one is reported and
  // nothing is written), then each goes to OUT/<name without extension>/.
  const std::vector<std::string> files = folder_images(image);
  for (const auto& f : files) read_image(f, 3);
  Predictor p(args, weights);
  const bool tty = isatty(2);
  for (size_t i = 0; i < files.size(); ++i) {
    const std::filesystem::path f(files[i]);
    const std::string dir = out + "/" + f.stem().string();
    p.predict(read_image(files[i], 3));
    write_outputs(dir, p.depth, p.sigma);
    std::cerr << (tty ? "\r" : "") << "depth: " << i + 1 << "/" << files.size() << " " << f.filename().string()
              << (tty && i + 1 < files.size() ? "" : "\n") << std::flush;
  }
  std::cout << "depth: wrote " << files.size() << " output sets under " << out << "/\n";
  return 0;
}

coprou::cli::Command reg("depth", "depth and uncertainty of one image (ViT-S/14 + DPT or the CNN DepthNet)", kHelp,
                         run_depth);

}  // namespace
