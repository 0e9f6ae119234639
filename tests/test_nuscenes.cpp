// nuScenes: the official splits, a synthetic dataset in the official schema (coprou synth
// --layout nuscenes) imported by coprou nuscenes-import into the KITTI layout (poses, intrinsics,
// timestamps reproduced, the night scene left out, splits), malformed tables, and the frame
// interval of coprou vo and coprou eval.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_run.hpp"
#include "coprou/io/calib.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/nuscenes_import.hpp"
#include "coprou/io/nuscenes_splits.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/synth/nuscenes_fixture.hpp"
#include "coprou/train/config.hpp"
#include "skip.hpp"

namespace fs = std::filesystem;
using namespace coprou;

namespace {

// The fixture of every test here: 4 scenes of 20 frames at 160x90, the last one at night.
synth::NuscenesFixtureOptions fixture_options(const std::string& out) {
  synth::NuscenesFixtureOptions o;
  o.out = out;
  o.seed = 3;
  return o;
}

const std::string& fixture_root() {
  static const std::string root = [] {
    const std::string dir = cli_test::scratch("test_nuscenes", "fixture");
    const auto r = cli_test::run("synth --layout nuscenes --seed 3 --out '" + dir + "/nus'", dir);
    if (r.status != 0) throw std::runtime_error("coprou synth --layout nuscenes failed: " + r.err);
    return dir + "/nus";
  }();
  return root;
}

std::vector<std::string> lines_of(const std::string& s) {
  std::vector<std::string> out;
  size_t pos = 0;
  while (pos < s.size()) {
    size_t nl = s.find('\n', pos);
    if (nl == std::string::npos) nl = s.size();
    out.push_back(s.substr(pos, nl - pos));
    pos = nl + 1;
  }
  return out;
}

// "NN scene-name" of each line of --list.
std::vector<std::string> listed(const cli_test::Run& r) {
  std::vector<std::string> out;
  for (const auto& l : lines_of(r.out)) out.push_back(l.substr(0, l.find(' ', l.find(' ') + 1)));
  return out;
}

std::vector<std::string> error_lines(const std::string& err) {
  std::vector<std::string> out;
  for (const auto& l : lines_of(err))
    if (l.rfind("coprou: error: ", 0) == 0) out.push_back(l);
  return out;
}

nlohmann::json read_json(const std::string& path) { return nlohmann::json::parse(cli_test::slurp(path)); }
void write_json(const std::string& path, const nlohmann::json& j) { write_file_atomic(path, j.dump(1)); }

}  // namespace

TEST_CASE("nuscenes splits: the official lists and the paper's cut of the day-time val scenes", "[nuscenes]") {
  const auto train = nuscenes::official_split("train"), val = nuscenes::official_split("val"),
             test = nuscenes::official_split("test");
  CHECK(train.size() == 700);
  CHECK(val.size() == 150);
  CHECK(test.size() == 150);
  std::set<std::string> all(train.begin(), train.end());
  all.insert(val.begin(), val.end());
  all.insert(test.begin(), test.end());
  CHECK(all.size() == 1000);
  CHECK(train.front() == "scene-0001");
  CHECK(val.front() == "scene-0003");
  CHECK(val.back() == "scene-1073");
  CHECK(test.back() == "scene-1043");
  CHECK(std::is_sorted(val.begin(), val.end()));
  const std::vector<std::string> day(val.begin(), val.begin() + 135);  // the shape of the real case
  const auto pv = nuscenes::paper_split(day, false), pt = nuscenes::paper_split(day, true);
  CHECK(pv.size() == 70);
  CHECK(pt.size() == 65);
  CHECK(pv.back() == day[69]);
  CHECK(pt.front() == day[70]);
  CHECK_THROWS_WITH(nuscenes::official_split("mini"), Catch::Matchers::Contains("not an official split"));
}

TEST_CASE("nuscenes fixture: nuscenes-import reproduces poses, intrinsics and timestamps and leaves the night scene out",
          "[nuscenes][cli]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "roundtrip");
  const std::string out = dir + "/kitti";
  const auto r = cli_test::run("nuscenes-import --dataroot '" + fixture_root() + "' --width 208 --height 128 --out '" + out + "'", dir);
  INFO(r.err);
  REQUIRE(r.status == 0);
  CHECK(r.err.find("left out 1 night scene(s)") != std::string::npos);
  const auto scenes = synth::nuscenes_fixture_scenes(fixture_options(fixture_root()));  // computes, writes nothing
  REQUIRE(scenes.size() == 4);
  REQUIRE(scenes[3].night);
  const nlohmann::json meta = read_json(out + "/scenes.json");
  REQUIRE(meta["sequences"].size() == 3);
  CHECK(!fs::exists(out + "/sequences/03"));
  for (int k = 0; k < 3; ++k) {
    const synth::FixtureScene& s = scenes[static_cast<size_t>(k)];
    const std::string nn = "0" + std::to_string(k), seq = out + "/sequences/" + nn;
    INFO("sequence " << nn << " " << s.name);
    const auto& m = meta["sequences"][nn];
    CHECK(m["scene"] == s.name);
    CHECK(m["frames"] == s.imported_frames);
    CHECK(m["location"] == (k % 2 ? "boston-seaport" : "singapore-onenorth"));
    CHECK(s.imported_frames == 19);  // the trailing sweep after the last sample is dropped

    // poses: G_t = C_0^-1 C_t of the synthetic camera, to 1e-9; G_0 exactly I
    const PoseFile poses = read_kitti_poses(out + "/poses/" + nn + ".txt");
    REQUIRE(poses.size() == static_cast<size_t>(s.imported_frames));
    const Eigen::Matrix4d C0_inv = s.camera_to_world[0].inverse();
    double worst = 0;
    for (size_t t = 0; t < poses.size(); ++t)
      worst = std::max(worst, (poses.poses[t] - C0_inv * s.camera_to_world[t]).cwiseAbs().maxCoeff());
    CHECK(worst < 1e-9);
    CHECK(poses.poses[0] == Eigen::Matrix4d::Identity());
    const double travelled = poses.poses.back().topRightCorner<3, 1>().norm();
    CHECK(travelled > 3.0);  // the camera moves (about 0.4 to 0.9 m a frame)

    // intrinsics: camera_intrinsic scaled row-wise to 208x128, exactly
    const Eigen::Matrix3d K = camera_intrinsics(read_kitti_calib(seq + "/calib.txt"), 2, seq + "/calib.txt");
    CHECK(K == nuscenes::scaled_intrinsics(s.K, 160, 90, 208, 128));
    CHECK(K(0, 0) == s.K(0, 0) * (208.0 / 160.0));

    // timestamps: microseconds since the first frame / 1e6, exactly
    const std::vector<double> times = read_timestamps(seq + "/times.txt");
    REQUIRE(times.size() == static_cast<size_t>(s.imported_frames));
    for (size_t t = 0; t < times.size(); ++t)
      CHECK(times[t] == static_cast<double>(s.timestamps[t] - s.timestamps[0]) / 1e6);

    // images: the decoded JPEG resized to 208x128, losslessly in PNG
    const Image8 png = read_image(seq + "/image_2/000006.png");
    CHECK(png.width == 208);
    CHECK(png.height == 128);
    if (k == 0) {
      const std::string jpg = fixture_root() + "/samples/CAM_FRONT/n015-2018-07-24-11-22-45+0800-synth0__CAM_FRONT__" +
                              std::to_string(s.timestamps[6]) + ".jpg";
      CHECK(png.pixels == resize_image_bilinear(read_image(jpg), 208, 128).pixels);
    }
  }

  // the same inputs give the same bytes
  const std::string again = dir + "/again";
  REQUIRE(cli_test::run("nuscenes-import --dataroot '" + fixture_root() + "' --width 208 --height 128 --split scene-0003 --out '" +
                            again + "'",
                        dir)
              .status == 0);
  CHECK(cli_test::slurp(again + "/poses/00.txt") == cli_test::slurp(out + "/poses/01.txt"));
  CHECK(cli_test::slurp(again + "/sequences/00/image_2/000011.png") == cli_test::slurp(out + "/sequences/01/image_2/000011.png"));
  // an existing --out is refused
  const auto exists = cli_test::run("nuscenes-import --dataroot '" + fixture_root() + "' --out '" + again + "'", dir);
  CHECK(exists.status == 1);
  CHECK(error_lines(exists.err).size() == 1);
  CHECK(exists.err.find("already exists") != std::string::npos);
}

TEST_CASE("nuscenes-import --split and --split-file select the right scenes", "[nuscenes][cli]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "split");
  auto list = [&](const std::string& opts) {
    return cli_test::run("nuscenes-import --list --dataroot '" + fixture_root() + "' " + opts, dir);
  };
  using V = std::vector<std::string>;
  CHECK(listed(list("")) == V{"00 scene-0001", "01 scene-0003", "02 scene-0002"});
  CHECK(listed(list("--split train")) == V{"00 scene-0001", "01 scene-0002"});
  const auto val = list("--split val");
  CHECK(listed(val) == V{"00 scene-0003"});  // scene-0012 is the night scene
  CHECK(val.err.find("148 of the 150 scenes of 'val' are not in v1.0-trainval") != std::string::npos);
  CHECK(listed(list("--split val --keep-night")) == V{"00 scene-0003", "01 scene-0012"});
  CHECK(listed(list("--split scene-0002,scene-0001")) == V{"00 scene-0002", "01 scene-0001"});
  CHECK(listed(list("--split train+paper-val")) == V{"00 scene-0001", "01 scene-0002", "02 scene-0003"});
  CHECK(lines_of(list("").out)[0] == "00 scene-0001 19 Synthetic street, parked cars, day");
  write_file_atomic(dir + "/names.txt", "# my scenes\nscene-0003\n  scene-0001  \n");
  CHECK(listed(list("--split-file '" + dir + "/names.txt'")) == V{"00 scene-0003", "01 scene-0001"});

  const auto none = list("--split paper-test");  // the one day-time val scene is paper-val's
  CHECK(none.status == 1);
  CHECK(error_lines(none.err) == V{"coprou: error: nuscenes-import: no scenes selected"});
  const auto unknown = list("--split scene-0001,scene-9999");
  CHECK(error_lines(unknown.err) ==
        V{"coprou: error: " + fixture_root() + "/v1.0-trainval/scene.json: no scene named 'scene-9999' (from --split scene-0001,scene-9999)"});
  const auto twice = list("--split train+scene-0001");
  CHECK(error_lines(twice.err) == V{"coprou: error: nuscenes-import: scene 'scene-0001' is selected twice"});
  CHECK(error_lines(list("--split train++val").err).size() == 1);
  const auto version = list("--version v1.0-mini");
  CHECK(error_lines(version.err) ==
        V{"coprou: error: " + fixture_root() + "/v1.0-mini: no such folder (the tables of version 'v1.0-mini' under the dataroot)"});
}

TEST_CASE("nuscenes-import: malformed tables fail with one line naming the file and the token", "[nuscenes][cli][errors]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "malformed");
  const std::string src = fixture_root() + "/v1.0-trainval";
  const nlohmann::json data = read_json(src + "/sample_data.json"), ego = read_json(src + "/ego_pose.json"),
                       scene = read_json(src + "/scene.json");
  // scene 0's camera frames, in time order, by index in sample_data.json
  std::vector<size_t> cam;
  for (size_t i = 0; i < data.size(); ++i)
    if (data[i]["filename"].get<std::string>().find("synth0__CAM_FRONT") != std::string::npos) cam.push_back(i);
  std::sort(cam.begin(), cam.end(), [&](size_t a, size_t b) { return data[a]["timestamp"] < data[b]["timestamp"]; });
  REQUIRE(cam.size() == 20);
  auto tok = [&](int t) { return data[cam[static_cast<size_t>(t)]]["token"].get<std::string>(); };

  int case_no = 0;
  // Copies the tables into a fresh dataroot (images linked), lets `edit` change them, runs the import.
  auto run_with = [&](const std::function<void(const std::string&)>& edit) {
    const std::string root = dir + "/case" + std::to_string(case_no++);
    fs::create_directories(root + "/v1.0-trainval");
    for (const auto& e : fs::directory_iterator(src)) fs::copy_file(e.path(), root + "/v1.0-trainval/" + e.path().filename().string());
    fs::create_directory_symlink(fixture_root() + "/samples", root + "/samples");
    fs::create_directory_symlink(fixture_root() + "/sweeps", root + "/sweeps");
    edit(root + "/v1.0-trainval/");
    const auto r = cli_test::run("nuscenes-import --dataroot '" + root + "' --width 32 --height 32 --out '" + root + "/out'", dir);
    CHECK(r.status == 1);
    CHECK(!fs::exists(root + "/out"));
    const auto errors = error_lines(r.err);
    REQUIRE(errors.size() == 1);
    return errors[0];
  };
  auto edit_data = [&](const std::function<void(nlohmann::json&)>& change) {
    return [&, change](const std::string& tables) {
      nlohmann::json d = data;
      change(d);
      write_json(tables + "sample_data.json", d);
    };
  };
  using Catch::Matchers::Contains;

  CHECK_THAT(run_with([](const std::string& t) { fs::remove(t + "log.json"); }),
             Contains("/v1.0-trainval/log.json: missing table"));
  CHECK_THAT(run_with([](const std::string& t) { write_file_atomic(t + "scene.json", "[{\"token\": "); }),
             Contains("scene.json: not valid JSON"));
  CHECK_THAT(run_with([&](const std::string& t) {
               nlohmann::json s = scene;
               s[1].erase("name");
               write_json(t + "scene.json", s);
             }),
             Contains("scene.json: token '" + scene[1]["token"].get<std::string>() + "': key 'name' is missing"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[4]].erase("timestamp"); })),
             Contains("sample_data.json: token '" + tok(4) + "': key 'timestamp' is missing"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[5]]["ego_pose_token"] = "f00d"; })),
             Contains("sample_data.json: token '" + tok(5) + "': ego_pose_token 'f00d' is not in ego_pose.json"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[0]]["calibrated_sensor_token"] = "c0ffee"; })),
             Contains("sample_data.json: token '" + tok(0) + "': calibrated_sensor_token 'c0ffee' is not in calibrated_sensor.json"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[7]]["next"] = "beef"; })),
             Contains("sample_data.json: token '" + tok(7) + "': next 'beef' is not in sample_data.json"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[3]]["next"] = tok(1); })),
             Contains("sample_data.json: token '" + tok(3) + "': next '" + tok(1) + "' was already visited (a cycle"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[2]]["prev"] = ""; })),
             Contains("sample_data.json: token '" + tok(2) + "': prev is '', not '" + tok(1) + "'"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[5]]["timestamp"] = d[cam[4]]["timestamp"]; })),
             Contains("sample_data.json: token '" + tok(5) + "': timestamp"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[9]]["next"] = ""; })),
             Contains("sample_data.json: token '" + tok(9) + "': the CAM_FRONT chain of scene 'scene-0001' ends before"));
  CHECK_THAT(run_with(edit_data([&](nlohmann::json& d) { d[cam[2]]["filename"] = "sweeps/CAM_FRONT/none.jpg"; })),
             Contains("sample_data.json: token '" + tok(2) + "': image ") && Contains("none.jpg is missing"));
  const std::string ego_token = data[cam[6]]["ego_pose_token"].get<std::string>();
  CHECK_THAT(run_with([&](const std::string& t) {
               nlohmann::json e = ego;
               for (auto& rec : e)
                 if (rec["token"] == ego_token)
                   for (auto& q : rec["rotation"]) q = q.get<double>() * 1.01;
               write_json(t + "ego_pose.json", e);
             }),
             Contains("ego_pose.json: token '" + ego_token + "': key 'rotation' is not a unit quaternion"));
  // an image that fails to decode while writing: the error, and neither OUT nor its temporary remain
  CHECK_THAT(run_with([&](const std::string& t) {
               nlohmann::json d = data;
               d[cam[8]]["filename"] = "broken.jpg";
               write_json(t + "sample_data.json", d);
               write_file_atomic(t + "../broken.jpg", "\xff\xd8\xff not really a JPEG");
             }),
             Contains("broken.jpg: cannot decode image"));
  for (const auto& e : fs::directory_iterator(dir + "/case" + std::to_string(case_no - 1)))
    CHECK(e.path().filename().string().find("coprou-tmp") == std::string::npos);
}

TEST_CASE("coprou eval --interval scores against every S-th ground-truth frame", "[nuscenes][eval][cli]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "eval_interval");
  // ground truth: 30 frames on a gentle curve; the prediction: frames 0, 2, 4, ... of it
  std::vector<Eigen::Matrix<double, 3, 4>> gt, pred;
  for (int t = 0; t < 30; ++t) {
    Eigen::Matrix<double, 3, 4> P = Eigen::Matrix<double, 3, 4>::Zero();
    const double yaw = 0.01 * t;
    P.leftCols<3>() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()).toRotationMatrix();
    P.col(3) = Eigen::Vector3d(0.2 * t * t * 0.01, 0.0, 1.1 * t);
    gt.push_back(P);
    if (t % 2 == 0) pred.push_back(P);
  }
  write_kitti_poses(dir + "/gt.txt", gt);
  write_kitti_poses(dir + "/00.txt", pred);
  const auto r = cli_test::run("eval --gt '" + dir + "/gt.txt' --pred '" + dir + "/00.txt' --interval 2 --json", dir);
  INFO(r.err);
  REQUIRE(r.status == 0);
  const auto j = nlohmann::json::parse(r.out);
  CHECK(j["frames"] == 15);
  CHECK(j["gt_frames"] == 15);
  CHECK(j["ate"].get<double>() < 1e-6);
  CHECK(j["rpe_trans"].get<double>() < 1e-6);
  const auto plain = nlohmann::json::parse(cli_test::run("eval --gt '" + dir + "/gt.txt' --pred '" + dir + "/00.txt' --json", dir).out);
  CHECK(plain["ate"].get<double>() > 1e-3);  // paired frame by frame, the same files disagree
  const auto bad = cli_test::run("eval --gt '" + dir + "/gt.txt' --pred '" + dir + "/00.txt' --interval 0", dir);
  CHECK(bad.err == "coprou: error: eval: --interval must be between 1 and 1000 (got 0)\n");

  // several scenes: per-scene values and their mean
  fs::create_directories(dir + "/gt_dir");
  fs::create_directories(dir + "/pred_dir");
  for (const char* n : {"00", "01"}) {
    write_kitti_poses(dir + "/gt_dir/" + n + ".txt", gt);
    write_kitti_poses(dir + "/pred_dir/" + n + ".txt", pred);
  }
  const auto multi = cli_test::run("eval --gt-dir '" + dir + "/gt_dir' --pred-dir '" + dir + "/pred_dir' --interval 2 --json", dir);
  REQUIRE(multi.status == 0);
  const auto m = nlohmann::json::parse(multi.out);
  CHECK(m["sequences"]["01"]["frames"] == 15);
  CHECK(m["mean"]["sequences"] == 2);
  CHECK(m["mean"]["ate"].get<double>() < 1e-6);
  // named by scene with the scenes.json of an import
  write_file_atomic(dir + "/scenes.json", std::string(R"({"sequences": {"00": {"scene": "scene-0003"}, "01": {"scene": "scene-0012"}}})"));
  const auto named = cli_test::run("eval --gt-dir '" + dir + "/gt_dir' --pred-dir '" + dir + "/pred_dir' --interval 2 --scenes '" +
                                       dir + "/scenes.json'",
                                   dir);
  REQUIRE(named.status == 0);
  CHECK(named.out.find("\nscene-0012 ") != std::string::npos);
  CHECK(named.out.find("\nmean ") != std::string::npos);
}

TEST_CASE("coprou vo --interval runs on every S-th frame", "[nuscenes][vo][cli]") {
  const std::string kDir = std::string(COPROU_SHARED_DIR) + "/parity/posenet-s3";
  fixtures_skip::require(kDir + "/posenet.safetensors");
  const std::string dir = cli_test::scratch("test_nuscenes", "vo_interval");
  // the same as coprou vo on a folder holding only frames 0, 3, 6, 9
  fs::create_directories(dir + "/every3/image_2");
  for (int t = 0; t < 10; t += 3) {
    char name[32];
    std::snprintf(name, sizeof name, "/image_2/%06d.png", t);
    fs::copy_file(kDir + "/sequence" + name, dir + "/every3" + name);
  }
  const std::string w = "vo --width 64 --height 32 --weights '" + kDir + "/posenet.safetensors' ";  // small: fast
  REQUIRE(cli_test::run(w + "--sequence '" + kDir + "/sequence' --interval 3 --out '" + dir + "/a.txt'", dir).status == 0);
  REQUIRE(cli_test::run(w + "--sequence '" + dir + "/every3' --out '" + dir + "/b.txt'", dir).status == 0);
  CHECK(cli_test::count_lines(cli_test::slurp(dir + "/a.txt")) == 4);
  CHECK(cli_test::slurp(dir + "/a.txt") == cli_test::slurp(dir + "/b.txt"));
  // TUM timestamps are those of the frames used
  REQUIRE(cli_test::run(w + "--sequence '" + kDir + "/sequence' --interval 3 --format tum --out '" + dir + "/c.txt'", dir).status == 0);
  const PoseFile tum = read_tum_poses(dir + "/c.txt");
  REQUIRE(tum.size() == 4);
  CHECK(tum.timestamps[1] == Approx(0.3));
  const auto bad = cli_test::run(w + "--sequence '" + kDir + "/sequence' --interval 10 --out '" + dir + "/d.txt'", dir);
  CHECK(bad.status == 1);
  CHECK(bad.err.find("needs at least two PNG frames at --interval 10") != std::string::npos);
}

TEST_CASE("examples/configs/nuscenes-paper.json holds the paper's nuScenes settings", "[nuscenes][config]") {
  const train::TrainConfig c = train::read_config(std::string(COPROU_SOURCE_DIR) + "/examples/configs/nuscenes-paper.json");
  CHECK(c.width == 416);
  CHECK(c.height == 256);
  CHECK(c.batch_size == 36);
  CHECK(c.epochs == 20);
  CHECK(c.lr == 5e-4);
  CHECK(c.frame_interval == 1);
  REQUIRE(c.train_sequences.size() == 616);  // train without its night scenes
  REQUIRE(c.val_sequences.size() == 70);     // paper-val
  CHECK(c.train_sequences.back() == "615");
  CHECK(c.val_sequences.front() == "616");
}

TEST_CASE("coprou synth --layout: nuscenes refuses the options of the KITTI renderer", "[nuscenes][cli][errors]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "layout");
  const auto stereo = cli_test::run("synth --layout nuscenes --stereo --out '" + dir + "/x'", dir);
  CHECK(stereo.err == "coprou: error: synth: --stereo does not apply to --layout nuscenes\n");
  const auto frames = cli_test::run("synth --layout nuscenes --frames 6 --out '" + dir + "/x'", dir);
  CHECK(frames.err == "coprou: error: synth: --frames must be between 7 and 10000 with --layout nuscenes (got 6)\n");
  const auto other = cli_test::run("synth --layout tum --out '" + dir + "/x'", dir);
  CHECK(other.err == "coprou: error: synth: --layout must be kitti or nuscenes, got 'tum'\n");
  CHECK(!fs::exists(dir + "/x"));
}

TEST_CASE("docs/datasets.md workflow on the fixture: import, train at frame interval 2, vo and eval at interval 2",
          "[nuscenes][cli][train]") {
  const std::string dir = cli_test::scratch("test_nuscenes", "workflow");
  REQUIRE(cli_test::run("nuscenes-import --dataroot '" + fixture_root() + "' --split train+scene-0003 --width 64 --height 32 --out '" +
                            dir + "/kitti'",
                        dir)
              .status == 0);
  write_file_atomic(dir + "/cfg.json", std::string(R"({"dataset": {"root": ")") + dir +
                                           R"(/kitti", "train_sequences": ["00", "01"], "width": 64, "height": 32,
      "frame_interval": 2}, "seed": 0, "batch_size": 2, "steps": 1, "checkpoint_every": 0, "validate_every": 0,
      "preset": "coprou-official", "model": {"depth_width": 0.25, "pose_width": 0.25}})");
  const auto train = cli_test::run("train --quiet --config '" + dir + "/cfg.json' --out '" + dir + "/run'", dir);
  INFO(train.err);
  REQUIRE(train.status == 0);
  fs::create_directories(dir + "/pred");
  REQUIRE(cli_test::run("vo --weights '" + dir + "/run/final/posenet.safetensors' --sequence '" + dir +
                            "/kitti/sequences/02' --interval 2 --out '" + dir + "/pred/02.txt'",
                        dir)
              .status == 0);
  CHECK(cli_test::count_lines(cli_test::slurp(dir + "/pred/02.txt")) == 10);  // frames 0, 2, ..., 18
  const auto ev = cli_test::run("eval --gt-dir '" + dir + "/kitti/poses' --pred-dir '" + dir + "/pred' --interval 2 --scenes '" +
                                    dir + "/kitti/scenes.json' --json",
                                dir);
  REQUIRE(ev.status == 0);
  const auto j = nlohmann::json::parse(ev.out);
  CHECK(j["sequences"]["scene-0003"]["frames"] == 10);  // named by its scene
  CHECK(std::isfinite(j["mean"]["ate"].get<double>()));
}
