// coprou report — the main job's verdict: a training run's final and initial networks and the
// constant-velocity baseline on one held-out sequence, side by side (RUN/summary.json, a table,
// the trajectories and colour-mapped maps).
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/eval/colormap.hpp"
#include "coprou/eval/plot.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/config.hpp"
#include "coprou/train/validate.hpp"
#include "train_report.hpp"

namespace {

const char* kHelp =
    "usage: coprou report --run RUN_DIR --sequence NN [--data ROOT] [--frame T]\n\n"
    "Evaluates RUN_DIR/final (trained), RUN_DIR/initial (untrained) and the constant-velocity\n"
    "baseline (identity rotation, equal steps along +z) on ROOT/sequences/NN at the run's size and\n"
    "preset (RUN_DIR/config.json; ROOT defaults to its dataset.root), with the metrics of\n"
    "coprou diagnose, and writes into RUN_DIR:\n"
    "  summary.json        {trained, untrained, constant_velocity: {ate, t_err, r_err, segments,\n"
    "                       fwd_cos, rev_cos, yaw_corr, yaw_gain, planar_t_err, depth_abs_rel,\n"
    "                       sigma_auroc, ...}, train_seconds, iterations}\n"
    "  trajectories.svg    top view of the ground truth and the three (7-dof aligned)\n"
    "  poses_<name>.txt    the three trajectories (KITTI format)\n"
    "  maps_trained.png, maps_untrained.png   frame T (default: the middle frame): image,\n"
    "                      ground-truth and predicted inverse depth, Sigma_t, sigma_eff, residual\n"
    "and prints the table.\n";

std::string cell(const nlohmann::ordered_json& j, const char* key, const char* fmt) {
  if (!j.contains(key) || j[key].is_null()) return "-";
  char buf[32];
  if (j[key].is_number_integer()) std::snprintf(buf, sizeof buf, "%lld", j[key].get<long long>());
  else std::snprintf(buf, sizeof buf, fmt, j[key].get<double>());
  return buf;
}

int run_report(const std::vector<std::string>& argv) {
  using namespace coprou;
  using T = float;
  cli::Args args("report", argv, {"run", "sequence", "data", "frame"}, {});
  const std::string run = args.require("run"), seq = args.require("sequence");
  const train::TrainConfig cfg = train::read_config(run + "/config.json");
  train::DatasetOptions dopt;
  dopt.root = args.get("data", cfg.root);
  dopt.sequences = {seq};
  dopt.width = cfg.width;
  dopt.height = cfg.height;
  dopt.cache_bytes = 0;
  train::KittiDataset data(dopt);
  const auto gt = data.ground_truth_poses(0);
  if (!gt) fail(dopt.root, "/poses/", seq, ".txt: the report needs ground truth");
  const int N = data.frame_count(0, 2);

  train::ValidationOptions vo;
  vo.loss = cfg.loss_config();
  vo.visual_frame = static_cast<int>(args.get_int("frame", N / 2));
  nlohmann::ordered_json summary;
  std::vector<train::ValidationResult> results;
  for (const char* name : {"trained", "untrained"}) {
    const std::string dir = run + (std::string(name) == "trained" ? "/final" : "/initial");
    train::VoModel<T> model = train_report::load_model<T>(dir + "/posenet.safetensors", dir + "/depthnet.safetensors");
    results.push_back(train::validate_sequence(model, data, 0, vo));
    summary[name] = train_report::validation_json(results.back());
    write_kitti_poses(run + "/poses_" + name + ".txt", results.back().trajectory);
    if (results.back().visual.frame >= 0)
      write_png(run + "/maps_" + name + ".png", train_report::maps_picture(results.back().visual));
  }
  {
    train::ValidationResult r;
    r.sequence = seq;
    r.frames = N;
    r.motions = train::constant_velocity_motions(N);
    r.reversed = r.motions;
    train::evaluate_motions(r.motions, r.reversed, *gt, vo.align, r);
    results.push_back(r);
    summary["constant_velocity"] = train_report::validation_json(r);
    write_kitti_poses(run + "/poses_constant_velocity.txt", r.trajectory);
  }
  std::error_code ec;
  if (std::filesystem::exists(run + "/train_summary.json", ec)) {
    const auto ts = nlohmann::json::parse(read_file_text(run + "/train_summary.json"));
    summary["train_seconds"] = ts["train_seconds"];
    summary["iterations"] = ts["steps"];
  }
  summary["sequence"] = seq;
  write_file_atomic(run + "/summary.json", summary.dump(2) + "\n");
  write_file_atomic(run + "/trajectories.svg",
                    eval::trajectories_svg({{"trained", &results[0].kitti},
                                            {"untrained", &results[1].kitti},
                                            {"constant velocity", &results[2].kitti}},
                                           "sequence " + seq + " (7-dof aligned)", "coprou report " + run));

  const char* rows[] = {"trained", "untrained", "constant_velocity"};
  std::printf("%-18s %8s %8s %8s %5s %8s %8s %8s %8s %8s %8s %8s\n", "", "ATE[m]", "t_err%", "r_err", "segs",
              "fwd_cos", "rev_cos", "yaw_corr", "yaw_gain", "plan_t%", "AbsRel", "AUROC");
  for (const char* r : rows) {
    const auto& j = summary[r];
    std::printf("%-18s %8s %8s %8s %5s %8s %8s %8s %8s %8s %8s %8s\n", r, cell(j, "ate", "%.2f").c_str(),
                cell(j, "t_err", "%.1f").c_str(), cell(j, "r_err", "%.2f").c_str(), cell(j, "segments", "%.0f").c_str(),
                cell(j, "fwd_cos", "%.3f").c_str(), cell(j, "rev_cos", "%.3f").c_str(),
                cell(j, "yaw_corr", "%.3f").c_str(), cell(j, "yaw_gain", "%.2f").c_str(),
                cell(j, "planar_t_err", "%.1f").c_str(), cell(j, "depth_abs_rel", "%.3f").c_str(),
                cell(j, "sigma_auroc", "%.3f").c_str());
  }
  if (summary.contains("train_seconds"))
    std::printf("trained for %s steps in %.0f s\n", summary["iterations"].dump().c_str(),
                summary["train_seconds"].get<double>());
  return 0;
}

coprou::cli::Command reg("report", "compare a run's trained and initial networks and constant velocity", kHelp,
                         run_report);

}  // namespace
