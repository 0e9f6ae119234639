// coprou depth — one image through a DepthNet: the paper's ViT-S/14 + DPT (`--arch vits-dpt`,
// released state_dict names, released input preparation) or the CNN DepthNet (`--arch resnet`).
// Writes depth.npy and sigma.npy ([1,1,H,W] float32) and colour-mapped pictures with a scale bar.
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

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
    "usage: coprou depth --weights FILE.safetensors --arch vits-dpt|resnet --image IMG.png\n"
    "                    [--net-size WxH] [--out-size WxH] --out DIR\n\n"
    "Runs one image through a DepthNet and writes DIR/depth.npy and DIR/sigma.npy ([1,1,H,W]\n"
    "float32, H x W = --out-size) and DIR/depth.png (inverse depth, bright = near) and\n"
    "DIR/sigma.png (bright = uncertain), each with a scale bar (2nd to 98th percentile).\n"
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

int run_depth(const std::vector<std::string>& argv) {
  using namespace coprou;
  using T = float;
  cli::Args args("depth", argv, {"weights", "arch", "image", "net-size", "out-size", "out"}, {});
  const std::string weights = args.require("weights"), arch = args.require("arch"), out = args.require("out");
  const Image8 img = read_image(args.require("image"), 3);
  const auto out_size = args.has("out-size") ? parse_size(args, "out-size") : std::make_pair(img.width, img.height);
  Tensor4<T> sig_out, depth, sigma;
  if (arch == "vits-dpt") {
    const auto net_size = args.has("net-size") ? parse_size(args, "net-size") : vit_net_size(img.width, img.height, 256);
    if (net_size.first % 14 || net_size.second % 14)
      fail("depth: --net-size ", net_size.first, "x", net_size.second, " must be multiples of 14 for vits-dpt");
    nn::VitDepthNet<T> net;
    nn::load_weights<T>(net, weights);
    Tensor4<T> x(1, 3, net_size.second, net_size.first);
    prepare_vit_input<T>(img, net_size.first, net_size.second, x.data());
    nn::VitDepthNetCache<T> cache;
    net.forward(x, out_size.second, out_size.first, cache);
    nn::split_depth_sigma_forward(cache.output(), depth, sigma);
  } else if (arch == "resnet") {
    const auto net_size = args.has("net-size") ? parse_size(args, "net-size") : std::make_pair(img.width, img.height);
    const SafeTensorsFile file = read_safetensors(weights);
    nn::DepthNet<T> net(nn::infer_resnet_width(file), nn::infer_depthnet_scales(file));
    nn::load_weights<T>(net, file);
    net.set_training(false);
    const Image8 resized = resize_image_bilinear(img, net_size.first, net_size.second);
    Tensor4<T> x(1, 3, net_size.second, net_size.first);
    normalize_image(resized, x.data());
    nn::DepthNetCache<T> cache;
    net.forward(x, cache);
    nn::upsample_bilinear_forward(cache.output(0), sig_out, out_size.second, out_size.first, true);
    nn::split_depth_sigma_forward(sig_out, depth, sigma);
  } else {
    fail("depth: --arch must be vits-dpt or resnet, got '", arch, "'");
  }
  write_outputs(out, depth, sigma);
  std::cout << "depth: wrote " << out << "/depth.npy, sigma.npy, depth.png, sigma.png (" << out_size.first << "x"
            << out_size.second << ")\n";
  return 0;
}

coprou::cli::Command reg("depth", "depth and uncertainty of one image (ViT-S/14 + DPT or the CNN DepthNet)", kHelp,
                         run_depth);

}  // namespace
