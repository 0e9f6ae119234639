// coprou diagnose — what a trained model has learned, on one held-out sequence: the KITTI
// metrics of its VO trajectory and the learning diagnostics (train/validate.hpp), or those of
// the constant-velocity baseline; optionally the trajectory and colour-mapped maps of one frame.
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "coprou/eval/colormap.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/validate.hpp"
#include "train_report.hpp"

namespace {

const char* kHelp =
    "usage: coprou diagnose --data ROOT --sequence NN --width W --height H\n"
    "                       (--weights DIR | --posenet P.safetensors [--depthnet D.safetensors]\n"
    "                        | --checkpoint RUN/checkpoints/step_N.safetensors | --constant-velocity)\n"
    "                       [--preset NAME] [--frames N] [--json OUT.json] [--poses OUT.txt]\n"
    "                       [--maps OUT.png --frame T]\n\n"
    "Runs the PoseNet (evaluation mode) on every consecutive pair of ROOT/sequences/NN/image_2\n"
    "and on every reversed pair, chains the trajectory and prints one JSON object:\n"
    "  ate, t_err, r_err, segments   KITTI protocol, 7-dof alignment (coprou eval)\n"
    "  fwd_cos, rev_cos              median cosines of the translation direction with the truth and\n"
    "                                with minus the reversed pair's (a constant bias gives -1)\n"
    "  yaw_corr, yaw_gain            per-frame yaw against the truth: correlation, LS gain\n"
    "  planar_t_err, planar_ate      the same trajectory with x, z and yaw only\n"
    "  depth_abs_rel                 DepthNet AbsRel after median scaling (where depth_2/ exists)\n"
    "  sigma_auroc, sigma_t_auroc    AUROC of sigma_eff and of Sigma_t for moving-object pixels\n"
    "                                (where dynamic_2/ exists)\n"
    "  --weights DIR         DIR/posenet.safetensors and DIR/depthnet.safetensors (a run's final/)\n"
    "  --checkpoint FILE     a training checkpoint of coprou train (both networks; the widths\n"
    "                        come from the configuration stored in it)\n"
    "  --constant-velocity   the baseline: identity rotation, equal steps along +z\n"
    "  --preset NAME         sampling and uncertainty of sigma_eff (default coprou-official)\n"
    "  --frames N            only the first N frames\n"
    "  --poses FILE          also write the trajectory (KITTI format)\n"
    "  --maps FILE.png       a picture of frame T: the image, ground-truth depth, predicted\n"
    "                        inverse depth, Sigma_t, sigma_eff and the photometric residual, stacked\n";

int run_diagnose(const std::vector<std::string>& argv) {
  using namespace coprou;
  using T = float;
  cli::Args args("diagnose", argv,
                 {"data", "sequence", "width", "height", "weights", "posenet", "depthnet", "checkpoint", "preset", "frames", "json",
                  "poses", "maps", "frame"},
                 {"constant-velocity"});
  train::DatasetOptions dopt;
  dopt.root = args.require("data");
  dopt.sequences = {args.require("sequence")};
  dopt.width = static_cast<int>(args.get_int("width", 0));
  dopt.height = static_cast<int>(args.get_int("height", 0));
  if (dopt.width <= 0 || dopt.height <= 0) fail("diagnose: --width and --height are required and positive");
  dopt.cache_bytes = 0;
  const bool cv = args.flag("constant-velocity");
  const int sources = int(cv) + int(args.has("weights")) + int(args.has("posenet")) + int(args.has("checkpoint"));
  if (sources != 1) fail("diagnose: give exactly one of --weights, --posenet, --checkpoint or --constant-velocity");
  if (args.has("maps") != args.has("frame")) fail("diagnose: --maps needs --frame and the other way round");
  train::KittiDataset data(dopt);

  train::ValidationOptions vo;
  vo.loss = LossConfig::preset_config(args.get("preset", "coprou-official"));
  vo.max_frames = static_cast<int>(args.get_int("frames", 0));
  vo.visual_frame = static_cast<int>(args.get_int("frame", -1));
  train::ValidationResult r;
  if (cv) {
    int N = data.frame_count(0, 2);
    if (vo.max_frames > 0 && vo.max_frames < N) N = vo.max_frames;
    r.sequence = dopt.sequences[0];
    r.frames = N;
    r.motions = train::constant_velocity_motions(N);
    r.reversed = r.motions;  // the baseline predicts forward for the reversed pair too
    const auto gt = data.ground_truth_poses(0);
    if (!gt) fail(dopt.root, "/poses/", r.sequence, ".txt: the baseline needs ground truth");
    train::evaluate_motions(r.motions, r.reversed, *gt, vo.align, r);
  } else if (args.has("checkpoint")) {
    train::VoModel<T> model = train_report::load_checkpoint_model<T>(args.get("checkpoint", ""));
    vo.depth_metrics = true;
    r = train::validate_sequence(model, data, 0, vo);
  } else {
    std::string pose_path = args.get("posenet", ""), depth_path = args.get("depthnet", "");
    if (args.has("weights")) {
      pose_path = args.get("weights", "") + "/posenet.safetensors";
      depth_path = args.get("weights", "") + "/depthnet.safetensors";
    }
    train::VoModel<T> model = train_report::load_model<T>(pose_path, depth_path);
    vo.depth_metrics = !depth_path.empty();
    r = train::validate_sequence(model, data, 0, vo);
  }
  const nlohmann::ordered_json j = train_report::validation_json(r);
  if (args.has("json")) write_file_atomic(args.get("json", ""), j.dump(2) + "\n");
  if (args.has("poses")) write_kitti_poses(args.get("poses", ""), r.trajectory);
  if (args.has("maps")) {
    if (r.visual.frame < 0) fail("diagnose: frame ", vo.visual_frame, " has no maps (out of range, or no DepthNet)");
    write_png(args.get("maps", ""), train_report::maps_picture(r.visual));
  }
  std::cout << j.dump() << "\n";
  return 0;
}

coprou::cli::Command reg("diagnose", "what a trained model learned: VO metrics and learning diagnostics", kHelp,
                         run_diagnose);

}  // namespace
