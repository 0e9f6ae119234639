// Trajectory files: KITTI odometry poses and TUM RGB-D trajectories, read and written.
//
// KITTI: one pose per line, the top three rows of the 4x4 camera-to-world matrix, row-major,
//   `r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz` (12 numbers; line n, 0-based, is frame n), or
//   13 numbers whose first is the 0-based frame index (ORB-SLAM2 style, frames may start late).
// TUM:   `timestamp tx ty tz qx qy qz qw` (8 numbers).
// In both, a line whose first token starts with `#` is a comment.
//
// The reader is stricter than the reference tool in what it refuses (it never truncates a 16-number
// line to 12, never accepts NaN/Inf) and more lenient in what it accepts (any run of spaces or tabs,
// CRLF line ends, trailing blank lines). Every error is one line naming the file and the line.
#pragma once

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"

namespace coprou {

enum class PoseFormat { automatic, kitti, tum };

inline PoseFormat parse_pose_format(const std::string& s) {
  if (s == "auto") return PoseFormat::automatic;
  if (s == "kitti") return PoseFormat::kitti;
  if (s == "tum") return PoseFormat::tum;
  fail("unknown pose format '", s, "' (expected auto, kitti or tum)");
}

/// The poses of one file, in file order.
struct PoseFile {
  std::string path;
  PoseFormat format = PoseFormat::kitti;  ///< kitti or tum after reading (never automatic)
  bool indexed = false;                   ///< KITTI with a leading frame index (13 columns)
  std::vector<Eigen::Matrix4d> poses;     ///< camera-to-world, homogeneous (last row 0 0 0 1)
  std::vector<long long> frames;  ///< KITTI: frame index (line number or first column); TUM: pose number
  std::vector<double> timestamps;  ///< TUM only: seconds
  std::vector<int> lines;          ///< 1-based line of each pose in the file, for messages

  size_t size() const { return poses.size(); }
};

namespace detail {

inline bool is_blank_char(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

/// Splits `line` on runs of blanks.
inline std::vector<std::string> split_blanks(const std::string& line) {
  std::vector<std::string> tokens;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_blank_char(line[i])) ++i;
    const size_t start = i;
    while (i < line.size() && !is_blank_char(line[i])) ++i;
    if (i > start) tokens.push_back(line.substr(start, i - start));
  }
  return tokens;
}

/// One finite number; the whole token must parse.
inline double parse_pose_number(const std::string& token, const std::string& path, int line) {
  const char* begin = token.c_str();
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(begin, &end);
  if (end == begin || *end != '\0') fail(path, ":", line, ": '", token, "' is not a number");
  if (!std::isfinite(v)) fail(path, ":", line, ": non-finite value '", token, "'");
  return v;
}

/// Lines of the file with their numbers; blank lines inside the data are an error (they would
/// silently shift the frame numbering of a 12-column file), blank lines at the end are not.
struct NumberedLine {
  int line;
  std::vector<std::string> tokens;
};

/// `text` is the content of the file `path` (which starts every message).
inline std::vector<NumberedLine> pose_file_lines(const std::string& text, const std::string& path) {
  std::vector<NumberedLine> out;
  int line_no = 0, first_blank = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) nl = text.size();
    const std::string line = text.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    std::vector<std::string> tokens = split_blanks(line);
    if (!tokens.empty() && tokens[0][0] == '#') continue;
    if (tokens.empty()) {
      if (!first_blank) first_blank = line_no;
      continue;
    }
    if (first_blank) fail(path, ":", first_blank, ": blank line inside the pose data");
    out.push_back({line_no, std::move(tokens)});
  }
  if (out.empty()) fail(path, ": empty file (no poses)");
  return out;
}

}  // namespace detail

/// Reads a KITTI pose file (12 numbers a line, or 13 with a leading frame index). Frame indices
/// of a 13-column file must be non-negative integers that strictly increase; a file is either
/// all 12-column or all 13-column.
namespace detail {
inline PoseFile kitti_from_lines(const std::string& path, const std::vector<NumberedLine>& lines) {
  PoseFile f;
  f.path = path;
  f.format = PoseFormat::kitti;
  f.indexed = lines.front().tokens.size() == 13;
  for (const auto& nl : lines) {
    const size_t n = nl.tokens.size();
    if (n != 12 && n != 13)
      fail(path, ":", nl.line, ": expected 12 numbers (or 13 with a leading frame index), got ", n);
    if ((n == 13) != f.indexed)
      fail(path, ":", nl.line, ": ", n, " columns, but the first line has ", f.indexed ? 13 : 12);
    double v[13];
    for (size_t i = 0; i < n; ++i) v[i] = detail::parse_pose_number(nl.tokens[i], path, nl.line);
    long long frame = static_cast<long long>(f.poses.size());
    const double* m = v;
    if (f.indexed) {
      if (v[0] < 0 || v[0] != std::floor(v[0]) || v[0] > 1e15)
        fail(path, ":", nl.line, ": frame index '", nl.tokens[0], "' is not a non-negative integer");
      frame = static_cast<long long>(v[0]);
      if (!f.frames.empty() && frame <= f.frames.back())
        fail(path, ":", nl.line, ": frame index ", frame, " does not increase (previous ", f.frames.back(), ")");
      m = v + 1;
    }
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) T(r, c) = m[4 * r + c];
    f.poses.push_back(T);
    f.frames.push_back(frame);
    f.lines.push_back(nl.line);
  }
  return f;
}
}  // namespace detail

inline PoseFile read_kitti_poses(const std::string& path) {
  return detail::kitti_from_lines(path, detail::pose_file_lines(read_file_text(path), path));
}

/// Reads a TUM trajectory (`t tx ty tz qx qy qz qw`). Timestamps must strictly increase and the
/// quaternion must be non-zero (it is normalised).
namespace detail {
inline PoseFile tum_from_lines(const std::string& path, const std::vector<NumberedLine>& lines) {
  PoseFile f;
  f.path = path;
  f.format = PoseFormat::tum;
  for (const auto& nl : lines) {
    if (nl.tokens.size() != 8)
      fail(path, ":", nl.line, ": expected 8 numbers (TUM: t tx ty tz qx qy qz qw), got ", nl.tokens.size());
    double v[8];
    for (int i = 0; i < 8; ++i) v[i] = detail::parse_pose_number(nl.tokens[i], path, nl.line);
    if (!f.timestamps.empty() && v[0] <= f.timestamps.back())
      fail(path, ":", nl.line, ": timestamp ", nl.tokens[0], " does not increase");
    Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);  // Eigen's constructor order is (w, x, y, z)
    const double qn = q.norm();
    if (!(qn > 1e-12)) fail(path, ":", nl.line, ": zero quaternion");
    q.coeffs() /= qn;
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() = q.toRotationMatrix();
    T.topRightCorner<3, 1>() = Eigen::Vector3d(v[1], v[2], v[3]);
    f.frames.push_back(static_cast<long long>(f.poses.size()));
    f.poses.push_back(T);
    f.timestamps.push_back(v[0]);
    f.lines.push_back(nl.line);
  }
  return f;
}
}  // namespace detail

inline PoseFile read_tum_poses(const std::string& path) {
  return detail::tum_from_lines(path, detail::pose_file_lines(read_file_text(path), path));
}

/// Parses the text of a pose file in either format; `automatic` decides by the first pose line:
/// 8 numbers → TUM, otherwise KITTI (which then reports a wrong column count itself). `path`
/// (the file) starts every message.
inline PoseFile parse_pose_text(const std::string& text, const std::string& path,
                                PoseFormat format = PoseFormat::automatic) {
  const auto lines = detail::pose_file_lines(text, path);
  const bool tum = format == PoseFormat::tum || (format == PoseFormat::automatic && lines.front().tokens.size() == 8);
  return tum ? detail::tum_from_lines(path, lines) : detail::kitti_from_lines(path, lines);
}

/// Reads either format (parse_pose_text on the file's text).
inline PoseFile read_pose_file(const std::string& path, PoseFormat format = PoseFormat::automatic) {
  return parse_pose_text(read_file_text(path), path, format);
}

/// The poses of frames 0, step, 2·step, … renumbered 0, 1, 2, …: the ground truth of a trajectory
/// estimated on every step-th frame (the released evaluator's subsampling). A KITTI file with
/// frame indices keeps the frames whose index is a multiple of step; other files every step-th pose.
inline PoseFile subsample_poses(const PoseFile& f, int step) {
  check(step >= 1, f.path, ": frame interval must be at least 1, got ", step);
  PoseFile out = f;
  out.poses.clear();
  out.frames.clear();
  out.timestamps.clear();
  out.lines.clear();
  for (size_t i = 0; i < f.size(); ++i) {
    const long long frame = f.indexed ? f.frames[i] : static_cast<long long>(i);
    if (frame % step != 0) continue;
    out.poses.push_back(f.poses[i]);
    out.frames.push_back(f.format == PoseFormat::tum ? static_cast<long long>(out.poses.size() - 1) : frame / step);
    if (!f.timestamps.empty()) out.timestamps.push_back(f.timestamps[i]);
    out.lines.push_back(f.lines[i]);
  }
  return out;
}

/// Every step-th value (0, step, 2·step, …).
inline std::vector<double> subsample_values(const std::vector<double>& v, int step) {
  std::vector<double> out;
  for (size_t i = 0; i < v.size(); i += static_cast<size_t>(step)) out.push_back(v[i]);
  return out;
}

/// One number per line (KITTI `times.txt`), from the text of the file `path`.
inline std::vector<double> parse_timestamps(const std::string& text, const std::string& path) {
  std::vector<double> t;
  for (const auto& nl : detail::pose_file_lines(text, path)) {
    if (nl.tokens.size() != 1) fail(path, ":", nl.line, ": expected one timestamp, got ", nl.tokens.size(), " numbers");
    t.push_back(detail::parse_pose_number(nl.tokens[0], path, nl.line));
  }
  return t;
}

/// Reads a KITTI `times.txt`, e.g. the timestamps of a KITTI ground truth.
inline std::vector<double> read_timestamps(const std::string& path) { return parse_timestamps(read_file_text(path), path); }

namespace detail {
inline void check_finite_pose(const Eigen::Matrix<double, 3, 4>& P, const std::string& path, size_t i) {
  if (!P.allFinite()) fail(path, ": pose ", i, " is not finite; nothing written");
}
inline void append_e8(std::string& out, double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.8e", v);
  out += buf;
}
}  // namespace detail

/// KITTI text: 12 numbers a line in `%.8e`, single spaces, `\n` line ends (what the reference
/// tool's single-space loader accepts).
inline std::string format_kitti_poses(const std::vector<Eigen::Matrix<double, 3, 4>>& poses,
                                      const std::string& path_for_errors = "poses") {
  std::string out;
  out.reserve(poses.size() * 12 * 16);
  for (size_t i = 0; i < poses.size(); ++i) {
    detail::check_finite_pose(poses[i], path_for_errors, i);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) {
        if (r || c) out += ' ';
        detail::append_e8(out, poses[i](r, c));
      }
    out += '\n';
  }
  return out;
}

/// Writes camera-to-world [R | t] poses as a KITTI file, atomically.
inline void write_kitti_poses(const std::string& path, const std::vector<Eigen::Matrix<double, 3, 4>>& poses) {
  write_file_atomic(path, format_kitti_poses(poses, path));
}

/// Same, from homogeneous 4x4 matrices (the last row is ignored).
inline void write_kitti_poses(const std::string& path, const std::vector<Eigen::Matrix4d>& poses) {
  std::vector<Eigen::Matrix<double, 3, 4>> top(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) top[i] = poses[i].topRows<3>();
  write_kitti_poses(path, top);
}

/// TUM text: `t tx ty tz qx qy qz qw`, the timestamp in `%.6f`, the rest in `%.8e`; the
/// quaternion sign is chosen with qw ≥ 0 so that the output is unique.
inline std::string format_tum_poses(const std::vector<Eigen::Matrix<double, 3, 4>>& poses,
                                    const std::vector<double>& timestamps,
                                    const std::string& path_for_errors = "poses") {
  if (poses.size() != timestamps.size())
    fail(path_for_errors, ": ", poses.size(), " poses but ", timestamps.size(), " timestamps");
  std::string out;
  for (size_t i = 0; i < poses.size(); ++i) {
    detail::check_finite_pose(poses[i], path_for_errors, i);
    if (!std::isfinite(timestamps[i])) fail(path_for_errors, ": timestamp ", i, " is not finite; nothing written");
    Eigen::Quaterniond q(Eigen::Matrix3d(poses[i].leftCols<3>()));
    q.normalize();
    if (q.w() < 0) q.coeffs() = -q.coeffs();
    char buf[40];
    std::snprintf(buf, sizeof buf, "%.6f", timestamps[i]);
    out += buf;
    const double vals[7] = {poses[i](0, 3), poses[i](1, 3), poses[i](2, 3), q.x(), q.y(), q.z(), q.w()};
    for (double v : vals) {
      out += ' ';
      detail::append_e8(out, v);
    }
    out += '\n';
  }
  return out;
}

/// Writes camera-to-world [R | t] poses with their timestamps (seconds) as a TUM file, atomically.
inline void write_tum_poses(const std::string& path, const std::vector<Eigen::Matrix<double, 3, 4>>& poses,
                            const std::vector<double>& timestamps) {
  write_file_atomic(path, format_tum_poses(poses, timestamps, path));
}

}  // namespace coprou
