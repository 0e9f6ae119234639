// coprou loss — evaluates the objective on .npy inputs and writes its gradients (SPEC §9).
#include <cmath>
#include <filesystem>
#include <iostream>
#include <memory>
#include <set>
#include <string>

#include <nlohmann/json.hpp>

#include "cli.hpp"
#include "coprou/io/npy.hpp"
#include "coprou/loss/objective.hpp"

namespace {

std::string help_text() {
  std::string keys;
  size_t col = 14;
  for (const auto& k : coprou::LossConfig::option_names()) {  // the config's own list
    if (col + k.size() + 1 > 98) keys += "\n              ", col = 14;
    keys += " " + k;
    col += k.size() + 1;
  }
  return "usage: coprou loss --preset NAME --inputs DIR [--out DIR] [--dtype float64|float32]\n"
         "                   [--set KEY=VALUE ...]\n\n"
         "Evaluates the CoProU objective on the .npy files of DIR (tgt_img, ref_img_k, intrinsics,\n"
         "tgt_depth, tgt_sigma, ref_depth_k, ref_sigma_k, pose_k, pose_inv_k; k = 0, 1, ...) and prints\n"
         "{\"photometric\": ..., \"geometry\": ..., \"smoothness\": ..., \"total\": ...}.\n"
         "  --preset    coprou-official | coprou-paper | single-uncertainty | sc-depth\n"
         "  --out DIR   write d_<name>.npy (the gradient of total) for every differentiable input\n"
         "  --dtype     arithmetic precision (default float64); gradients are written in it\n"
         "  --terms     also print each pairwise term (photometric, geometry, in-image and mask\n"
         "              counts, as the reference's expected.json) and each frame's smoothness\n"
         "  --set K=V   override one switch of the preset; repeat it or give a comma-separated list,\n"
         "              applied in order, e.g. --set sampling=exact --set masked_mean=plain\n"
         "              keys:" +
         keys + "\n";
}

bool file_exists(const std::string& p) { return std::filesystem::is_regular_file(p); }
bool dir_exists(const std::string& p) { return std::filesystem::is_directory(p); }

template <typename T>
int run_typed(const coprou::LossConfig& cfg, const std::string& dir, const std::string& out_dir, bool terms) {
  using namespace coprou;
  auto path = [&](const std::string& name) { return dir + "/" + name + ".npy"; };
  auto need = [&](const std::string& name) {
    check(file_exists(path(name)), path(name), ": missing input file");
    return path(name);
  };
  Tensor4<T> tgt_img = read_npy_tensor<T, 4>(need("tgt_img"));
  Tensor3<T> K = read_npy_tensor<T, 3>(need("intrinsics"));
  Tensor4<T> tgt_depth = read_npy_tensor<T, 4>(need("tgt_depth"));
  std::unique_ptr<Tensor4<T>> tgt_sigma;
  if (file_exists(path("tgt_sigma"))) tgt_sigma.reset(new Tensor4<T>(read_npy_tensor<T, 4>(path("tgt_sigma"))));
  std::vector<Tensor4<T>> ref_img, ref_depth, ref_sigma;
  std::vector<Tensor2<T>> pose, pose_inv;
  size_t K_refs = 0;
  while (file_exists(path("ref_img_" + std::to_string(K_refs)))) ++K_refs;
  check(K_refs > 0, path("ref_img_0"), ": missing input file");
  bool have_ref_sigma = true;
  for (size_t k = 0; k < K_refs; ++k) {
    const std::string s = std::to_string(k);
    ref_img.push_back(read_npy_tensor<T, 4>(need("ref_img_" + s)));
    ref_depth.push_back(read_npy_tensor<T, 4>(need("ref_depth_" + s)));
    pose.push_back(read_npy_tensor<T, 2>(need("pose_" + s)));
    pose_inv.push_back(read_npy_tensor<T, 2>(need("pose_inv_" + s)));
    if (file_exists(path("ref_sigma_" + s)))
      ref_sigma.push_back(read_npy_tensor<T, 4>(path("ref_sigma_" + s)));
    else
      have_ref_sigma = false;
  }
  if (cfg.uses_sigma()) {
    check(tgt_sigma != nullptr, need("tgt_sigma"), ": missing input file");
    for (size_t k = 0; k < K_refs; ++k)
      check(have_ref_sigma, need("ref_sigma_" + std::to_string(k)), ": missing input file");
  }
  for (Index b = 0; b < K.dimension(0); ++b) check_intrinsics(intrinsics_at(K, b), path("intrinsics"));
  // Values the objective cannot take: non-finite anything, depth ≤ 0, and (with uncertainty) Σ ≤ 0.
  auto check_values = [&](const T* v, Index n, const std::string& name, bool positive) {
    for (Index i = 0; i < n; ++i) {
      check(std::isfinite(static_cast<double>(v[i])), path(name), ": element ", i, " is not finite");
      check(!positive || v[i] > T(0), path(name), ": element ", i, " is ", v[i], ", must be positive");
    }
  };
  check_values(tgt_img.data(), tgt_img.size(), "tgt_img", false);
  check_values(tgt_depth.data(), tgt_depth.size(), "tgt_depth", true);
  if (tgt_sigma) check_values(tgt_sigma->data(), tgt_sigma->size(), "tgt_sigma", cfg.uses_sigma());
  for (size_t k = 0; k < K_refs; ++k) {
    const std::string s = std::to_string(k);
    check_values(ref_img[k].data(), ref_img[k].size(), "ref_img_" + s, false);
    check_values(ref_depth[k].data(), ref_depth[k].size(), "ref_depth_" + s, true);
    check_values(pose[k].data(), pose[k].size(), "pose_" + s, false);
    check_values(pose_inv[k].data(), pose_inv[k].size(), "pose_inv_" + s, false);
    if (have_ref_sigma) check_values(ref_sigma[k].data(), ref_sigma[k].size(), "ref_sigma_" + s, cfg.uses_sigma());
  }

  ObjectiveInputs<T> in;
  in.tgt_img = &tgt_img;
  in.intrinsics = &K;
  in.tgt_depth = &tgt_depth;
  in.tgt_sigma = tgt_sigma.get();
  for (size_t k = 0; k < K_refs; ++k) {
    in.ref_imgs.push_back(&ref_img[k]);
    in.ref_depths.push_back(&ref_depth[k]);
    in.poses.push_back(&pose[k]);
    in.poses_inv.push_back(&pose_inv[k]);
    if (have_ref_sigma) in.ref_sigmas.push_back(&ref_sigma[k]);
  }
  Objective<T> objective(cfg);
  const LossValues v = objective.forward(in);

  if (!out_dir.empty()) {
    Tensor4<T> d_tgt_depth(dims_of(tgt_depth)), d_tgt_sigma;
    d_tgt_depth.setZero();
    std::vector<Tensor4<T>> d_ref_depth(K_refs), d_ref_sigma(K_refs);
    std::vector<Tensor2<T>> d_pose(K_refs), d_pose_inv(K_refs);
    ObjectiveGrads<T> g;
    g.tgt_depth = &d_tgt_depth;
    const bool sig = cfg.uses_sigma();
    if (sig) {
      resize_zero(d_tgt_sigma, dims_of(*tgt_sigma));
      g.tgt_sigma = &d_tgt_sigma;
    }
    for (size_t k = 0; k < K_refs; ++k) {
      resize_zero(d_ref_depth[k], dims_of(ref_depth[k]));
      resize_zero(d_pose[k], dims_of(pose[k]));
      resize_zero(d_pose_inv[k], dims_of(pose_inv[k]));
      g.ref_depths.push_back(&d_ref_depth[k]);
      g.poses.push_back(&d_pose[k]);
      g.poses_inv.push_back(&d_pose_inv[k]);
      if (sig) {
        resize_zero(d_ref_sigma[k], dims_of(ref_sigma[k]));
        g.ref_sigmas.push_back(&d_ref_sigma[k]);
      }
    }
    objective.backward(g);
    auto out = [&](const std::string& name) { return out_dir + "/d_" + name + ".npy"; };
    write_npy(out("tgt_depth"), d_tgt_depth);
    if (sig) write_npy(out("tgt_sigma"), d_tgt_sigma);
    for (size_t k = 0; k < K_refs; ++k) {
      const std::string s = std::to_string(k);
      write_npy(out("ref_depth_" + s), d_ref_depth[k]);
      write_npy(out("pose_" + s), d_pose[k]);
      write_npy(out("pose_inv_" + s), d_pose_inv[k]);
      if (sig) write_npy(out("ref_sigma_" + s), d_ref_sigma[k]);
    }
  }
  nlohmann::ordered_json j;
  j["photometric"] = v.photometric;
  j["geometry"] = v.geometry;
  j["smoothness"] = v.smoothness;
  j["total"] = v.total;
  if (terms) {
    nlohmann::ordered_json list = nlohmann::ordered_json::array();
    for (const TermReport& t : v.terms) {
      nlohmann::ordered_json e;
      e["ref"] = t.ref;
      e["direction"] = t.forward ? "forward" : "backward";
      e["photometric"] = t.stats.photometric;
      e["geometry"] = t.stats.geometry;
      e["valid_inbounds"] = t.stats.valid_inbounds;
      e["mask_count"] = t.stats.photo_mean.mask_count;
      e["expanded_count_photometric"] = t.stats.photo_mean.expanded_count;
      e["expanded_count_geometry"] = t.stats.geo_mean.expanded_count;
      e["mean_taken"] = t.stats.photo_mean.taken;
      list.push_back(e);
    }
    j["terms"] = list;
    j["smoothness_terms"] = v.smoothness_terms;
  }
  std::cout << j.dump() << "\n";
  return 0;
}

int run_loss(const std::vector<std::string>& argv) {
  using namespace coprou;
  cli::Args args("loss", argv, {"preset", "inputs", "out", "dtype", "set"}, {"terms"}, {"set"});
  LossConfig cfg = LossConfig::preset_config(args.require("preset"));
  for (const std::string& overrides : args.all("set")) {
    size_t start = 0;
    while (start < overrides.size()) {
      size_t end = overrides.find(',', start);
      if (end == std::string::npos) end = overrides.size();
      const std::string item = overrides.substr(start, end - start);
      const size_t eq = item.find('=');
      check(eq != std::string::npos, "loss: --set expects KEY=VALUE, got '", item, "'");
      cfg.set(item.substr(0, eq), item.substr(eq + 1));
      start = end + 1;
    }
  }
  const std::string dir = args.require("inputs");
  check(dir_exists(dir), dir, ": input directory does not exist");
  const std::string out_dir = args.get("out", "");
  if (!out_dir.empty()) check(dir_exists(out_dir), out_dir, ": output directory does not exist");
  const std::string dtype = args.get("dtype", "float64");
  if (dtype == "float64") return run_typed<double>(cfg, dir, out_dir, args.flag("terms"));
  if (dtype == "float32") return run_typed<float>(cfg, dir, out_dir, args.flag("terms"));
  fail("loss: --dtype must be float64 or float32, got '", dtype, "'");
}

coprou::cli::Command reg("loss", "evaluate the CoProU objective on .npy inputs, write its gradients", help_text(),
                         run_loss);

}  // namespace
