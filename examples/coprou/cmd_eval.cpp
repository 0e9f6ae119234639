// `coprou eval`: scores predicted trajectories against KITTI / TUM ground truth with the
// reference KITTI protocol (include/coprou/eval/, docs/evaluation.md).
#include <algorithm>
#include <filesystem>
#include <iostream>
#include <set>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/eval/kitti_metrics.hpp"
#include "coprou/eval/plot.hpp"
#include "coprou/eval/summary.hpp"
#include "coprou/io/pose_file.hpp"

namespace {

namespace fs = std::filesystem;
using namespace coprou;

const char* kUsage =
    "usage: coprou eval --gt GT.txt --pred PRED.txt [options]\n"
    "       coprou eval --gt A.txt,B.txt --pred PA.txt,PB.txt [options]\n"
    "       coprou eval --gt-dir GT_DIR --pred-dir PRED_DIR [options]\n"
    "\n"
    "Scores predicted camera-to-world trajectories with the KITTI odometry protocol of the\n"
    "reference tool (kitti-odom-eval): t_err [%] and r_err [deg/100 m] over 100-800 m segments\n"
    "starting every 10 ground-truth frames, ATE [m] (RMSE after alignment) and frame-to-frame RPE\n"
    "(means, in m and deg). Files are KITTI (12 numbers a line, or 13 with a leading frame index)\n"
    "or TUM (t tx ty tz qx qy qz qw), detected by their column count.\n"
    "\n"
    "options:\n"
    "  --gt FILE[,FILE...]     ground-truth poses\n"
    "  --pred FILE[,FILE...]   predicted poses, one per --gt file, paired in order\n"
    "  --gt-dir DIR            ground truth DIR/NAME.txt for every PRED_DIR/NAME.txt\n"
    "  --pred-dir DIR          predictions, every *.txt in it (sorted by name)\n"
    "  --align MODE            7dof (default; Umeyama Sim(3)), 6dof, scale, scale_7dof, none\n"
    "  --json                  print JSON: {ate, t_err, r_err, rpe_trans, rpe_rot, segments, ...} for\n"
    "                          one pair; {sequences: {NAME: {...}}, mean: {...}, median: {...}} for several\n"
    "  --plot FILE.svg         write the top-down x-z trajectory plot to FILE.svg and the error vs\n"
    "                          segment length plot to FILE_segments.svg; with several sequences FILE is\n"
    "                          a folder that gets NAME.svg and NAME_segments.svg\n"
    "  --gt-times FILE         timestamps (KITTI times.txt) of a KITTI --gt paired with a TUM --pred\n"
    "  --pred-times FILE       timestamps of a KITTI --pred paired with a TUM --gt\n"
    "  --max-dt SECONDS        timestamp association tolerance for TUM files (default 0.01)\n"
    "  --interval S            the predictions are of every S-th frame (coprou vo --interval S): the\n"
    "                          ground truth (and --gt-times) is subsampled to frames 0, S, 2S, ...\n"
    "                          before scoring, as the released evaluator does (default 1)\n"
    "  --scenes FILE           scenes.json of coprou nuscenes-import: sequences are named by their\n"
    "                          scene (NN -> scene-XXXX) in the table and the JSON\n"
    "\n"
    "A sequence in which no segment fits (shorter than 100 m of GT path, or a prediction that stops\n"
    "early) gets t_err = r_err = 0 as in the reference tool, a warning on stderr and\n"
    "\"no_segments\": true; it is left out of the mean and median of t_err and r_err.\n";

struct Job {
  std::string name, gt, pred;
};

std::vector<Job> jobs_from_dirs(const std::string& gt_dir, const std::string& pred_dir) {
  if (!fs::is_directory(gt_dir)) fail(gt_dir, ": not a directory (--gt-dir)");
  if (!fs::is_directory(pred_dir)) fail(pred_dir, ": not a directory (--pred-dir)");
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(pred_dir))
    if (entry.is_regular_file() && entry.path().extension() == ".txt") names.push_back(entry.path().filename().string());
  std::sort(names.begin(), names.end());  // directory order is not deterministic
  if (names.empty()) fail(pred_dir, ": no *.txt prediction files");
  std::vector<Job> jobs;
  for (const auto& n : names) {
    const fs::path gt = fs::path(gt_dir) / n;
    if (!fs::is_regular_file(gt)) fail((fs::path(pred_dir) / n).string(), ": no ground truth ", gt.string());
    jobs.push_back({fs::path(n).stem().string(), gt.string(), (fs::path(pred_dir) / n).string()});
  }
  return jobs;
}

int run_eval(const std::vector<std::string>& argv) {
  const cli::Args args("eval", argv,
                       {"gt", "pred", "gt-dir", "pred-dir", "align", "plot", "gt-times", "pred-times", "max-dt", "interval", "scenes"},
                       {"json"});
  eval::EvalOptions opt;
  opt.align = eval::parse_alignment(args.get("align", "7dof"));
  eval::PairingOptions pairing;
  pairing.max_dt = args.get_double("max-dt", 0.01);
  if (!(pairing.max_dt >= 0)) fail("eval: --max-dt must be a non-negative number of seconds");
  const long long interval_arg = args.get_int("interval", 1);
  if (interval_arg < 1 || interval_arg > 1000) fail("eval: --interval must be between 1 and 1000 (got ", interval_arg, ")");
  const int interval = static_cast<int>(interval_arg);

  std::vector<Job> jobs;
  bool multi = false;
  const bool dirs = args.has("gt-dir") || args.has("pred-dir");
  if (dirs) {
    if (args.has("gt") || args.has("pred")) fail("eval: use either --gt/--pred or --gt-dir/--pred-dir, not both");
    jobs = jobs_from_dirs(args.require("gt-dir"), args.require("pred-dir"));
    multi = true;
  } else {
    const std::vector<std::string> gts = cli::split_list(args.require("gt"), "eval: --gt"),
                                   preds = cli::split_list(args.require("pred"), "eval: --pred");
    if (gts.size() != preds.size())
      fail("eval: ", gts.size(), " --gt files but ", preds.size(), " --pred files (they are paired in order)");
    std::set<std::string> seen;
    for (size_t i = 0; i < gts.size(); ++i) {
      std::string name = fs::path(preds[i]).stem().string();
      if (!seen.insert(name).second)
        fail("eval: two predictions are named '", name, "'; rename one or use --gt-dir/--pred-dir");
      jobs.push_back({name, gts[i], preds[i]});
    }
    multi = jobs.size() > 1;
  }
  if (multi && (args.has("gt-times") || args.has("pred-times")))
    fail("eval: --gt-times/--pred-times apply to a single --gt/--pred pair only");
  if (args.has("gt-times")) pairing.gt_times = subsample_values(read_timestamps(args.require("gt-times")), interval);
  if (args.has("pred-times")) pairing.pred_times = read_timestamps(args.require("pred-times"));

  if (args.has("scenes")) {  // NN → the scene name of a nuScenes import
    const std::string path = args.require("scenes");
    const nlohmann::json j = nlohmann::json::parse(read_file_text(path), nullptr, false);
    if (j.is_discarded() || !j.contains("sequences") || !j["sequences"].is_object())
      fail(path, ": not a scenes.json of coprou nuscenes-import (no \"sequences\" object)");
    for (auto& job : jobs) {
      auto it = j["sequences"].find(job.name);
      if (it == j["sequences"].end() || !it->contains("scene") || !(*it)["scene"].is_string())
        fail(path, ": no scene for sequence '", job.name, "'");
      job.name = (*it)["scene"].get<std::string>();
    }
  }
  std::vector<std::string> names;
  std::vector<eval::EvalResult> results;
  for (const auto& job : jobs) {
    const PoseFile gt = subsample_poses(read_pose_file(job.gt), interval);
    const PoseFile pred = read_pose_file(job.pred);
    results.push_back(eval::evaluate(eval::pair_trajectories(gt, pred, pairing), opt));
    names.push_back(job.name);
    const auto& r = results.back();
    if (r.no_segments)
      std::cerr << "coprou: warning: " << job.pred << ": no 100-800 m segment has both ends predicted ("
                << eval::svg::num(r.covered_path_length, 1)
                << " m of ground-truth path between its first and last frame); t_err and r_err are reported as 0 with \"no_segments\": true\n";
  }

  std::vector<std::string> written;
  if (args.has("plot")) {
    const std::string plot = args.require("plot");
    if (!multi) {
      written = eval::write_plots(results[0], plot, names[0] + " (" + eval::alignment_name(opt.align) + ")");
    } else {
      std::error_code ec;
      fs::create_directories(plot, ec);
      if (ec || !fs::is_directory(plot)) fail(plot, ": cannot create the plot folder");
      for (size_t i = 0; i < results.size(); ++i) {
        const auto w = eval::write_plots(results[i], (fs::path(plot) / (names[i] + ".svg")).string(),
                                         names[i] + " (" + eval::alignment_name(opt.align) + ")");
        written.insert(written.end(), w.begin(), w.end());
      }
    }
  }

  if (args.flag("json")) {
    const nlohmann::ordered_json j = multi ? eval::multi_to_json(names, results) : eval::result_to_json(results[0]);
    std::cout << j.dump(2) << "\n";
  } else {
    std::cout << eval::format_table(names, results);
    for (const auto& w : written) std::cout << "wrote " << w << "\n";
  }
  return 0;
}

const cli::Command reg("eval", "score trajectories with the KITTI odometry protocol (t_err, r_err, ATE, RPE)",
                       kUsage, run_eval);

}  // namespace
