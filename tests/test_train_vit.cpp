// `coprou train` with the paper's DepthNet (model.depth_arch = vits-dpt) end to end on a tiny
// synthetic dataset: the backbone's feature cache (memory, disk, off) gives the same bytes as
// recomputing, a stopped and resumed run equals an uninterrupted one, the loss decreases, the
// final weights run in `coprou depth --arch vits-dpt`, and the configuration's ViT keys are
// checked. The backbone's weights are seeded random numbers of the released shapes (no
// pretrained weights are reachable here); what is tested is the training machinery, not DINOv2.
// One thread: the cache is what is compared (test_train_loop shows 1 and 2 threads agree).
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_run.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/nn/depthnet_vit.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/checkpoint.hpp"
#include "coprou/train/config.hpp"

using namespace coprou;
namespace fs = std::filesystem;

namespace {

const std::string& base() {
  static const std::string dir = cli_test::scratch("test_train_vit", "work");
  return dir;
}

cli_test::Run coprou_cmd(const std::string& args) { return cli_test::run(args, base()); }

/// A two-sequence synthetic dataset, 64×32, 24 frames (trained at 84×28: 6×2 ViT patches).
const std::string& dataset() {
  static std::string root;
  if (root.empty()) {
    root = base() + "/data";
    REQUIRE(coprou_cmd("synth --out '" + root + "' --sequences 2 --frames 24 --width 64 --height 32 --seed 3").status == 0);
  }
  return root;
}

/// ViT-S/14 backbone weights of the released shapes, seeded: LayerNorm γ = 1 and β = 0,
/// LayerScale 0.1, embeddings N(0, 0.02), matrices and biases uniform ±1/√fan_in. Written with
/// the backbone's names only (`pretrained.*`), as a converted DINOv2 checkpoint would be.
const std::string& backbone_file() {
  static std::string path;
  if (!path.empty()) return path;
  path = base() + "/backbone.safetensors";
  nn::VitDepthNet<float> net;
  Rng rng(11);
  auto backbone = net.backbone();
  double fan_in = 1;
  backbone.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (!r.value) return;
    const auto ends = [&](const std::string& s) {
      return r.name.size() >= s.size() && r.name.compare(r.name.size() - s.size(), s.size(), s) == 0;
    };
    const bool norm = r.name.find("norm") != std::string::npos;
    if (r.shape.size() >= 2) fan_in = double(r.size / r.shape[0]);
    for (int64_t i = 0; i < r.size; ++i) {
      double v;
      if (norm) v = ends(".weight") ? 1.0 : 0.0;
      else if (ends("gamma")) v = 0.1;
      else if (ends("cls_token") || ends("pos_embed") || ends("mask_token")) v = 0.02 * rng.normal();
      else v = rng.uniform(-1, 1) / std::sqrt(fan_in);
      r.value[i] = float(v);
    }
  }));
  nn::save_weights<float>(backbone, path);
  return path;
}

std::string write_config(const std::string& name, const std::string& extra_model = "", const std::string& extra = "",
                         const std::string& augment = R"({"flip": true, "scale_crop": 0})") {
  const std::string path = base() + "/" + name + ".json";
  std::ofstream(path) << R"({"dataset": {"root": ")" + dataset() +
                             R"(", "train_sequences": ["00"], "width": 84, "height": 28},
  "batch_size": 2, "steps": 6, "checkpoint_every": 3, "validate_every": 0, "seed": 5, "threads": 1,
  "augment": )" + augment + R"(,
  "model": {"pose_width": 0.125, "depth_arch": "vits-dpt", "net_width": 84, "net_height": 28, "depth_weights": ")" +
                             backbone_file() + "\"" + extra_model + "}" + extra + "}";
  return path;
}

nlohmann::json summary(const std::string& run) { return nlohmann::json::parse(cli_test::slurp(run + "/train_summary.json")); }

/// The tensors of two weight files, name by name and byte by byte (a checkpoint's metadata holds
/// its run's configuration, so whole files differ where the configurations do).
bool same_tensors(const std::string& a, const std::string& b) {
  const SafeTensorsFile x = read_safetensors(a), y = read_safetensors(b);
  if (x.tensors.size() != y.tensors.size()) return false;
  for (const auto& t : x.tensors) {
    const StTensorInfo* u = y.find(t.name);
    if (!u || u->shape != t.shape || u->dtype != t.dtype) return false;
    if (t.dtype == StDtype::I64) {
      if (x.int_values(t) != y.int_values(*u)) return false;
      continue;
    }
    std::vector<double> vx(size_t(t.numel())), vy(size_t(t.numel()));
    x.copy_values(t, vx.data());
    y.copy_values(*u, vy.data());
    if (vx != vy) return false;
  }
  return true;
}

void check_same_run(const std::string& a, const std::string& b, bool same_config) {
  for (const char* f : {"final/posenet.safetensors", "final/depthnet.safetensors"}) {
    INFO(a << " vs " << b << ": " << f);
    const std::string x = cli_test::slurp(a + "/" + f), y = cli_test::slurp(b + "/" + f);
    REQUIRE(!x.empty());
    CHECK((x == y));
  }
  const std::string ck = "/checkpoints/step_00000006.safetensors";
  INFO(a << " vs " << b << ": " << ck);
  if (same_config) CHECK((cli_test::slurp(a + ck) == cli_test::slurp(b + ck)));
  else CHECK(same_tensors(a + ck, b + ck));
  CHECK(cli_test::logged_totals(a + "/log.jsonl") == cli_test::logged_totals(b + "/log.jsonl"));
}

}  // namespace

TEST_CASE("train vits-dpt: the feature cache in memory, on disk and off gives the same bytes", "[train][vit]") {
  const std::string mem = base() + "/run_mem", disk = base() + "/run_disk", off = base() + "/run_off";
  REQUIRE(coprou_cmd("train --config '" + write_config("mem") + "' --out '" + mem + "' --quiet").status == 0);
  REQUIRE(coprou_cmd("train --config '" +
                     write_config("disk", R"(, "feature_cache_mib": 0, "feature_cache_disk_mib": 64)") + "' --out '" +
                     disk + "' --quiet")
              .status == 0);
  REQUIRE(coprou_cmd("train --config '" + write_config("off", R"(, "feature_cache": "off")") + "' --out '" + off +
                     "' --quiet")
              .status == 0);
  check_same_run(mem, disk, false);
  check_same_run(mem, off, false);
  // 6 steps × 2 items × 3 frames = 36 lookups; neighbouring samples share frames, so some hit
  const auto m = summary(mem)["feature_cache"], d = summary(disk)["feature_cache"];
  INFO(m.dump() << " " << d.dump());
  CHECK(m["computed"].get<int>() + m["memory_hits"].get<int>() == 36);
  CHECK(m["memory_hits"].get<int>() > 0);
  CHECK(m["disk_hits"].get<int>() == 0);
  CHECK(d["memory_hits"].get<int>() == 0);
  CHECK(d["disk_hits"].get<int>() == m["memory_hits"].get<int>());
  CHECK(d["computed"] == m["computed"]);
  CHECK_FALSE(fs::exists(disk + "/feature_cache"));  // removed at the end of the run
  CHECK_FALSE(summary(off).contains("feature_cache"));
  // the final DepthNet holds the backbone as loaded and the trained head, and runs in coprou depth
  const SafeTensorsFile fin = read_safetensors(mem + "/final/depthnet.safetensors");
  const SafeTensorsFile bb = read_safetensors(backbone_file());
  const StTensorInfo* a = fin.find("pretrained.blocks.3.mlp.fc1.weight");
  const StTensorInfo* b = bb.find("pretrained.blocks.3.mlp.fc1.weight");
  REQUIRE(a);
  REQUIRE(b);
  std::vector<float> va(size_t(a->numel())), vb(size_t(b->numel()));
  fin.copy_values(*a, va.data());
  bb.copy_values(*b, vb.data());
  CHECK(va == vb);
  CHECK(fin.find("depth_head.scratch.output_conv2.0.weight") != nullptr);
  const std::string depth_out = base() + "/depth_out";
  const cli_test::Run r = coprou_cmd("depth --weights '" + mem + "/final/depthnet.safetensors' --arch vits-dpt --image '" +
                                     dataset() + "/sequences/00/image_2/000005.png' --net-size 84x28 --out-size 84x28 --out '" +
                                     depth_out + "'");
  INFO(r.err);
  CHECK(r.status == 0);
  CHECK(fs::exists(depth_out + "/depth.npy"));
  // a folder: one output set per image, the same bytes as one image at a time
  const std::string imgs = base() + "/depth_imgs", many = base() + "/depth_many";
  fs::create_directories(imgs);
  for (const char* f : {"000005.png", "000006.png", "000007.png"})
    fs::copy_file(dataset() + "/sequences/00/image_2/" + f, imgs + "/" + f);
  const std::string common = "depth --weights '" + mem + "/final/depthnet.safetensors' --arch vits-dpt --net-size 84x28 --out-size 84x28 ";
  const cli_test::Run folder = coprou_cmd(common + "--image '" + imgs + "' --out '" + many + "'");
  INFO(folder.err);
  CHECK(folder.status == 0);
  CHECK(folder.err.find("depth: 3/3 000007.png") != std::string::npos);
  CHECK((cli_test::slurp(many + "/000005/depth.npy") == cli_test::slurp(depth_out + "/depth.npy")));
  CHECK((cli_test::slurp(many + "/000005/sigma.npy") == cli_test::slurp(depth_out + "/sigma.npy")));
  CHECK(fs::exists(many + "/000007/sigma.png"));
  // a bad image in the folder: one line naming it, nothing written
  std::ofstream(imgs + "/000006b.png") << "not a png";
  const std::string none = base() + "/depth_none";
  const cli_test::Run bad = coprou_cmd(common + "--image '" + imgs + "' --out '" + none + "'");
  CHECK(bad.status != 0);
  CHECK(cli_test::count_lines(bad.err) == 1);
  CHECK(bad.err.find("000006b.png") != std::string::npos);
  CHECK_FALSE(fs::exists(none));
}

TEST_CASE("train vits-dpt: a stopped and resumed run equals an uninterrupted one", "[train][vit][resume]") {
  const std::string cfg = write_config("resume");
  const std::string a = base() + "/run_ra", b = base() + "/run_rb";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a + "' --quiet").status == 0);
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --stop-after 3").status == 0);
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --resume").status == 0);
  check_same_run(a, b, true);
  // the checkpoints hold the trained part only: the PoseNet, the DPT head and the optimiser
  const SafeTensorsFile ck = read_safetensors(b + "/checkpoints/step_00000003.safetensors");
  bool backbone = false, head = false;
  for (const auto& t : ck.tensors) {
    backbone |= t.name.find("pretrained.") != std::string::npos;
    head |= t.name.rfind("depthnet/depth_head.", 0) == 0;
  }
  CHECK_FALSE(backbone);
  CHECK(head);
}

TEST_CASE("train vits-dpt: the loss decreases over a short run", "[train][vit]") {
  const std::string cfg = write_config("decrease");
  const std::string out = base() + "/run_dec";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + out + "' --quiet --set steps=40 --set checkpoint_every=0 "
                     "--set augment.flip=false")
              .status == 0);
  const std::vector<double> t = cli_test::logged_totals(out + "/log.jsonl");
  REQUIRE(t.size() == 40);
  const auto [first, last] = cli_test::first_last_means(t, 8);
  INFO("mean total of the first 8 steps " << first << ", of the last 8 " << last);
  CHECK(last < first - 0.05);
}

TEST_CASE("train vits-dpt: bad ViT settings fail with one line naming the key and write nothing", "[train][vit][config]") {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"model.net_width=80", "model.net_width' must be a multiple of 14"},
      {"model.feature_cache=gpu", "model.feature_cache' must be memory or off"},
      {"model.depth_arch=vit", "model.depth_arch' must be resnet or vits-dpt"},
      {"augment.scale_crop=0.1", "augment.scale_crop' must be 0 with model.depth_arch vits-dpt"},
  };
  const std::string cfg = write_config("bad");
  int i = 0;
  for (const auto& c : cases) {
    const std::string out = base() + "/bad_run" + std::to_string(i++);
    const cli_test::Run r = coprou_cmd("train --config '" + cfg + "' --out '" + out + "' --quiet --set " + c.first);
    INFO(c.first << "\n" << r.err);
    CHECK(r.status != 0);
    CHECK(cli_test::count_lines(r.err) == 1);
    CHECK(r.err.find(c.second) != std::string::npos);
    CHECK_FALSE(fs::exists(out));
  }
  // no backbone file named, and a file that is not a ViT backbone
  const std::string no_weights = base() + "/bad_nw.json";
  std::ofstream(no_weights) << R"({"dataset": {"root": ")" + dataset() + R"("}, "model": {"depth_arch": "vits-dpt"}})";
  cli_test::Run r = coprou_cmd("train --config '" + no_weights + "' --out '" + base() + "/bad_nw' --quiet");
  CHECK(r.status != 0);
  CHECK(r.err.find("model.depth_weights' is required with depth_arch vits-dpt") != std::string::npos);
  CHECK_FALSE(fs::exists(base() + "/bad_nw"));
  REQUIRE(coprou_cmd("train --config '" + write_config("small") + "' --out '" + base() + "/small' --quiet --set steps=1")
              .status == 0);
  r = coprou_cmd("train --config '" + write_config("wrong") + "' --out '" + base() + "/bad_wrong' --quiet --set model.depth_weights='" +
                 base() + "/small/final/posenet.safetensors'");
  INFO(r.err);
  CHECK(r.status != 0);
  CHECK(cli_test::count_lines(r.err) == 1);
  CHECK(r.err.find("posenet.safetensors: tensor 'pretrained.") != std::string::npos);
  CHECK_FALSE(fs::exists(base() + "/bad_wrong"));
}

TEST_CASE("every example configuration is valid, and kitti-vits-dpt is the released ViT setting", "[train][vit][config]") {
  int n = 0;
  for (const auto& e : fs::directory_iterator(std::string(COPROU_SOURCE_DIR) + "/examples/configs")) {
    if (e.path().extension() != ".json") continue;
    INFO(e.path().string());
    CHECK_NOTHROW(train::read_config(e.path().string()));
    ++n;
  }
  CHECK(n >= 5);
  const train::TrainConfig c = train::read_config(std::string(COPROU_SOURCE_DIR) + "/examples/configs/kitti-vits-dpt.json");
  CHECK(c.vit());
  CHECK(c.net_size() == std::make_pair(826, 266));  // 832×256 with S = 256 (parity README §3.1)
  CHECK(c.batch_size == 12);
  CHECK(c.lr == 5e-4);
  CHECK(c.scale_crop == 0);
}
