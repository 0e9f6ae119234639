// eval/ and io/pose_file.hpp: the reference KITTI protocol against the reference tool's own
// outputs (data/kitti_odom/expected_values.csv and reference_segments/, every value read from
// those files, none typed in), hand-computable cases, pose-file errors, and the `coprou eval`
// binary itself.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include <nlohmann/json.hpp>

#include "coprou/eval/alignment.hpp"
#include "coprou/eval/kitti_metrics.hpp"
#include "coprou/eval/plot.hpp"
#include "coprou/eval/summary.hpp"
#include "coprou/io/pose_file.hpp"
#include "skip.hpp"

using namespace coprou;
using namespace coprou::eval;

namespace {

const std::string kData = std::string(COPROU_SHARED_DIR) + "/data/kitti_odom/";

/// Skips the calling test (exit 77) when the shared KITTI reference data is absent.
void require_data() { fixtures_skip::require(kData + "expected_values.csv"); }

/// A scratch folder per process (ctest runs the test cases of this file in parallel processes),
/// removed when the process ends.
struct ScratchDir {
  std::filesystem::path path;
  ScratchDir() {
    path = std::filesystem::path(COPROU_BINARY_DIR) / ("test_eval_tmp_" + std::to_string(::getpid()));
    std::filesystem::create_directories(path);
  }
  ~ScratchDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
};

std::string tmp_path(const std::string& name) {
  static ScratchDir dir;
  return (dir.path / name).string();
}

void write_text(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string item;
  std::stringstream ss(s);
  while (std::getline(ss, item, sep)) out.push_back(item);
  if (!s.empty() && s.back() == sep) out.push_back("");
  return out;
}

/// One row of expected_values.csv.
struct Expected {
  std::string file, align, paper_match;
  double ate, t_err, r_err, rpe_trans, rpe_rot;
  long segments;
  std::string paper[3];  // ATE, t_err, r_err as printed in the paper (two decimals), may be empty
};

std::vector<Expected> read_expected() {
  std::ifstream in(kData + "expected_values.csv");
  std::string line;
  std::getline(in, line);
  REQUIRE(line.rfind("file,align,ate_m,t_err_pct,r_err_deg_per_100m,rpe_trans_m,rpe_rot_deg,n_segments", 0) == 0);
  std::vector<Expected> rows;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const auto c = split(line, ',');
    REQUIRE(c.size() == 12);
    Expected e;
    e.file = c[0];
    e.align = c[1];
    e.ate = std::stod(c[2]);
    e.t_err = std::stod(c[3]);
    e.r_err = std::stod(c[4]);
    e.rpe_trans = std::stod(c[5]);
    e.rpe_rot = std::stod(c[6]);
    e.segments = std::stol(c[7]);
    for (int i = 0; i < 3; ++i) e.paper[i] = c[8 + i];
    e.paper_match = c[11];
    rows.push_back(e);
  }
  return rows;
}

std::string seq_of(const std::string& file) { return std::filesystem::path(file).stem().string(); }

/// Parsed files, shared between test cases (each is read once).
const PoseFile& cached(const std::string& path) {
  static std::map<std::string, PoseFile> cache;
  auto it = cache.find(path);
  if (it == cache.end()) it = cache.emplace(path, read_pose_file(path)).first;
  return it->second;
}

EvalResult eval_row(const std::string& file, Alignment align) {
  EvalOptions opt;
  opt.align = align;
  return evaluate(pair_trajectories(cached(kData + "gt_poses/" + seq_of(file) + ".txt"), cached(kData + file)), opt);
}

/// The reference tool's outputs agree among themselves to ~1e-11 relative (README); 1e-9 here.
void check_close(double got, double want, const std::string& what) {
  INFO(what << ": got " << got << ", reference " << want);
  if (want == 0)
    CHECK(got == 0);
  else
    CHECK(std::abs(got - want) <= 1e-9 * std::abs(want));
}

std::string two_decimals(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", v);
  return buf;
}

/// Runs a shell command, returns its exit status; stdout and stderr go to files.
int run_tool(const std::string& args, std::string* out, std::string* err) {
  const std::string o = tmp_path("stdout.txt"), e = tmp_path("stderr.txt");
  const std::string cmd = std::string("\"") + COPROU_BINARY_DIR + "/bin/coprou\" " + args + " >\"" + o + "\" 2>\"" + e + "\"";
  const int status = std::system(cmd.c_str());
  auto slurp = [](const std::string& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  };
  if (out) *out = slurp(o);
  if (err) *err = slurp(e);
  return status;
}

/// A straight drive along +z, one metre a frame, so d_i = i exactly.
std::vector<Eigen::Matrix4d> straight_line(size_t n) {
  std::vector<Eigen::Matrix4d> poses(n, Eigen::Matrix4d::Identity());
  for (size_t i = 0; i < n; ++i) poses[i](2, 3) = static_cast<double>(i);
  return poses;
}

TrajectoryPair full_pair(const std::vector<Eigen::Matrix4d>& gt, const std::vector<Eigen::Matrix4d>& pred) {
  TrajectoryPair p;
  p.gt = gt;
  p.pred = pred;
  for (size_t i = 0; i < pred.size(); ++i) p.pred_frames.push_back(i);
  return p;
}

Eigen::Matrix3d rot_y(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix(); }

}  // namespace

// ---------------------------------------------------------------------------------------------
// Reference data

TEST_CASE("every reference output in expected_values.csv is reproduced (every file, all five modes)", "[eval][reference]") {
  require_data();
  const auto rows = read_expected();
  REQUIRE(rows.size() >= 80);
  REQUIRE(rows.size() % 5 == 0);  // every file in all five modes
  for (const auto& e : rows) {
    const EvalResult r = eval_row(e.file, parse_alignment(e.align));
    const std::string tag = e.file + " --align " + e.align;
    check_close(r.ate, e.ate, tag + " ate");
    check_close(r.t_err, e.t_err, tag + " t_err");
    check_close(r.r_err, e.r_err, tag + " r_err");
    check_close(r.rpe_trans, e.rpe_trans, tag + " rpe_trans");
    check_close(r.rpe_rot, e.rpe_rot, tag + " rpe_rot");
    INFO(tag);
    CHECK(static_cast<long>(r.segments) == e.segments);
    CHECK(r.no_segments == (e.segments == 0));
  }
}

TEST_CASE("the paper's Table A1 values the csv marks are reproduced to the printed two decimals", "[eval][reference]") {
  require_data();
  size_t marked = 0, marked_7dof = 0;
  for (const auto& e : read_expected()) {
    if (e.paper_match.size() != 3) continue;
    const EvalResult r = eval_row(e.file, parse_alignment(e.align));
    const double got[3] = {r.ate, r.t_err, r.r_err};
    for (int i = 0; i < 3; ++i) {
      if (e.paper_match[i] != 'Y') continue;
      INFO(e.file << " --align " << e.align << " column " << i << ": " << got[i] << " vs paper " << e.paper[i]);
      CHECK(two_decimals(got[i]) == e.paper[i]);
      ++marked;
      if (e.align == "7dof") ++marked_7dof;
    }
  }
  // 12 rows with all three numbers at 7dof, SC-Depth 10 with two (README table).
  CHECK(marked_7dof == 12 * 3 + 2);
  CHECK(marked > marked_7dof);
}

TEST_CASE("13-column ORB-SLAM2 files: late start, rebasing on the first frame, lost start frames", "[eval][reference]") {
  require_data();
  const PoseFile& f = cached(kData + "published/ORB-SLAM2-without-LC/01.txt");
  CHECK(f.indexed);
  CHECK(f.frames.front() > 10);  // starts after frames 0 and 10, so both start frames are lost
  for (size_t i = 1; i < f.size(); ++i) REQUIRE(f.frames[i] == f.frames[i - 1] + 1);
  const EvalResult r = eval_row("published/ORB-SLAM2-without-LC/01.txt", Alignment::sim3_7dof);
  CHECK(r.frames == f.size());
  CHECK(r.rpe_pairs == f.size() - 1);
  for (const auto& s : r.segment_errors) CHECK(s.first_frame >= static_cast<size_t>(f.frames.front()));
  // Both are rebased on the first predicted frame, not on frame 0.
  CHECK((r.gt[static_cast<size_t>(f.frames.front())] - Eigen::Matrix4d::Identity()).norm() < 1e-12);
}

TEST_CASE("short prediction: no segment, zeros as the reference, but flagged", "[eval][reference]") {
  require_data();
  const EvalResult r = eval_row("derived/KPDepth-VO-first100/09.txt", Alignment::sim3_7dof);
  CHECK(r.no_segments);
  CHECK(r.segments == 0);
  CHECK(r.t_err == 0);
  CHECK(r.r_err == 0);
  CHECK(r.ate > 0);
  CHECK(r.covered_path_length < 100.0);
  const auto j = result_to_json(r);
  CHECK(j.at("no_segments").get<bool>());
  CHECK(segment_errors_svg(r, "short").find("no 100-800 m segment") != std::string::npos);
}

TEST_CASE("per-segment errors match the reference tool's errors/<seq>.txt", "[eval][reference]") {
  require_data();
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"KPDepth-VO_09_7dof.txt", "published/KPDepth-VO/09.txt"},
      {"ORB-SLAM2-with-LC_09_7dof.txt", "published/ORB-SLAM2-with-LC/09.txt"},
      {"ORB-SLAM2-without-LC-run1_01_7dof.txt", "published/ORB-SLAM2-without-LC-run1/01.txt"}};
  for (const auto& c : cases) {
    const EvalResult r = eval_row(c.second, Alignment::sim3_7dof);
    std::ifstream in(kData + "reference_segments/" + c.first);
    REQUIRE(in);
    std::vector<std::vector<double>> ref;
    std::string line;
    while (std::getline(in, line)) {
      std::istringstream ls(line);
      std::vector<double> v;
      double x;
      while (ls >> x) v.push_back(x);
      REQUIRE(v.size() == 5);
      ref.push_back(v);
    }
    INFO(c.first);
    REQUIRE(r.segment_errors.size() == ref.size());
    for (size_t i = 0; i < ref.size(); ++i) {
      const SegmentError& s = r.segment_errors[i];
      INFO("segment " << i);
      CHECK(static_cast<double>(s.first_frame) == ref[i][0]);
      CHECK(s.length == ref[i][3]);
      // Per-segment values are small differences of large poses: 1e-8 relative, plus an absolute
      // floor for rotations of a few micro-radians.
      CHECK(std::abs(s.r_err - ref[i][1]) <= 1e-8 * ref[i][1] + 1e-13);
      CHECK(std::abs(s.t_err - ref[i][2]) <= 1e-8 * ref[i][2] + 1e-13);
      CHECK(std::abs(s.speed - ref[i][4]) <= 1e-12 * ref[i][4]);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Hand-computable cases

TEST_CASE("pure translation error: a 1 % sideways drift", "[eval][unit]") {
  // GT drives 250 m along z; the prediction also moves 0.01 m sideways per metre, rotations
  // exact. A segment (f, L) ends at e = f + L + 1 (d_e > d_f + L strictly), so |t(E)| = 0.01 (L+1)
  // and the error is divided by the nominal L. Lengths 100 (f = 0..140: 15 segments) and 200
  // (f = 0..40: 5 segments) fit.
  const auto gt = straight_line(251);
  auto pred = gt;
  for (auto& P : pred) P(0, 3) = 0.01 * P(2, 3);
  EvalOptions opt;
  opt.align = Alignment::none;
  const EvalResult r = evaluate(full_pair(gt, pred), opt);
  REQUIRE(r.segments == 20);
  const double expected_t = 100.0 * (15 * 0.01 * 101.0 / 100.0 + 5 * 0.01 * 201.0 / 200.0) / 20.0;
  CHECK(r.t_err == Approx(expected_t).epsilon(1e-12));
  CHECK(r.r_err == 0);
  CHECK(r.rpe_trans == Approx(0.01).epsilon(1e-12));
  CHECK(r.rpe_rot == 0);
  double sq = 0;
  for (int i = 0; i <= 250; ++i) sq += 1e-4 * i * i;
  CHECK(r.ate == Approx(std::sqrt(sq / 251)).epsilon(1e-12));
  REQUIRE(r.per_length.size() == 8);
  CHECK(r.per_length[0].count == 15);
  CHECK(r.per_length[1].count == 5);
  CHECK(r.per_length[2].count == 0);
}

TEST_CASE("a scaled, rotated, shifted copy of the truth: 7dof removes it exactly", "[eval][unit]") {
  // A curving 3-D path with changing orientation, then P_i = [s R0 | t0] G_i (positions
  // scaled): monocular VO's arbitrary scale and frame.
  const size_t n = 1200;
  std::vector<Eigen::Matrix4d> gt(n, Eigen::Matrix4d::Identity());
  for (size_t i = 1; i < n; ++i) {
    const double a = 0.004 * i;
    gt[i].topLeftCorner<3, 3>() = rot_y(a) * Eigen::AngleAxisd(0.02 * std::sin(0.01 * i), Eigen::Vector3d::UnitX()).toRotationMatrix();
    gt[i].topRightCorner<3, 1>() = Eigen::Vector3d(120 * (1 - std::cos(a)), 2 * std::sin(0.02 * i), 120 * std::sin(a));
  }
  const double s = 0.37;
  const Eigen::Matrix3d R0 = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  const Eigen::Vector3d t0(5, -3, 11);
  std::vector<Eigen::Matrix4d> pred(n);
  for (size_t i = 0; i < n; ++i) {
    pred[i] = Eigen::Matrix4d::Identity();
    pred[i].topLeftCorner<3, 3>() = R0 * gt[i].topLeftCorner<3, 3>();
    pred[i].topRightCorner<3, 1>() = s * R0 * gt[i].topRightCorner<3, 1>() + t0;
  }
  EvalOptions opt;
  const EvalResult r = evaluate(full_pair(gt, pred), opt);
  CHECK(r.segments > 100);
  CHECK(r.ate < 1e-9);
  CHECK(r.t_err < 1e-9);
  CHECK(r.r_err < 1e-4);  // acos near 1 resolves ~1e-8 rad; /L and ×100·180/π
  CHECK(r.rpe_trans < 1e-9);
  CHECK(r.similarity.scale == Approx(1.0 / s).epsilon(1e-12));
  // scale_7dof fixes the scale too (same t_err); 6dof and none cannot.
  opt.align = Alignment::scale_7dof;
  CHECK(evaluate(full_pair(gt, pred), opt).t_err < 1e-9);
  // A rigid fit leaves Δp = s Δg, so |t(E)| = (1 − s)|g_e − g_f| (the chord, not L).
  opt.align = Alignment::se3_6dof;
  const EvalResult r6 = evaluate(full_pair(gt, pred), opt);
  double chord_sum = 0;
  for (const auto& seg : r6.segment_errors)
    chord_sum += (gt[seg.last_frame].topRightCorner<3, 1>() - gt[seg.first_frame].topRightCorner<3, 1>()).norm() / seg.length;
  CHECK(r6.t_err == Approx(100 * (1 - s) * chord_sum / r6.segments).epsilon(1e-9));
  opt.align = Alignment::none;
  CHECK(evaluate(full_pair(gt, pred), opt).t_err == Approx(r6.t_err).epsilon(1e-9));
}

TEST_CASE("one rotated segment: r_err is the angle over the nominal length", "[eval][unit]") {
  // 102 frames 1 m apart: exactly one segment (f = 0, L = 100, e = 101). The prediction's last
  // pose is turned by θ about y: E = [R_θᵀ | 0], so r_err = 100·(180/π)·θ/100, t_err = 0, and one
  // of the 101 frame pairs has rotation error θ.
  const double theta = 0.05;
  const auto gt = straight_line(102);
  auto pred = gt;
  pred.back().topLeftCorner<3, 3>() = rot_y(theta);
  for (Alignment a : {Alignment::none, Alignment::sim3_7dof}) {
    EvalOptions opt;
    opt.align = a;
    const EvalResult r = evaluate(full_pair(gt, pred), opt);
    INFO(alignment_name(a));
    REQUIRE(r.segments == 1);
    CHECK(r.segment_errors[0].last_frame == 101);
    CHECK(r.r_err == Approx(theta * 180.0 / kPi).epsilon(1e-9));
    CHECK(r.t_err == Approx(0.0).margin(1e-9));
    CHECK(r.rpe_rot == Approx(theta * 180.0 / kPi / 101.0).epsilon(1e-9));
    CHECK(r.rpe_trans == Approx(0.0).margin(1e-9));
  }
}

TEST_CASE("partial predictions: start frames count in GT frames, missing ends drop segments", "[eval][unit]") {
  // 13-column prediction of frames 5..200 of a 251 m line: f = 0 is not predicted; f = 10..140
  // would need e = f + 101 ≤ 200, so f ≤ 90 (9 segments at 100 m), and 200 m needs e ≤ 200 too.
  const auto gt = straight_line(251);
  std::string text;
  for (int k = 5; k <= 200; ++k) text += std::to_string(k) + " 1 0 0 0 0 1 0 0 0 0 1 " + std::to_string(k) + "\n";
  write_text(tmp_path("partial.txt"), text);
  const PoseFile pred = read_kitti_poses(tmp_path("partial.txt"));
  PoseFile g;
  g.path = "line";
  g.poses = gt;
  for (size_t i = 0; i < gt.size(); ++i) g.frames.push_back(static_cast<long long>(i));
  g.lines = std::vector<int>(gt.size(), 0);
  const EvalResult r = evaluate(pair_trajectories(g, pred));
  CHECK(r.segments == 9);
  for (const auto& s : r.segment_errors) CHECK(s.first_frame >= 10);
  CHECK(r.ate < 1e-9);
  CHECK(r.frames == 196);
}

TEST_CASE("Umeyama: recovers a similarity, and never a reflection", "[eval][unit]") {
  Eigen::Matrix3Xd p(3, 50);
  for (int i = 0; i < 50; ++i) p.col(i) = Eigen::Vector3d(std::sin(i), std::cos(1.3 * i), 0.1 * i);
  const Eigen::Matrix3d R = Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.2, -1, 0.4).normalized()).toRotationMatrix();
  const Eigen::Matrix3Xd g = ((2.5 * R * p).colwise() + Eigen::Vector3d(1, 2, 3)).eval();
  const Similarity sim = umeyama_similarity(p, g, true);
  CHECK(sim.scale == Approx(2.5).epsilon(1e-12));
  CHECK((sim.R - R).norm() < 1e-12);
  CHECK((sim.t - Eigen::Vector3d(1, 2, 3)).norm() < 1e-11);
  // A mirrored target: the best orthogonal map is a reflection; the fix returns a rotation.
  Eigen::Matrix3Xd mirrored = p;
  mirrored.row(0) *= -1;
  const Similarity m = umeyama_similarity(p, mirrored, true);
  CHECK(m.R.determinant() == Approx(1.0).epsilon(1e-12));
  CHECK_THROWS_WITH(umeyama_similarity(Eigen::Matrix3Xd::Zero(3, 4), g.leftCols(4), true), Catch::Contains("identical"));
}

TEST_CASE("mean and median over sequences", "[eval][unit]") {
  std::vector<EvalResult> rs(3);
  const double ate[3] = {1, 2, 9};
  for (int i = 0; i < 3; ++i) {
    rs[i].ate = ate[i];
    rs[i].t_err = ate[i] * 10;
    rs[i].segments = 5;
    rs[i].no_segments = false;
  }
  rs[2].no_segments = true;  // excluded from t_err / r_err statistics, not from ATE
  rs[2].t_err = 0;
  const SequenceStats mean = sequence_stats(rs, false), median = sequence_stats(rs, true);
  CHECK(mean.ate == Approx(4.0));
  CHECK(median.ate == 2.0);
  CHECK(mean.t_err == Approx(15.0));
  CHECK(median.t_err == Approx(15.0));
  CHECK(mean.sequences_with_segments == 2);
  const auto j = multi_to_json({"a", "b", "c"}, rs);
  CHECK(j.at("sequences").size() == 3);
  CHECK(j.at("median").at("ate").get<double>() == 2.0);
}

// ---------------------------------------------------------------------------------------------
// Pose files

TEST_CASE("pose files: KITTI and TUM writers round-trip through the readers", "[pose_file]") {
  std::vector<Eigen::Matrix<double, 3, 4>> poses;
  std::vector<double> times;
  for (int i = 0; i < 20; ++i) {
    Eigen::Matrix<double, 3, 4> P;
    P.leftCols<3>() = Eigen::AngleAxisd(0.1 * i, Eigen::Vector3d(1, 1, 0.3).normalized()).toRotationMatrix();
    P.col(3) = Eigen::Vector3d(0.5 * i, -0.01 * i * i, 3.0 * i);
    poses.push_back(P);
    times.push_back(0.1 * i + 1e-3);
  }
  write_kitti_poses(tmp_path("rt.txt"), poses);
  const std::string text = read_file_text(tmp_path("rt.txt"));
  CHECK(text.find("  ") == std::string::npos);   // single spaces (the reference loader's rule)
  CHECK(text.find(" \n") == std::string::npos);  // no trailing space
  const PoseFile k = read_kitti_poses(tmp_path("rt.txt"));
  REQUIRE(k.size() == 20);
  CHECK_FALSE(k.indexed);
  write_tum_poses(tmp_path("rt.tum"), poses, times);
  const PoseFile t = read_pose_file(tmp_path("rt.tum"));
  REQUIRE(t.format == PoseFormat::tum);
  REQUIRE(t.size() == 20);
  for (int i = 0; i < 20; ++i) {
    CHECK((k.poses[i].topRows<3>() - poses[i]).cwiseAbs().maxCoeff() <= 1e-8 * (1 + poses[i].cwiseAbs().maxCoeff()));
    CHECK((t.poses[i].topRows<3>() - poses[i]).cwiseAbs().maxCoeff() <= 1e-7 * (1 + poses[i].cwiseAbs().maxCoeff()));
    CHECK(t.timestamps[i] == Approx(times[i]).margin(1e-6));
  }
  // TUM against KITTI by timestamp, and TUM against TUM, give the same metrics as frame indices.
  PairingOptions with_times;
  with_times.pred_times = times;
  const TrajectoryPair by_time = pair_trajectories(t, k, with_times);
  for (size_t j = 0; j < by_time.pred_frames.size(); ++j) CHECK(by_time.pred_frames[j] == j);
  CHECK(evaluate(pair_trajectories(t, t)).ate < 1e-12);
  CHECK_THROWS_WITH(pair_trajectories(k, t), Catch::Contains("--gt-times"));
  CHECK_THROWS_WITH(write_tum_poses(tmp_path("x.tum"), poses, {1.0}), Catch::Contains("20 poses but 1 timestamps"));
  poses[3](1, 1) = std::nan("");
  CHECK_THROWS_WITH(write_kitti_poses(tmp_path("nan.txt"), poses), Catch::Contains("pose 3 is not finite"));
  CHECK_FALSE(std::filesystem::exists(tmp_path("nan.txt")));  // nothing partial left behind
}

TEST_CASE("pose files: malformed input gives one line naming file and line", "[pose_file][errors]") {
  const std::string id = "1 0 0 0 0 1 0 0 0 0 1 0\n";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {id + "1 0 0 0 0 1 0 0 0 0 1\n", "bad.txt:2: expected 12 numbers (or 13 with a leading frame index), got 11"},
      {id + id + "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n", "bad.txt:3: expected 12 numbers"},
      {id + "1 0 0 0 0 1 0 0 0 0 1 nan\n", "bad.txt:2: non-finite value 'nan'"},
      {"1 0 0 0 0 1 0 0 0 0 1 inf\n", "bad.txt:1: non-finite value 'inf'"},
      {id + "1 0 0 x 0 1 0 0 0 0 1 0\n", "bad.txt:2: 'x' is not a number"},
      {"1 0 0 1,5 0 1 0 0 0 0 1 0\n", "bad.txt:1: '1,5' is not a number"},
      {"", "bad.txt: empty file"},
      {"\n  \n", "bad.txt: empty file"},
      {id + "\n" + id, "bad.txt:2: blank line inside the pose data"},
      {"0 " + id + id, "bad.txt:2: 12 columns, but the first line has 13"},
      {"3 " + id + "2 " + id, "bad.txt:2: frame index 2 does not increase"},
      {"1.5 " + id, "bad.txt:1: frame index '1.5' is not a non-negative integer"},
  };
  for (const auto& c : cases) {
    write_text(tmp_path("bad.txt"), c.first);
    INFO("file text: " << c.first);
    CHECK_THROWS_WITH(read_pose_file(tmp_path("bad.txt")), Catch::Contains(c.second));
  }
  // Comments, tabs, several spaces, CRLF, trailing blank lines are fine (the reference would stop).
  write_text(tmp_path("ok.txt"), "# a comment\n1\t0 0  0 0 1 0 0 0 0 1 0\r\n" + id + "\n\n");
  CHECK(read_kitti_poses(tmp_path("ok.txt")).size() == 2);
  write_text(tmp_path("bad.tum"), "# t x y z qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0\n");
  CHECK_THROWS_WITH(read_tum_poses(tmp_path("bad.tum")), Catch::Contains("bad.tum:3: expected 8 numbers"));
  write_text(tmp_path("bad.tum"), "0.0 0 0 0 0 0 0 1\n0.0 0 0 0 0 0 0 1\n");
  CHECK_THROWS_WITH(read_tum_poses(tmp_path("bad.tum")), Catch::Contains("bad.tum:2: timestamp"));
  write_text(tmp_path("bad.tum"), "0.0 0 0 0 0 0 0 0\n");
  CHECK_THROWS_WITH(read_tum_poses(tmp_path("bad.tum")), Catch::Contains("bad.tum:1: zero quaternion"));
  write_text(tmp_path("gt_gap.txt"), "0 " + id + "2 " + id);
  CHECK_THROWS_WITH(evaluate_files(tmp_path("gt_gap.txt"), tmp_path("gt_gap.txt")),
                    Catch::Contains("gt_gap.txt:2: the ground truth skips from frame 0 to 2"));
  // A predicted frame the ground truth does not have.
  write_text(tmp_path("gt3.txt"), id + id + id);
  write_text(tmp_path("pred13.txt"), "0 " + id + "7 " + id);
  CHECK_THROWS_WITH(evaluate_files(tmp_path("gt3.txt"), tmp_path("pred13.txt")),
                    Catch::Contains("pred13.txt:2: frame 7 is not in the ground truth"));
}

// ---------------------------------------------------------------------------------------------
// The binary

TEST_CASE("coprou eval --json reproduces Table A1 from the command line", "[eval][cli]") {
  require_data();
  std::map<std::string, const Expected*> want;
  const auto rows = read_expected();
  for (const auto& e : rows)
    if (e.align == "7dof") want[e.file] = &e;
  for (const std::string method :
       {"KPDepth-VO", "SC-Depth", "SfMLearner", "ORB-SLAM2-without-LC", "ORB-SLAM2-with-LC"}) {
    std::string gts, preds;
    for (const std::string seq : {"01", "09", "10"}) {
      gts += (gts.empty() ? "" : ",") + kData + "gt_poses/" + seq + ".txt";
      preds += (preds.empty() ? "" : ",") + kData + "published/" + method + "/" + seq + ".txt";
    }
    std::string out, err;
    REQUIRE(run_tool("eval --json --gt " + gts + " --pred " + preds, &out, &err) == 0);
    INFO(method << "\n" << err);
    const auto j = nlohmann::json::parse(out);
    std::vector<double> ates;
    for (const std::string seq : {"01", "09", "10"}) {
      const Expected& e = *want.at("published/" + method + "/" + seq + ".txt");
      const auto& s = j.at("sequences").at(seq);
      const std::string tag = method + " " + seq;
      check_close(s.at("ate").get<double>(), e.ate, tag + " ate");
      check_close(s.at("t_err").get<double>(), e.t_err, tag + " t_err");
      check_close(s.at("r_err").get<double>(), e.r_err, tag + " r_err");
      check_close(s.at("rpe_trans").get<double>(), e.rpe_trans, tag + " rpe_trans");
      check_close(s.at("rpe_rot").get<double>(), e.rpe_rot, tag + " rpe_rot");
      CHECK(s.at("segments").get<long>() == e.segments);
      const double got[3] = {s.at("ate").get<double>(), s.at("t_err").get<double>(), s.at("r_err").get<double>()};
      for (int i = 0; i < 3; ++i)
        if (e.paper_match.size() == 3 && e.paper_match[i] == 'Y') CHECK(two_decimals(got[i]) == e.paper[i]);
      ates.push_back(e.ate);
    }
    check_close(j.at("mean").at("ate").get<double>(), (ates[0] + ates[1] + ates[2]) / 3, method + " mean ate");
    std::sort(ates.begin(), ates.end());
    check_close(j.at("median").at("ate").get<double>(), ates[1], method + " median ate");
  }
}

TEST_CASE("coprou eval --gt-dir/--pred-dir: sequences, mean and median, no-segment runs left out of t_err", "[eval][cli]") {
  require_data();
  namespace fs = std::filesystem;
  const fs::path gt_dir = tmp_path("gt_dir"), pred_dir = tmp_path("pred_dir");
  fs::create_directories(gt_dir);
  fs::create_directories(pred_dir);
  for (const char* seq : {"09.txt", "10.txt"}) fs::copy_file(kData + "gt_poses/" + seq, gt_dir / seq, fs::copy_options::overwrite_existing);
  fs::copy_file(kData + "published/KPDepth-VO/10.txt", pred_dir / "10.txt", fs::copy_options::overwrite_existing);
  fs::copy_file(kData + "derived/KPDepth-VO-first100/09.txt", pred_dir / "09.txt", fs::copy_options::overwrite_existing);
  std::string out, err;
  REQUIRE(run_tool("eval --json --gt-dir " + gt_dir.string() + " --pred-dir " + pred_dir.string() + " --plot " +
                       tmp_path("plots"), &out, &err) == 0);
  const auto j = nlohmann::json::parse(out);
  REQUIRE(j.at("sequences").size() == 2);
  const Expected *e09 = nullptr, *e10 = nullptr;
  const auto rows = read_expected();
  for (const auto& e : rows) {
    if (e.align != "7dof") continue;
    if (e.file == "derived/KPDepth-VO-first100/09.txt") e09 = &e;
    if (e.file == "published/KPDepth-VO/10.txt") e10 = &e;
  }
  REQUIRE((e09 && e10));
  CHECK(j.at("sequences").at("09").at("no_segments").get<bool>());
  check_close(j.at("sequences").at("10").at("t_err").get<double>(), e10->t_err, "10 t_err");
  check_close(j.at("mean").at("t_err").get<double>(), e10->t_err, "mean t_err (09 has no segments)");
  check_close(j.at("mean").at("ate").get<double>(), 0.5 * (e09->ate + e10->ate), "mean ate");
  check_close(j.at("median").at("ate").get<double>(), 0.5 * (e09->ate + e10->ate), "median ate (two values)");
  CHECK(j.at("mean").at("sequences_with_segments").get<int>() == 1);
  CHECK(fs::exists(tmp_path("plots/10.svg")));
  CHECK(fs::exists(tmp_path("plots/09_segments.svg")));
  fs::remove(gt_dir / "10.txt");
  CHECK(run_tool("eval --gt-dir " + gt_dir.string() + " --pred-dir " + pred_dir.string(), &out, &err) != 0);
  CHECK(err.find("no ground truth") != std::string::npos);
}

TEST_CASE("coprou eval: one pair, the short case, plots, and errors", "[eval][cli]") {
  require_data();
  std::string out, err;
  const std::string gt09 = kData + "gt_poses/09.txt";
  REQUIRE(run_tool("eval --json --gt " + gt09 + " --pred " + kData + "derived/KPDepth-VO-first100/09.txt", &out, &err) == 0);
  const auto j = nlohmann::json::parse(out);
  for (const char* key : {"ate", "t_err", "r_err", "rpe_trans", "rpe_rot", "segments"}) CHECK(j.contains(key));
  CHECK(j.at("no_segments").get<bool>());
  CHECK(j.at("t_err").get<double>() == 0);
  CHECK(err.find("coprou: warning:") != std::string::npos);
  for (const auto& e : read_expected())
    if (e.file == "derived/KPDepth-VO-first100/09.txt" && e.align == "7dof") check_close(j.at("ate").get<double>(), e.ate, "short ate");

  const std::string svg = tmp_path("plot.svg"), seg = tmp_path("plot_segments.svg");
  std::filesystem::remove(svg);
  std::filesystem::remove(seg);
  REQUIRE(run_tool("eval --gt " + gt09 + " --pred " + kData + "published/KPDepth-VO/09.txt --align scale --plot " + svg, &out, &err) == 0);
  CHECK(out.find("1591") != std::string::npos);  // the human table lists the frames
  CHECK(read_file_text(svg).rfind("<svg", 0) == 0);
  CHECK(read_file_text(seg).find("<polyline") != std::string::npos);

  write_text(tmp_path("cli_bad.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 oops\n");
  CHECK(run_tool("eval --gt " + gt09 + " --pred " + tmp_path("cli_bad.txt"), &out, &err) != 0);
  CHECK(err.rfind("coprou: error: ", 0) == 0);
  CHECK(err.find("cli_bad.txt:2: 'oops' is not a number") != std::string::npos);
  CHECK(std::count(err.begin(), err.end(), '\n') == 1);
  CHECK(run_tool("eval --gt " + gt09 + " --pred " + gt09 + " --align 8dof", &out, &err) != 0);
  CHECK(err.find("unknown alignment") != std::string::npos);
}
