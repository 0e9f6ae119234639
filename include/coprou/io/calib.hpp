// KITTI odometry `calib.txt` (SPEC §5): lines `P0:` … `P3:` with the 12 numbers of a 3×4
// projection matrix, row-major; other lines (`Tr:`, blank lines) are ignored. K of camera c is
// the left 3×3 of P_c. Every error is one line naming the file and, where there is one, the line.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/pose_file.hpp"

namespace coprou {

struct KittiCalib {
  std::array<Eigen::Matrix<double, 3, 4>, 4> P;  ///< P0..P3 (zero where absent)
  std::array<bool, 4> present{};                 ///< whether the file has a `Pc:` line
  std::array<int, 4> line{};                     ///< 1-based line of each `Pc:`, for messages
};

/// Parses P0..P3 from the text of the file `path` (which starts every message). A `Pc:` line must
/// hold exactly 12 finite numbers and appear at most once.
inline KittiCalib parse_kitti_calib(const std::string& text, const std::string& path) {
  KittiCalib calib;
  for (auto& P : calib.P) P.setZero();
  int line_no = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) nl = text.size();
    const std::vector<std::string> tokens = detail::split_blanks(text.substr(pos, nl - pos));
    pos = nl + 1;
    ++line_no;
    if (tokens.empty()) continue;
    const std::string& key = tokens[0];
    if (key.size() != 3 || key[0] != 'P' || key[1] < '0' || key[1] > '3' || key[2] != ':') continue;
    const int c = key[1] - '0';
    if (calib.present[static_cast<size_t>(c)])
      fail(path, ":", line_no, ": P", c, " appears twice (first on line ", calib.line[static_cast<size_t>(c)], ")");
    if (tokens.size() != 13) fail(path, ":", line_no, ": P", c, ": expected 12 numbers, got ", tokens.size() - 1);
    for (int i = 0; i < 12; ++i)
      calib.P[static_cast<size_t>(c)](i / 4, i % 4) =
          detail::parse_pose_number(tokens[static_cast<size_t>(i) + 1], path, line_no);
    calib.present[static_cast<size_t>(c)] = true;
    calib.line[static_cast<size_t>(c)] = line_no;
  }
  return calib;
}

inline KittiCalib read_kitti_calib(const std::string& path) { return parse_kitti_calib(read_file_text(path), path); }

/// K of `camera` (0..3): the left 3×3 of P_camera. It must be a pinhole matrix: fx, fy > 0 and
/// last row (0, 0, 1). `path_for_errors` names the file in messages.
inline Eigen::Matrix3d camera_intrinsics(const KittiCalib& calib, int camera, const std::string& path_for_errors) {
  check(camera >= 0 && camera <= 3, path_for_errors, ": camera ", camera, " does not exist (KITTI has P0..P3)");
  const size_t c = static_cast<size_t>(camera);
  if (!calib.present[c]) fail(path_for_errors, ": no 'P", camera, ":' line (the intrinsics of camera ", camera, ")");
  const Eigen::Matrix3d K = calib.P[c].leftCols<3>();
  if (!(K(0, 0) > 0 && K(1, 1) > 0))
    fail(path_for_errors, ":", calib.line[c], ": P", camera, ": focal lengths must be positive (fx = ", K(0, 0),
         ", fy = ", K(1, 1), ")");
  if (K(2, 0) != 0 || K(2, 1) != 0 || K(2, 2) != 1)
    fail(path_for_errors, ":", calib.line[c], ": P", camera, ": the third row must start with 0 0 1 (got ", K(2, 0), " ",
         K(2, 1), " ", K(2, 2), ")");
  return K;
}

}  // namespace coprou
