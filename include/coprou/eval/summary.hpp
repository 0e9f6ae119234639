// Reporting evaluation results: the JSON object of SPEC §9, the statistics over several
// sequences (mean and median per metric, the nuScenes convention) and the human-readable table.
//
// Over sequences, t_err and r_err are averaged only over the sequences that have at least one
// segment: the reference's 0 for a sequence without segments is "not measured", not "perfect",
// and would pull the mean down. ATE and RPE use every sequence.
#pragma once

#include <algorithm>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/eval/kitti_metrics.hpp"

namespace coprou {
namespace eval {

/// `{"ate", "t_err", "r_err", "rpe_trans", "rpe_rot", "segments", …}` for one sequence.
inline nlohmann::ordered_json result_to_json(const EvalResult& r) {
  nlohmann::ordered_json j;
  j["ate"] = r.ate;
  j["t_err"] = r.t_err;
  j["r_err"] = r.r_err;
  j["rpe_trans"] = r.rpe_trans;
  j["rpe_rot"] = r.rpe_rot;
  j["segments"] = r.segments;
  j["no_segments"] = r.no_segments;
  j["frames"] = r.frames;
  j["gt_frames"] = r.gt_frames;
  j["rpe_pairs"] = r.rpe_pairs;
  j["align"] = alignment_name(r.align);
  j["scale"] = r.similarity.scale;
  j["gt_path_length"] = r.gt_path_length;
  j["covered_path_length"] = r.covered_path_length;
  nlohmann::ordered_json per_length = nlohmann::ordered_json::array();
  for (const auto& le : r.per_length)
    per_length.push_back({{"length", le.length}, {"segments", le.count}, {"t_err", le.t_err}, {"r_err", le.r_err}});
  j["per_length"] = per_length;
  return j;
}

/// Mean and median of each metric over sequences.
struct SequenceStats {
  size_t sequences = 0;
  size_t sequences_with_segments = 0;
  double ate = 0, t_err = 0, r_err = 0, rpe_trans = 0, rpe_rot = 0, segments = 0;
};

inline double mean_of(const std::vector<double>& v) {
  if (v.empty()) return 0.0;
  double s = 0;
  for (double x : v) s += x;
  return s / static_cast<double>(v.size());
}

/// The middle value, or the mean of the two middle values for an even count.
inline double median_of(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const size_t m = v.size() / 2;
  return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

/// `median` false → means, true → medians.
inline SequenceStats sequence_stats(const std::vector<EvalResult>& results, bool median) {
  std::vector<double> ate, t, r, rt, rr, seg;
  for (const auto& x : results) {
    ate.push_back(x.ate);
    rt.push_back(x.rpe_trans);
    rr.push_back(x.rpe_rot);
    seg.push_back(static_cast<double>(x.segments));
    if (!x.no_segments) {
      t.push_back(x.t_err);
      r.push_back(x.r_err);
    }
  }
  auto stat = [median](const std::vector<double>& v) { return median ? median_of(v) : mean_of(v); };
  SequenceStats s;
  s.sequences = results.size();
  s.sequences_with_segments = t.size();
  s.ate = stat(ate);
  s.t_err = stat(t);
  s.r_err = stat(r);
  s.rpe_trans = stat(rt);
  s.rpe_rot = stat(rr);
  s.segments = stat(seg);
  return s;
}

inline nlohmann::ordered_json stats_to_json(const SequenceStats& s) {
  return {{"ate", s.ate},           {"t_err", s.t_err},     {"r_err", s.r_err},
          {"rpe_trans", s.rpe_trans}, {"rpe_rot", s.rpe_rot}, {"segments", s.segments},
          {"sequences", s.sequences}, {"sequences_with_segments", s.sequences_with_segments}};
}

/// `{"sequences": {NAME: {…}}, "mean": {…}, "median": {…}}`; names are unique keys.
inline nlohmann::ordered_json multi_to_json(const std::vector<std::string>& names, const std::vector<EvalResult>& results) {
  check(names.size() == results.size(), "eval: ", names.size(), " names for ", results.size(), " results");
  nlohmann::ordered_json j;
  j["sequences"] = nlohmann::ordered_json::object();
  for (size_t i = 0; i < names.size(); ++i) j["sequences"][names[i]] = result_to_json(results[i]);
  j["mean"] = stats_to_json(sequence_stats(results, false));
  j["median"] = stats_to_json(sequence_stats(results, true));
  return j;
}

namespace detail {
inline std::string table_row(const std::string& name, const std::string& frames, const std::string& segments,
                             double ate, double t, double r, double rt, double rr, bool no_segments) {
  char buf[256];
  if (no_segments)
    std::snprintf(buf, sizeof buf, "%-12s %7s %8s %10.4f %9s %10s %10.5f %10.5f\n", name.c_str(), frames.c_str(),
                  segments.c_str(), ate, "-", "-", rt, rr);
  else
    std::snprintf(buf, sizeof buf, "%-12s %7s %8s %10.4f %9.4f %10.4f %10.5f %10.5f\n", name.c_str(), frames.c_str(),
                  segments.c_str(), ate, t, r, rt, rr);
  return buf;
}
}  // namespace detail

/// The human-readable table: one row per sequence, then mean and median rows when there are
/// several. A sequence without segments shows `-` for t_err and r_err (the reference prints 0).
inline std::string format_table(const std::vector<std::string>& names, const std::vector<EvalResult>& results) {
  char head[256];
  std::snprintf(head, sizeof head, "%-12s %7s %8s %10s %9s %10s %10s %10s\n", "sequence", "frames", "segments",
                "ATE[m]", "t_err[%]", "r_err[deg]", "RPE_t[m]", "RPE_r[deg]");
  std::string out = head;
  for (size_t i = 0; i < results.size(); ++i) {
    const auto& r = results[i];
    out += detail::table_row(names[i], std::to_string(r.frames), std::to_string(r.segments), r.ate, r.t_err,
                             r.r_err, r.rpe_trans, r.rpe_rot, r.no_segments);
  }
  if (results.size() > 1) {
    for (bool median : {false, true}) {
      const SequenceStats s = sequence_stats(results, median);
      out += detail::table_row(median ? "median" : "mean", "", "", s.ate, s.t_err, s.r_err, s.rpe_trans,
                               s.rpe_rot, s.sequences_with_segments == 0);
    }
  }
  if (!results.empty())
    out += std::string("alignment ") + alignment_name(results.front().align) +
           "; t_err in %, r_err in deg/100 m over 100-800 m segments; RPE is a per-frame mean\n";
  return out;
}

}  // namespace eval
}  // namespace coprou
