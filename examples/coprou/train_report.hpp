// What `coprou train` shows and logs: the progress bar on stderr (a redrawn line on a terminal,
// a plain line every ~10 s otherwise), the log.jsonl records and the validation summary.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/eval/colormap.hpp"
#include "coprou/io/file.hpp"
#include "coprou/loss/objective.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/checkpoint.hpp"
#include "coprou/train/config.hpp"
#include "coprou/train/validate.hpp"

namespace train_report {

/// A model from released-name weight files, widths and heads read from the files; without a
/// DepthNet file the DepthNet keeps its default (width 1, 4 heads) and is not loaded.
template <typename T>
coprou::train::VoModel<T> load_model(const std::string& posenet_path, const std::string& depthnet_path) {
  using namespace coprou;
  const SafeTensorsFile pf = read_safetensors(posenet_path);
  double depth_width = 1.0;
  int heads = 4;
  SafeTensorsFile df;
  if (!depthnet_path.empty()) {
    df = read_safetensors(depthnet_path);
    depth_width = nn::infer_resnet_width(df);
    heads = nn::infer_depthnet_scales(df);
  }
  train::VoModel<T> model(depth_width, nn::infer_resnet_width(pf), heads);
  nn::load_weights<T>(model.pose, pf);
  if (!depthnet_path.empty()) nn::load_weights<T>(model.depth, df);
  return model;
}

/// The model of a training checkpoint (RUN/checkpoints/step_*.safetensors): the widths from
/// the configuration in its metadata, the weights loaded (the optimiser state is read and dropped).
template <typename T>
coprou::train::VoModel<T> load_checkpoint_model(const std::string& path) {
  using namespace coprou;
  const SafeTensorsFile f = read_safetensors(path);
  auto it = f.metadata.find("config");
  if (it == f.metadata.end()) fail(path, ": not a coprou checkpoint (no 'config' in the metadata)");
  nlohmann::ordered_json j;
  try {
    j = nlohmann::ordered_json::parse(it->second);
  } catch (const nlohmann::json::exception&) {
    fail(path, ": the configuration in the metadata is not valid JSON");
  }
  const train::TrainConfig cfg = train::config_from_json(j, path + " (metadata)");
  train::VoModel<T> model(cfg.depth_width, cfg.pose_width, 4);
  nn::AdamW<T> opt;
  train::load_checkpoint(path, model, opt);
  return model;
}

inline std::string duration_text(double s) {
  if (!std::isfinite(s) || s < 0) return "?";
  char buf[32];
  const long t = static_cast<long>(s + 0.5);
  if (t >= 3600) std::snprintf(buf, sizeof buf, "%ldh%02ldm", t / 3600, (t / 60) % 60);
  else if (t >= 60) std::snprintf(buf, sizeof buf, "%ldm%02lds", t / 60, t % 60);
  else std::snprintf(buf, sizeof buf, "%lds", t);
  return buf;
}

class Progress {
 public:
  Progress(int64_t total, int batch, bool plain) : total_(total), batch_(batch), plain_(plain) {
    start_ = last_print_ = std::chrono::steady_clock::now();
  }
  void update(int64_t step, const coprou::LossValues& v) {
    if (first_step_ < 0) first_step_ = step - 1;
    step_ = step;
    last_ = v;
    const auto now = std::chrono::steady_clock::now();
    const double since = std::chrono::duration<double>(now - last_print_).count();
    if (plain_ && since < 10 && step != total_ && step != first_step_ + 1) return;
    if (!plain_ && since < 0.2 && step != total_) return;
    last_print_ = now;
    draw();
  }
  void message(const std::string& line) {
    if (!plain_ && drawn_) std::cerr << "\r\033[K";
    std::cerr << line << "\n";
    if (!plain_ && drawn_) draw();
  }
  void finish() {
    if (!plain_ && drawn_) std::cerr << "\n";
    drawn_ = false;
  }
  double train_seconds() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  }
  double images_per_second() const {
    const double s = train_seconds();
    return s > 0 && first_step_ >= 0 ? double(step_ - first_step_) * batch_ / s : 0.0;
  }
  double eta_seconds() const {
    const double ips = images_per_second();
    return ips > 0 ? double(total_ - step_) * batch_ / ips : NAN;
  }

 private:
  void draw() {
    const int width = 24;
    const int fill = total_ > 0 ? int(double(step_) / double(total_) * width) : width;
    std::ostringstream os;
    os << "[" << std::string(size_t(fill), '=') << std::string(size_t(width - fill), ' ') << "] step " << step_ << "/"
       << total_;
    char buf[160];
    std::snprintf(buf, sizeof buf, "  loss %.4f (photo %.4f geo %.4f smooth %.4f)  %.1f img/s  ETA %s", last_.total,
                  last_.photometric, last_.geometry, last_.smoothness, images_per_second(),
                  duration_text(eta_seconds()).c_str());
    os << buf;
    if (plain_) std::cerr << os.str() << "\n";
    else std::cerr << "\r\033[K" << os.str() << std::flush;
    drawn_ = true;
  }
  int64_t total_, step_ = 0, first_step_ = -1;
  int batch_;
  bool plain_, drawn_ = false;
  coprou::LossValues last_;
  std::chrono::steady_clock::time_point start_, last_print_;
};

inline nlohmann::ordered_json step_json(int64_t step, const coprou::LossValues& v, double lr, const Progress& p) {
  return {{"step", step},
          {"loss", {{"total", v.total}, {"photometric", v.photometric}, {"geometry", v.geometry}, {"smoothness", v.smoothness}}},
          {"lr", lr},
          {"images_per_s", p.images_per_second()},
          {"elapsed_s", p.train_seconds()}};
}

inline nlohmann::ordered_json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr);
}

/// The summary keys of the issue: ate, t_err, r_err, segments, the diagnostics, depth and σ.
inline nlohmann::ordered_json validation_json(const coprou::train::ValidationResult& r) {
  nlohmann::ordered_json j;
  j["sequence"] = r.sequence;
  j["frames"] = r.frames;
  const bool gt = r.has_ground_truth;
  j["ate"] = gt ? number_or_null(r.kitti.ate) : nlohmann::ordered_json(nullptr);
  j["t_err"] = gt && !r.kitti.no_segments ? number_or_null(r.kitti.t_err) : nlohmann::ordered_json(nullptr);
  j["r_err"] = gt && !r.kitti.no_segments ? number_or_null(r.kitti.r_err) : nlohmann::ordered_json(nullptr);
  j["segments"] = gt ? r.kitti.segments : 0;
  j["fwd_cos"] = number_or_null(r.diagnostics.fwd_cos);
  j["rev_cos"] = number_or_null(r.diagnostics.rev_cos);
  j["yaw_corr"] = number_or_null(r.diagnostics.yaw_corr);
  j["yaw_gain"] = number_or_null(r.diagnostics.yaw_gain);
  j["planar_t_err"] = number_or_null(r.diagnostics.planar_t_err);
  j["planar_ate"] = number_or_null(r.diagnostics.planar_ate);
  j["depth_abs_rel"] = number_or_null(r.depth_abs_rel);
  j["sigma_auroc"] = number_or_null(r.sigma_auroc);
  j["sigma_t_auroc"] = number_or_null(r.sigma_t_auroc);
  return j;
}

inline std::string validation_line(int64_t step, const coprou::train::ValidationResult& r) {
  char buf[400];
  std::snprintf(buf, sizeof buf,
                "validation step %lld seq %s: ATE %.2f m  t_err %.1f%%  fwd_cos %.3f  rev_cos %.3f  yaw_corr %.3f  "
                "yaw_gain %.2f  AbsRel %.3f  AUROC(sigma_eff) %.3f",
                static_cast<long long>(step), r.sequence.c_str(), r.kitti.ate, r.kitti.no_segments ? NAN : r.kitti.t_err,
                r.diagnostics.fwd_cos, r.diagnostics.rev_cos, r.diagnostics.yaw_corr, r.diagnostics.yaw_gain,
                r.depth_abs_rel, r.sigma_auroc);
  return buf;
}

/// On resume: keep only the log lines up to `step` (what the checkpoint has seen).
inline void truncate_log(const std::string& path, int64_t step) {
  std::ifstream in(path);
  if (!in) return;
  std::string line, kept;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    int64_t s = -1;
    try {
      s = nlohmann::json::parse(line).value("step", int64_t(-1));
    } catch (const std::exception&) {
      continue;  // a torn last line from a kill
    }
    if (s <= step) kept += line + "\n";
  }
  coprou::write_file_atomic(path, kept);
}

/// The maps of one frame stacked: image, ground-truth inverse depth on the prediction's scale
/// (median ratio), predicted inverse depth, Σ_t, σ_eff, residual (small maps enlarged ×4).
inline coprou::Image8 maps_picture(const coprou::train::FrameMaps& m) {
  using namespace coprou;
  const int W = m.width, H = m.height, zoom = W < 400 ? 4 : 1;
  std::vector<float> inv(m.depth.size());
  for (size_t i = 0; i < inv.size(); ++i) inv[i] = 1.f / m.depth[i];
  const double inv_hi = eval::percentile(inv, 98);
  std::vector<Image8> rows{m.image};
  if (!m.gt_depth.empty()) {  // ground truth on the prediction's scale (median ratio)
    std::vector<float> gp, pp, g(m.gt_depth.size(), 0.f);
    for (size_t i = 0; i < g.size(); ++i)
      if (m.gt_depth[i] > 0) gp.push_back(m.gt_depth[i]), pp.push_back(m.depth[i]);
    const double s = gp.empty() ? 1.0 : eval::percentile(gp, 50) / eval::percentile(pp, 50);
    for (size_t i = 0; i < g.size(); ++i) g[i] = m.gt_depth[i] > 0 ? float(s / m.gt_depth[i]) : 0.f;
    rows.push_back(eval::colorize(g, W, H, 0, inv_hi));
  }
  rows.push_back(eval::colorize(inv, W, H, 0, inv_hi));
  rows.push_back(eval::colorize(m.sigma, W, H, 0, 1));
  if (!m.sigma_eff.empty()) rows.push_back(eval::colorize(m.sigma_eff, W, H, 0, 1));
  rows.push_back(eval::colorize(m.residual, W, H, 0, eval::percentile(m.residual, 99)));
  for (auto& r : rows) r = eval::enlarge(r, zoom);
  return eval::stack_vertical(rows);
}

}  // namespace train_report
