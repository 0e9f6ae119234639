// SVG plots of an evaluation: the top-down (x–z) trajectory of ground truth and aligned
// prediction, and the KITTI-devkit style error-versus-segment-length plot (t_err and r_err, the
// mean over the segments of each length). Plain text, fixed formatting, so the same result gives
// the same bytes. Polylines drop points closer than ~0.75 px to the last one drawn, which keeps a
// 1600-frame plot to a few tens of kilobytes without a visible difference.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "coprou/eval/kitti_metrics.hpp"
#include "coprou/io/file.hpp"

namespace coprou {
namespace eval {
namespace svg {

inline std::string num(double v, int decimals = 1) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  std::string s = buf;
  if (s == "-0" || s == "-0.0" || s == "-0.00") s = s.substr(1);
  return s;
}

inline std::string escape(const std::string& text) {
  std::string out;
  for (char c : text) {
    if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '&') out += "&amp;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

/// A "nice" tick spacing (1, 2 or 5 × 10^k) giving about `target` intervals over `range`.
inline double tick_step(double range, int target = 5) {
  if (!(range > 0)) return 1.0;
  const double raw = range / target, p = std::pow(10.0, std::floor(std::log10(raw)));
  const double m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}

inline std::string text(double x, double y, const std::string& s, const char* anchor = "middle", int size = 12) {
  return "<text x=\"" + num(x) + "\" y=\"" + num(y) + "\" font-size=\"" + std::to_string(size) +
         "\" text-anchor=\"" + anchor + "\">" + escape(s) + "</text>\n";
}

inline std::string line(double x0, double y0, double x1, double y1, const char* stroke = "#999",
                        double width = 1) {
  return "<line x1=\"" + num(x0) + "\" y1=\"" + num(y0) + "\" x2=\"" + num(x1) + "\" y2=\"" + num(y1) +
         "\" stroke=\"" + stroke + "\" stroke-width=\"" + num(width) + "\"/>\n";
}

/// Points already in pixels; near-duplicates (< min_px from the last kept point) are dropped.
inline std::string polyline(const std::vector<std::pair<double, double>>& pts, const char* stroke, double width,
                            double min_px = 0.75) {
  std::string p;
  double lx = 0, ly = 0;
  for (size_t i = 0; i < pts.size(); ++i) {
    const bool last = i + 1 == pts.size();
    if (i && !last && std::hypot(pts[i].first - lx, pts[i].second - ly) < min_px) continue;
    if (!p.empty()) p += ' ';
    p += num(pts[i].first) + "," + num(pts[i].second);
    lx = pts[i].first;
    ly = pts[i].second;
  }
  return "<polyline fill=\"none\" stroke=\"" + std::string(stroke) + "\" stroke-width=\"" + num(width) +
         "\" stroke-linejoin=\"round\" points=\"" + p + "\"/>\n";
}

inline std::string header(int w, int h) {
  return "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(w) + "\" height=\"" +
         std::to_string(h) + "\" viewBox=\"0 0 " + std::to_string(w) + " " + std::to_string(h) +
         "\" font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n";
}

/// Enough decimals for tick labels `step` apart (0.05 deg/100 m steps are common).
inline int decimals_for(double step) {
  int d = 0;
  while (d < 6 && step * std::pow(10.0, d) < 0.999) ++d;
  return d;
}

/// Axis frame with ticks. Data → pixel maps are x ↦ px0 + (x − x0)·sx and y ↦ py0 − (y − y0)·sy.
struct Frame {
  double left, top, width, height;  // pixels
  double x0, x1, y0, y1;            // data range
  double px(double x) const { return left + (x - x0) / (x1 - x0) * width; }
  double py(double y) const { return top + height - (y - y0) / (y1 - y0) * height; }
  std::string draw(const std::string& xlabel, const std::string& ylabel) const {
    std::string s = "<rect x=\"" + num(left) + "\" y=\"" + num(top) + "\" width=\"" + num(width) +
                    "\" height=\"" + num(height) + "\" fill=\"none\" stroke=\"#333\"/>\n";
    const double sx = tick_step(x1 - x0), sy = tick_step(y1 - y0);
    for (double x = std::ceil(x0 / sx) * sx; x <= x1 + 1e-9 * sx; x += sx) {
      s += line(px(x), top + height, px(x), top + height + 4, "#333");
      s += text(px(x), top + height + 16, num(x, decimals_for(sx)), "middle", 11);
    }
    for (double y = std::ceil(y0 / sy) * sy; y <= y1 + 1e-9 * sy; y += sy) {
      s += line(left - 4, py(y), left, py(y), "#333");
      s += text(left - 6, py(y) + 4, num(y, decimals_for(sy)), "end", 11);
    }
    s += text(left + width / 2, top + height + 34, xlabel);
    s += "<text x=\"" + num(left - 44) + "\" y=\"" + num(top + height / 2) +
         "\" font-size=\"12\" text-anchor=\"middle\" transform=\"rotate(-90 " + num(left - 44) + " " +
         num(top + height / 2) + ")\">" + escape(ylabel) + "</text>\n";
    return s;
  }
};

}  // namespace svg

/// One aligned prediction to draw beside the ground truth.
struct PlotTrack {
  std::string label;
  const EvalResult* result;
};

/// Top-down trajectories: x to the right, z (forward) up, one metre the same length on both
/// axes; the ground truth of the first track and every track's aligned prediction.
inline std::string trajectories_svg(const std::vector<PlotTrack>& tracks, const std::string& title,
                                    const std::string& footer) {
  check(!tracks.empty() && !tracks[0].result->gt.empty(), "plot: no ground truth to draw");
  static const char* colours[] = {"#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd"};
  const EvalResult& r0 = *tracks[0].result;
  double xmin = 1e300, xmax = -1e300, zmin = 1e300, zmax = -1e300;
  auto grow = [&](const Eigen::Matrix4d& T) {
    xmin = std::min(xmin, T(0, 3));
    xmax = std::max(xmax, T(0, 3));
    zmin = std::min(zmin, T(2, 3));
    zmax = std::max(zmax, T(2, 3));
  };
  for (const auto& T : r0.gt) grow(T);
  for (const auto& t : tracks)
    for (const auto& T : t.result->aligned_pred) grow(T);
  // Equal aspect: widen the shorter range about its centre, with a 5 % margin.
  const double span = std::max({xmax - xmin, zmax - zmin, 1e-6}) * 1.05;
  const double cx = 0.5 * (xmin + xmax), cz = 0.5 * (zmin + zmax);
  const int W = 520, H = 540;
  svg::Frame fr{70, 40, 430, 430, cx - span / 2, cx + span / 2, cz - span / 2, cz + span / 2};
  std::string s = svg::header(W, H);
  s += svg::text(W / 2.0, 22, title, "middle", 14);
  s += fr.draw("x [m]", "z [m]");
  std::vector<std::pair<double, double>> g;
  for (const auto& T : r0.gt) g.emplace_back(fr.px(T(0, 3)), fr.py(T(2, 3)));
  s += svg::polyline(g, "#222", 1.5);
  s += svg::line(85, 60, 105, 60, "#222", 2) + svg::text(110, 64, "ground truth", "start", 11);
  for (size_t i = 0; i < tracks.size(); ++i) {
    const char* c = colours[i % 5];
    std::vector<std::pair<double, double>> p;
    for (const auto& T : tracks[i].result->aligned_pred) p.emplace_back(fr.px(T(0, 3)), fr.py(T(2, 3)));
    s += svg::polyline(p, c, 1.5);
    const double y = 76 + 16 * double(i);
    s += svg::line(85, y, 105, y, c, 2) + svg::text(110, y + 4, tracks[i].label, "start", 11);
  }
  s += "<circle cx=\"" + svg::num(fr.px(r0.gt[r0.pred_frames.front()](0, 3))) + "\" cy=\"" +
       svg::num(fr.py(r0.gt[r0.pred_frames.front()](2, 3))) + "\" r=\"3\" fill=\"#222\"/>\n";
  s += svg::text(W / 2.0, H - 12, footer, "middle", 12);
  return s + "</svg>\n";
}

/// Top-down trajectory of one prediction, with its metrics underneath.
inline std::string trajectory_svg(const EvalResult& r, const std::string& title) {
  char info[160];
  std::snprintf(info, sizeof info, "ATE %.2f m   t_err %.2f %%   r_err %.2f deg/100 m", r.ate, r.t_err, r.r_err);
  const std::string footer = r.no_segments ? std::string("ATE ") + svg::num(r.ate, 2) + " m   (no segments)" : info;
  return trajectories_svg({{std::string("prediction (") + alignment_name(r.align) + ")", &r}}, title, footer);
}

/// Mean t_err [%] and r_err [deg/100 m] per segment length, side by side.
inline std::string segment_errors_svg(const EvalResult& r, const std::string& title) {
  const int W = 760, H = 330;
  std::string s = svg::header(W, H);
  s += svg::text(W / 2.0, 22, title, "middle", 14);
  if (r.no_segments) {
    s += svg::text(W / 2.0, H / 2.0, "no 100-800 m segment fits this trajectory (t_err, r_err not measured)");
    return s + "</svg>\n";
  }
  double lmin = r.per_length.front().length, lmax = r.per_length.back().length;
  if (!(lmax > lmin)) lmax = lmin + 100;
  for (int panel = 0; panel < 2; ++panel) {
    double ymax = 0;
    for (const auto& le : r.per_length)
      if (le.count) ymax = std::max(ymax, panel ? le.r_err : le.t_err);
    ymax = ymax > 0 ? ymax * 1.15 : 1.0;
    svg::Frame fr{70.0 + 375 * panel, 40, 290, 230, lmin - 50, lmax + 50, 0, ymax};
    s += fr.draw("segment length [m]", panel ? "r_err [deg/100 m]" : "t_err [%]");
    std::vector<std::pair<double, double>> pts;
    const char* colour = panel ? "#1f77b4" : "#d62728";
    for (const auto& le : r.per_length) {
      if (!le.count) continue;
      const double v = panel ? le.r_err : le.t_err;
      pts.emplace_back(fr.px(le.length), fr.py(v));
      s += "<circle cx=\"" + svg::num(fr.px(le.length)) + "\" cy=\"" + svg::num(fr.py(v)) + "\" r=\"3\" fill=\"" +
           colour + "\"/>\n";
    }
    s += svg::polyline(pts, colour, 1.5, 0);
  }
  return s + "</svg>\n";
}

/// Per-axis trajectories: x, y and z [m] of the ground truth and every track's aligned prediction
/// against the ground-truth frame index, one panel per axis.
inline std::string trajectory_axes_svg(const std::vector<PlotTrack>& tracks, const std::string& title,
                                       const std::string& footer) {
  check(!tracks.empty() && !tracks[0].result->gt.empty(), "plot: no ground truth to draw");
  static const char* colours[] = {"#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd"};
  const EvalResult& r0 = *tracks[0].result;
  const int W = 760, panel_h = 170, H = 60 + 3 * (panel_h + 50) + 20;
  std::string s = svg::header(W, H);
  s += svg::text(W / 2.0, 22, title, "middle", 14);
  const double f1 = std::max<double>(1.0, double(r0.gt.size() - 1));
  const char* names[3] = {"x [m]", "y [m]", "z [m]"};
  for (int axis = 0; axis < 3; ++axis) {
    double lo = 1e300, hi = -1e300;
    for (const auto& T : r0.gt) lo = std::min(lo, T(axis, 3)), hi = std::max(hi, T(axis, 3));
    for (const auto& t : tracks)
      for (const auto& T : t.result->aligned_pred) lo = std::min(lo, T(axis, 3)), hi = std::max(hi, T(axis, 3));
    const double pad = std::max(0.05 * (hi - lo), 0.5);
    svg::Frame fr{80, 45.0 + axis * (panel_h + 50), 640, double(panel_h), 0, f1, lo - pad, hi + pad};
    s += fr.draw(axis == 2 ? "frame" : "", names[axis]);
    std::vector<std::pair<double, double>> g;
    for (size_t i = 0; i < r0.gt.size(); ++i) g.emplace_back(fr.px(double(i)), fr.py(r0.gt[i](axis, 3)));
    s += svg::polyline(g, "#222", 1.5);
    for (size_t k = 0; k < tracks.size(); ++k) {
      const EvalResult& r = *tracks[k].result;
      std::vector<std::pair<double, double>> p;
      for (size_t i = 0; i < r.aligned_pred.size() && i < r.pred_frames.size(); ++i)
        p.emplace_back(fr.px(double(r.pred_frames[i])), fr.py(r.aligned_pred[i](axis, 3)));
      s += svg::polyline(p, colours[k % 5], 1.2);
    }
  }
  double lx = 90;
  s += svg::line(lx, 36, lx + 20, 36, "#222", 2) + svg::text(lx + 24, 40, "ground truth", "start", 11);
  lx += 110;
  for (size_t k = 0; k < tracks.size(); ++k) {
    s += svg::line(lx, 36, lx + 20, 36, colours[k % 5], 2) + svg::text(lx + 24, 40, tracks[k].label, "start", 11);
    lx += 34 + 7 * double(tracks[k].label.size());
  }
  s += svg::text(W / 2.0, H - 8, footer, "middle", 12);
  return s + "</svg>\n";
}

/// `path` gets the trajectory; the segment plot goes beside it as `<path without .svg>_segments.svg`.
/// Returns both paths. Written atomically.
inline std::vector<std::string> write_plots(const EvalResult& r, const std::string& path, const std::string& title) {
  std::string stem = path;
  if (stem.size() > 4 && stem.compare(stem.size() - 4, 4, ".svg") == 0) stem.resize(stem.size() - 4);
  const std::string seg_path = stem + "_segments.svg";
  write_file_atomic(path, trajectory_svg(r, title));
  write_file_atomic(seg_path, segment_errors_svg(r, title + ": error vs segment length"));
  return {path, seg_path};
}

}  // namespace eval
}  // namespace coprou
