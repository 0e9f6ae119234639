// coprou viz — figures: the maps of one pair of frames under trained weights, and trajectory
// plots of pose files against ground truth.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli.hpp"
#include "coprou/eval/colormap.hpp"
#include "coprou/eval/kitti_metrics.hpp"
#include "coprou/eval/plot.hpp"
#include "coprou/geometry/camera.hpp"
#include "coprou/io/calib.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/loss/pairwise.hpp"
#include "coprou/nn/vo.hpp"
#include "train_report.hpp"

namespace {

const char* kHelp =
    "usage: coprou viz maps --weights DIR --target T.png --reference R.png --calib CALIB.txt\n"
    "                       [--camera 2] [--width W --height H] [--preset NAME] [--scale N] --out DIR\n"
    "       coprou viz trajectory --gt GT.txt --poses A.txt[,B.txt...] [--labels a[,b...]]\n"
    "                       [--align 7dof|6dof|scale|scale_7dof|none] [--title TEXT] --out DIR\n\n"
    "maps: the DepthNet on both frames and the PoseNet on (target, reference) (evaluation mode,\n"
    "weights DIR/posenet.safetensors and DIR/depthnet.safetensors, e.g. a run's final/), then the\n"
    "preset's pairwise term (default coprou-official) for target <- reference. Writes into DIR\n"
    "colour-mapped PNGs (magma, with a labelled scale bar):\n"
    "  inverse_depth.png   1/D of the target (bright = near)    sigma_t.png    Sigma_t\n"
    "  sigma_eff.png       sigma_eff (uncertainty presets)      residual.png   r, mean over RGB\n"
    "  valid_mask.png, auto_mask.png   the warp's in-image mask and the auto-mask M (white = 1)\n"
    "  warped_reference.png            the reference warped into the target;   target.png\n"
    "  maps.png            all of them stacked;   maps.json   ranges, pose, sizes\n"
    "  --calib     KITTI calib.txt; K = P<camera> scaled from the images' size to the network's\n"
    "  --width/--height  network input size (default: the target's size)\n"
    "  --scale N   enlarge every picture N times (default: the smallest N giving >= 800 px width)\n\n"
    "trajectory: each pose file against the ground truth (KITTI or TUM, paired and aligned as in\n"
    "coprou eval); writes DIR/trajectory_top.svg (x-z top view, equal axes) and\n"
    "DIR/trajectory_axes.svg (x, y, z against the frame index), and prints ATE and t_err.\n";

namespace fs = std::filesystem;

coprou::Image8 gray(const std::vector<float>& m, int W, int H) {
  coprou::Image8 img;
  img.width = W, img.height = H, img.channels = 3;
  img.pixels.resize(size_t(W) * size_t(H) * 3);
  for (size_t i = 0; i < m.size(); ++i)
    for (int c = 0; c < 3; ++c) img.pixels[i * 3 + size_t(c)] = m[i] > 0.5f ? 255 : 0;
  return img;
}

int run_maps(const coprou::cli::Args& args) {
  using namespace coprou;
  using T = float;
  const std::string weights = args.require("weights"), out = args.require("out"), calib_path = args.require("calib");
  const Image8 tgt0 = read_image(args.require("target"), 3), ref0 = read_image(args.require("reference"), 3);
  if (tgt0.width != ref0.width || tgt0.height != ref0.height)
    fail("viz: the target is ", tgt0.width, "x", tgt0.height, " but the reference is ", ref0.width, "x", ref0.height);
  if (args.has("width") != args.has("height")) fail("viz: give both --width and --height, or neither");
  const int W = int(args.get_int("width", tgt0.width)), H = int(args.get_int("height", tgt0.height));
  if (W < 32 || H < 32 || W > 8192 || H > 8192) fail("viz: the network size must be between 32 and 8192, got ", W, "x", H);
  const int camera = int(args.get_int("camera", 2));
  const Eigen::Matrix3d K0 = camera_intrinsics(read_kitti_calib(calib_path), camera, calib_path);
  const Eigen::Matrix3d K = scale_intrinsics<double>(K0, double(W) / tgt0.width, double(H) / tgt0.height);
  const LossConfig cfg = LossConfig::preset_config(args.get("preset", "coprou-official"));
  train::VoModel<T> model =
      train_report::load_model<T>(weights + "/posenet.safetensors", weights + "/depthnet.safetensors");
  model.set_training(false);
  const int scale = int(args.get_int("scale", std::max(1, (800 + W - 1) / W)));
  if (scale < 1 || scale > 16) fail("viz: --scale must be between 1 and 16, got ", scale);

  const Image8 tgt = tgt0.width == W && tgt0.height == H ? tgt0 : resize_image_bilinear(tgt0, W, H);
  const Image8 ref = ref0.width == W && ref0.height == H ? ref0 : resize_image_bilinear(ref0, W, H);
  const Index HW = Index(W) * H;
  Tensor4<T> img_t(1, 3, H, W), img_s(1, 3, H, W), pair(1, 6, H, W);
  normalize_image(tgt, img_t.data());
  normalize_image(ref, img_s.data());
  std::copy(img_t.data(), img_t.data() + 3 * HW, pair.data());
  std::copy(img_s.data(), img_s.data() + 3 * HW, pair.data() + 3 * HW);
  nn::PoseNetCache<T> pc;
  const Tensor2<T> pose = model.pose.forward(pair, pc);
  nn::DepthNetCache<T> dc;
  Tensor4<T> d_t, s_t, d_s, s_s;
  model.depth.forward(img_t, dc);
  nn::split_depth_sigma_forward(dc.output(0), d_t, s_t);
  model.depth.forward(img_s, dc);
  nn::split_depth_sigma_forward(dc.output(0), d_s, s_s);
  Tensor3<T> Kb(1, 3, 3);
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) Kb(0, a, b) = T(K(a, b));
  PairwiseInputs<T> pi;
  pi.tgt_img = &img_t, pi.ref_img = &img_s, pi.tgt_depth = &d_t, pi.ref_depth = &d_s;
  pi.tgt_sigma = &s_t, pi.ref_sigma = &s_s, pi.pose = &pose, pi.intrinsics = &Kb;
  PairwiseTerm<T> term;
  term.forward(cfg, pi);

  const size_t n = static_cast<size_t>(HW);
  std::vector<float> inv(n), sigma(n), sigma_eff, residual(n, 0.f), valid(n), mask(n);
  for (Index i = 0; i < HW; ++i) {
    inv[size_t(i)] = 1.f / float(d_t.data()[i]);
    sigma[size_t(i)] = float(s_t.data()[i]);
    for (Index c = 0; c < 3; ++c) residual[size_t(i)] += float(term.r.data()[c * HW + i]) / 3.f;
    valid[size_t(i)] = float(term.warp.valid.data()[i]);
    mask[size_t(i)] = float(term.mask.data()[i]);
  }
  if (cfg.uses_sigma()) sigma_eff.assign(term.sigma_eff.data(), term.sigma_eff.data() + HW);
  Image8 warped;
  warped.width = W, warped.height = H, warped.channels = 3;
  warped.pixels.resize(size_t(HW) * 3);
  for (Index i = 0; i < HW; ++i)
    for (Index c = 0; c < 3; ++c) {  // undo x = (v/255 − 0.45)/0.225
      const double v = (double(term.warped_img.data()[c * HW + i]) * 0.225 + 0.45) * 255.0;
      warped.pixels[size_t(i) * 3 + size_t(c)] = uint8_t(std::lround(std::min(255.0, std::max(0.0, v))));
    }

  auto labeled = [&](const std::vector<float>& m, double lo, double hi) {
    return eval::colorize_labeled(m, W, H, lo, hi, 6, 1);  // the font grows with --scale
  };
  struct Picture {
    std::string name;
    Image8 img;
    double lo, hi;
  };
  std::vector<Picture> pics;
  pics.push_back({"target", tgt, 0, 255});
  const double inv_hi = eval::percentile(inv, 99);
  pics.push_back({"inverse_depth", labeled(inv, 0, inv_hi), 0, inv_hi});
  pics.push_back({"sigma_t", labeled(sigma, 0, 1), 0, 1});
  if (!sigma_eff.empty()) {
    const double hi = std::max(1.0, eval::percentile(sigma_eff, 99));
    pics.push_back({"sigma_eff", labeled(sigma_eff, 0, hi), 0, hi});
  }
  const double r_hi = eval::percentile(residual, 99);
  pics.push_back({"residual", labeled(residual, 0, r_hi), 0, r_hi});
  pics.push_back({"valid_mask", gray(valid, W, H), 0, 1});
  pics.push_back({"auto_mask", gray(mask, W, H), 0, 1});
  pics.push_back({"warped_reference", warped, 0, 255});

  fs::create_directories(out);
  nlohmann::ordered_json info;
  info["width"] = W, info["height"] = H, info["scale"] = scale, info["preset"] = cfg.preset;
  info["pose"] = std::vector<double>(pose.data(), pose.data() + 6);
  info["valid_fraction"] = std::count(valid.begin(), valid.end(), 1.f) / double(HW);
  info["auto_mask_fraction"] = std::count(mask.begin(), mask.end(), 1.f) / double(HW);
  std::vector<Image8> stacked;
  for (const auto& p : pics) {
    const Image8 big = eval::enlarge(p.img, scale);
    write_png(out + "/" + p.name + ".png", big);
    stacked.push_back(big);
    info["maps"][p.name] = {{"lo", p.lo}, {"hi", p.hi}};
  }
  write_png(out + "/maps.png", eval::stack_vertical(stacked));
  write_file_atomic(out + "/maps.json", info.dump(2) + "\n");
  std::fprintf(stderr, "viz: wrote %zu maps (%dx%d, x%d) and maps.png into %s\n", pics.size(), W, H, scale,
               out.c_str());
  return 0;
}

int run_trajectory(const coprou::cli::Args& args) {
  using namespace coprou;
  const std::string gt = args.require("gt"), out = args.require("out");
  const std::vector<std::string> files = cli::split_list(args.require("poses"), "viz: --poses");
  std::vector<std::string> labels;
  if (args.has("labels")) labels = cli::split_list(args.require("labels"), "viz: --labels");
  if (!labels.empty() && labels.size() != files.size())
    fail("viz: --labels has ", labels.size(), " names for ", files.size(), " pose files");
  for (size_t i = labels.size(); i < files.size(); ++i) labels.push_back(fs::path(files[i]).stem().string());
  eval::EvalOptions opt;
  opt.align = eval::parse_alignment(args.get("align", "7dof"));
  std::vector<eval::EvalResult> results;
  for (const auto& f : files) results.push_back(eval::evaluate_files(gt, f, opt));
  std::vector<eval::PlotTrack> tracks;
  std::string footer;
  for (size_t i = 0; i < files.size(); ++i) {
    tracks.push_back({labels[i], &results[i]});
    char buf[160];
    std::snprintf(buf, sizeof buf, "%s%s: ATE %.2f m, t_err %s", i ? "   " : "", labels[i].c_str(), results[i].ate,
                  results[i].no_segments ? "-" : (eval::svg::num(results[i].t_err, 2) + " %").c_str());
    footer += buf;
    std::printf("%-20s ATE %8.3f m   t_err %s\n", labels[i].c_str(), results[i].ate,
                results[i].no_segments ? "- (no segments)" : (eval::svg::num(results[i].t_err, 2) + " %").c_str());
  }
  const std::string title = args.get("title", fs::path(gt).filename().string()) + " (" +
                            eval::alignment_name(opt.align) + " aligned)";
  const std::string top = eval::trajectories_svg(tracks, title, footer);
  const std::string axes = eval::trajectory_axes_svg(tracks, title, footer);
  fs::create_directories(out);
  write_file_atomic(out + "/trajectory_top.svg", top);
  write_file_atomic(out + "/trajectory_axes.svg", axes);
  return 0;
}

int run_viz(const std::vector<std::string>& argv) {
  using namespace coprou;
  if (argv.empty() || (argv[0] != "maps" && argv[0] != "trajectory"))
    fail("viz: the first argument must be 'maps' or 'trajectory' (see coprou viz --help)");
  const std::vector<std::string> rest(argv.begin() + 1, argv.end());
  if (argv[0] == "maps") {
    cli::Args args("viz maps", rest,
                   {"weights", "target", "reference", "calib", "camera", "width", "height", "preset", "scale", "out"}, {});
    return run_maps(args);
  }
  cli::Args args("viz trajectory", rest, {"gt", "poses", "labels", "align", "title", "out"}, {});
  return run_trajectory(args);
}

coprou::cli::Command reg("viz", "figures: maps of a pair of frames, trajectory plots", kHelp, run_viz);

}  // namespace
