// Degenerate training data never crashes the trainer and never poisons the weights: all-black
// frames, all-white frames and a static camera (every frame the same image), for each loss
// preset. Each run must finish with finite weights, and every step must either update or be
// skipped by the non-finite guard (docs/reliability.md) — the log says which.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_run.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/safetensors.hpp"

using namespace coprou;
namespace fs = std::filesystem;

namespace {

const std::string& base() {
  static const std::string dir = cli_test::scratch("test_train_degenerate", "work");
  return dir;
}

/// A 12-frame synthetic sequence whose frames are then replaced by `kind`'s.
std::string degenerate_dataset(const std::string& kind) {
  const std::string root = base() + "/" + kind;
  REQUIRE(cli_test::run("synth --out '" + root + "' --sequences 1 --frames 12 --width 64 --height 32 --seed 4", base())
              .status == 0);
  const std::string dir = root + "/sequences/00/image_2/";
  const Image8 first = read_image(dir + "000000.png", 3);
  for (int t = 0; t < 12; ++t) {
    char name[16];
    std::snprintf(name, sizeof name, "%06d.png", t);
    Image8 img = first;
    if (kind == "black") std::fill(img.pixels.begin(), img.pixels.end(), uint8_t(0));
    if (kind == "white") std::fill(img.pixels.begin(), img.pixels.end(), uint8_t(255));
    write_png(dir + name, img);  // "static": frame 0 everywhere
  }
  return root;
}

bool finite_weights(const std::string& path) {
  const SafeTensorsFile f = read_safetensors(path);
  for (const auto& t : f.tensors) {
    if (t.dtype == StDtype::I64) continue;
    std::vector<double> v(size_t(t.numel()));
    f.copy_values(t, v.data());
    for (double x : v)
      if (!std::isfinite(x)) return false;
  }
  return true;
}

}  // namespace

TEST_CASE("train: all-black, all-white and static-camera data neither crash nor poison the weights", "[train][numerics]") {
  for (const std::string kind : {"black", "white", "static"}) {
    const std::string root = degenerate_dataset(kind);
    for (const std::string preset : {"coprou-official", "coprou-paper", "single-uncertainty", "sc-depth"}) {
      INFO(kind << " frames, preset " << preset);
      const std::string out = base() + "/run_" + kind + "_" + preset;
      const std::string cfg = base() + "/" + kind + ".json";
      std::ofstream(cfg) << R"({"dataset": {"root": ")" + root + R"("}})";
      const cli_test::Run r = cli_test::run(
          "train --config '" + cfg + "' --quiet --out '" + out + "' --set dataset.width=64 --set dataset.height=32 --set batch_size=2 --set steps=4 --set seed=1"
              " --set model.depth_width=0.125 --set model.pose_width=0.125 --set threads=1 --set preset=" + preset,
          base());
      INFO(r.err);
      REQUIRE(r.status == 0);
      CHECK(finite_weights(out + "/final/posenet.safetensors"));
      CHECK(finite_weights(out + "/final/depthnet.safetensors"));
      int updated = 0, skipped = 0;
      std::istringstream log(cli_test::slurp(out + "/log.jsonl"));
      std::string line;
      while (std::getline(log, line)) {
        const auto j = nlohmann::json::parse(line);
        if (j.contains("skipped")) ++skipped;
        else if (j.contains("loss")) {
          ++updated;
          CHECK(std::isfinite(j["loss"]["total"].get<double>()));
        }
      }
      CHECK(updated + skipped == 4);
    }
  }
}
