// The trainer end to end on a tiny synthetic dataset (seconds): the loss decreases, a run stopped
// and resumed equals an uninterrupted run byte for byte, 1 and 2 threads give the same bytes, a
// checkpoint round-trips, and bad
// configurations fail with one line naming the key while writing nothing.
#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <unistd.h>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli_run.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/io/safetensors.hpp"
#include "coprou/train/checkpoint.hpp"
#include "coprou/train/config.hpp"

using namespace coprou;
namespace fs = std::filesystem;

namespace {

std::string base_dir() { return std::string(COPROU_BINARY_DIR) + "/test_train_loop." + std::to_string(getpid()); }

std::string slurp(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

struct Run {
  int status;
  std::string err;
};

Run coprou_cmd(const std::string& args, const std::string& env = "") {
  fs::create_directories(base_dir());
  const std::string err = base_dir() + "/stderr";
  const std::string cmd = env + (env.empty() ? "" : " ") + std::string(COPROU_BINARY_DIR) + "/bin/coprou " + args +
                          " >/dev/null 2>'" + err + "'";
  const int rc = std::system(cmd.c_str());
  return Run{WEXITSTATUS(rc), slurp(err)};
}

/// A tiny two-sequence synthetic dataset (64×32, 24 frames), one per test process.
std::string dataset() {
  static std::string root;
  if (!root.empty()) return root;
  root = base_dir() + "/data";
  const Run r = coprou_cmd("synth --out '" + root + "' --sequences 2 --frames 24 --width 64 --height 32 --seed 3");
  REQUIRE(r.status == 0);
  return root;
}

std::string write_config(const std::string& name, const std::string& json) {
  const std::string path = base_dir() + "/" + name + ".json";
  fs::create_directories(base_dir());
  std::ofstream(path) << json;
  return path;
}

std::string tiny_config(const std::string& extra = "") {
  return R"({"dataset": {"root": ")" + dataset() +
         R"(", "train_sequences": ["00"], "val_sequences": ["01"], "width": 64, "height": 32},
  "batch_size": 2, "steps": 6, "checkpoint_every": 2, "validate_every": 0, "seed": 5, "threads": 2,
  "model": {"depth_width": 0.125, "pose_width": 0.125})" +
         extra + "}";
}

}  // namespace

TEST_CASE("train: a stopped and resumed run equals an uninterrupted one byte for byte", "[train][resume]") {
  const std::string cfg = write_config("resume", tiny_config());
  const std::string a = base_dir() + "/run_a", b = base_dir() + "/run_b";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a + "' --quiet").status == 0);
  const Run stop = coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --stop-after 3");
  REQUIRE(stop.status == 0);
  CHECK(fs::exists(b + "/checkpoints/" + train::checkpoint_name(3)));
  CHECK_FALSE(fs::exists(b + "/final"));
  // a second start without --resume refuses to overwrite the run
  const Run again = coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet");
  CHECK(again.status != 0);
  CHECK(again.err.find("--resume") != std::string::npos);
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --resume").status == 0);
  for (const char* f : {"final/posenet.safetensors", "final/depthnet.safetensors", "checkpoints/step_00000006.safetensors"}) {
    INFO(f);
    const std::string x = slurp(a + "/" + f), y = slurp(b + "/" + f);
    REQUIRE(!x.empty());
    CHECK(x == y);
  }
  CHECK(cli_test::logged_totals(a + "/log.jsonl") == cli_test::logged_totals(b + "/log.jsonl"));
  // coprou diagnose scores the last checkpoint exactly as the final weights it equals
  const std::string common = "diagnose --data '" + dataset() + "' --sequence 01 --width 64 --height 32 --json '";
  REQUIRE(coprou_cmd(common + a + "/diag_final.json' --weights '" + a + "/final'").status == 0);
  REQUIRE(coprou_cmd(common + a + "/diag_ckpt.json' --checkpoint '" + b + "/checkpoints/step_00000006.safetensors'")
              .status == 0);
  CHECK(slurp(a + "/diag_final.json").size() > 100);
  CHECK(slurp(a + "/diag_final.json") == slurp(a + "/diag_ckpt.json"));
  const Run not_ckpt = coprou_cmd(common + a + "/x.json' --checkpoint '" + a + "/final/posenet.safetensors'");
  CHECK(not_ckpt.status != 0);
  CHECK(not_ckpt.err.find("not a coprou checkpoint") != std::string::npos);
  // the initial weights differ from the final ones (the run trained)
  CHECK(slurp(a + "/initial/posenet.safetensors") != slurp(a + "/final/posenet.safetensors"));
}

TEST_CASE("train: one thread and two threads give the same bytes", "[train][threads]") {
  // The networks run concurrently with serial insides, the objective and AdamW reduce in a fixed
  // order: the thread count changes the speed, not the result.
  const std::string cfg = write_config("threads", tiny_config());
  const std::string a = base_dir() + "/run_t1", b = base_dir() + "/run_t2";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a + "' --quiet --set threads=1").status == 0);
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --set threads=2").status == 0);
  for (const char* f : {"final/posenet.safetensors", "final/depthnet.safetensors"}) {
    INFO(f);
    const std::string x = slurp(a + "/" + f), y = slurp(b + "/" + f);
    REQUIRE(!x.empty());
    CHECK(x == y);
  }
  CHECK(cli_test::logged_totals(a + "/log.jsonl") == cli_test::logged_totals(b + "/log.jsonl"));
}

TEST_CASE("train: the loss decreases over a short run", "[train]") {
  const std::string cfg = write_config("decrease", tiny_config(R"(, "lr": 1e-3, "augment": {"flip": false, "scale_crop": 0})"));
  const std::string out = base_dir() + "/run_dec";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + out + "' --quiet --set steps=40 --set checkpoint_every=0").status == 0);
  const std::vector<double> t = cli_test::logged_totals(out + "/log.jsonl");
  REQUIRE(t.size() == 40);
  const auto [first, last] = cli_test::first_last_means(t, 8);
  INFO("mean total of the first 8 steps " << first << ", of the last 8 " << last);
  CHECK(last < first - 0.05);
}

TEST_CASE("train: resuming accepts keys added since the run began, at their defaults, and nothing else",
          "[train][resume][config]") {
  train::TrainConfig cfg;
  cfg.root = "data";
  cfg.lr = 3e-4;
  nlohmann::ordered_json stored = train::config_to_json(cfg);
  std::vector<std::string> added;
  CHECK(train::config_resume_difference(stored.dump(2), cfg, &added).empty());
  CHECK(added.empty());
  // a run from before `max_bad_steps` and `dataset.cache_mib` existed: they take their defaults
  stored.erase("max_bad_steps");
  stored["dataset"].erase("cache_mib");
  CHECK(train::config_resume_difference(stored.dump(2), cfg, &added).empty());
  CHECK(added == std::vector<std::string>({"dataset.cache_mib", "max_bad_steps"}));
  // ... but not when the run now asks for another value of such a key
  train::TrainConfig other = cfg;
  other.cache_mib = 16;
  std::string why = train::config_resume_difference(stored.dump(2), other);
  CHECK(why.find("'dataset.cache_mib' is 16") != std::string::npos);
  CHECK(why.find("before the key existed") != std::string::npos);
  // a value that differs, a key that is no longer known, text that is not a configuration
  other = cfg;
  other.lr = 1e-4;
  why = train::config_resume_difference(train::config_to_json(cfg).dump(), other);
  CHECK(why.find("'lr' was") != std::string::npos);
  nlohmann::ordered_json extra = train::config_to_json(cfg);
  extra["old_key"] = 1;
  CHECK(train::config_resume_difference(extra.dump(), cfg).find("'old_key' is no longer") != std::string::npos);
  nlohmann::ordered_json loss = train::config_to_json(cfg);
  loss["loss"] = {{"alpha", 0.5}};  // the loss overrides compare as one value
  CHECK(train::config_resume_difference(loss.dump(), cfg).find("'loss' was") != std::string::npos);
  CHECK(train::config_resume_difference("{not json", cfg) == "the stored configuration is not JSON");
  CHECK(train::config_resume_difference("[1]", cfg) == "the stored configuration is not a JSON object");
}

TEST_CASE("train: a checkpoint round-trips the model and the optimiser", "[train][checkpoint]") {
  train::VoModel<float> model(0.125, 0.125);
  Rng rng(9);
  model.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind == nn::ParamKind::counter) *r.count = 7;
    else
      for (int64_t i = 0; i < r.size; ++i) {
        r.value[i] = float(rng.uniform(-1, 1));
        if (r.grad) r.grad[i] = float(rng.uniform(-1, 1));
      }
  }));
  nn::AdamW<float> opt;
  opt.step(model);
  opt.step(model);
  fs::create_directories(base_dir());
  const std::string p1 = base_dir() + "/ck1.safetensors", p2 = base_dir() + "/ck2.safetensors";
  train::save_checkpoint(p1, model, opt, {2, 5, "{\"x\": 1}"});
  train::VoModel<float> model2(0.125, 0.125);
  nn::AdamW<float> opt2;
  const train::CheckpointInfo info = train::load_checkpoint(p1, model2, opt2);
  CHECK(info.step == 2);
  CHECK(info.seed == 5);
  CHECK(info.config_json == "{\"x\": 1}");
  CHECK(opt2.steps() == 2);
  train::save_checkpoint(p2, model2, opt2, info);
  CHECK(slurp(p1) == slurp(p2));
  // the same next step from both
  for (auto* m : {&model, &model2})
    m->visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
      if (r.grad)
        for (int64_t i = 0; i < r.size; ++i) r.grad[i] = 0.5f;
    }));
  opt.step(model);
  opt2.step(model2);
  train::save_checkpoint(p1, model, opt, info);
  train::save_checkpoint(p2, model2, opt2, info);
  CHECK(slurp(p1) == slurp(p2));
  // a wrong file is one clear error
  std::ofstream(base_dir() + "/junk.safetensors") << "not a checkpoint";
  CHECK_THROWS_WITH(train::load_checkpoint(base_dir() + "/junk.safetensors", model2, opt2),
                    Catch::Contains("junk.safetensors"));
}

TEST_CASE("train: bad configurations fail with one line naming the key and write nothing", "[train][config]") {
  const std::string root = dataset();
  struct Case {
    std::string json, expect;
  };
  const std::vector<Case> cases = {
      {R"({"dataset": {"root": "R", "widht": 64}})", "dataset.widht"},
      {R"({"dataset": {"root": "R", "width": "64"}})", "dataset.width"},
      {R"({"dataset": {"root": "R", "width": 3}})", "dataset.width"},
      {R"({"dataset": {"root": "R"}, "batch_size": 0})", "batch_size"},
      {R"({"dataset": {"root": "R"}, "lr": -1})", "'lr'"},
      {R"({"dataset": {"root": "R"}, "preset": "sc-dept"})", "preset"},
      {R"({"dataset": {"root": "R"}, "loss": {"scales": 9}})", "loss.scales"},
      {R"({"dataset": {"root": "R"}, "loss": {"sampling": "bilinear"}})", "loss.sampling"},
      {R"({"dataset": {"root": "R"}, "loss": {"w_fancy": 1}})", "loss.w_fancy"},
      {R"({"dataset": {"root": "R"}, "augment": {"flip": 1}})", "augment.flip"},
      {R"({"dataset": {"root": "R"}, "lr_schedule": {"milestones": [0]}})", "lr_schedule.milestones"},
      {R"({"dataset": {"root": "R"}, "model": []})", "model"},
      {R"({"dataset": {}})", "dataset.root"},
      {R"({"dataset": {"root": "R"}, "steps": 1,})", "not valid JSON"},
      {R"({"dataset": {"root": "/nonexistent/coprou"}})", "/nonexistent/coprou"},
  };
  int i = 0;
  for (const auto& c : cases) {
    std::string json = c.json;
    const size_t at = json.find("\"R\"");
    if (at != std::string::npos) json.replace(at, 3, "\"" + root + "\"");
    const std::string cfg = write_config("bad" + std::to_string(i), json);
    const std::string out = base_dir() + "/bad_run" + std::to_string(i++);
    const Run r = coprou_cmd("train --config '" + cfg + "' --out '" + out + "' --quiet");
    INFO(c.json << " → " << r.err);
    CHECK(r.status != 0);
    CHECK(r.err.rfind("coprou: error: ", 0) == 0);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK(r.err.find(c.expect) != std::string::npos);
    CHECK_FALSE(fs::exists(out));
  }
  // the resolved configuration reads back to itself
  const train::TrainConfig c = train::config_from_json(nlohmann::ordered_json::parse(tiny_config(R"(, "loss": {"scales": 3, "auto_mask": false})")), "x.json");
  const nlohmann::ordered_json j = train::config_to_json(c);
  CHECK(train::config_to_json(train::config_from_json(j, "resolved.json")) == j);
  CHECK(c.loss_config().scales == 3);
  CHECK_FALSE(c.loss_config().auto_mask);
}

namespace {
// The model tensors (posenet/…, depthnet/…) of a checkpoint, by name.
std::map<std::string, std::vector<float>> model_tensors(const std::string& path) {
  const SafeTensorsFile f = read_safetensors(path);
  std::map<std::string, std::vector<float>> out;
  for (const auto& t : f.tensors) {
    if (t.name.rfind("posenet/", 0) != 0 && t.name.rfind("depthnet/", 0) != 0) continue;
    if (t.dtype == StDtype::I64) continue;
    std::vector<float> v(size_t(t.numel()));
    f.copy_values(t, v.data());
    out[t.name] = v;
  }
  return out;
}
}  // namespace

TEST_CASE("train: a non-finite gradient skips the update, too many in a row stop with the last good state",
          "[train][numerics]") {
  const std::string cfg = write_config("nan", tiny_config());
  const std::string a = base_dir() + "/run_nan1", b = base_dir() + "/run_nan3";
  // one bad step: skipped and logged, the run goes on
  const Run one = coprou_cmd("train --config '" + cfg + "' --out '" + a + "' --quiet --set checkpoint_every=1", "COPROU_TRAIN_INJECT_NAN=3");
  INFO(one.err);
  REQUIRE(one.status == 0);
  CHECK(slurp(a + "/log.jsonl").find(R"({"step":3,"skipped":"non-finite gradient")") != std::string::npos);
  CHECK(model_tensors(a + "/checkpoints/" + train::checkpoint_name(3)) ==
        model_tensors(a + "/checkpoints/" + train::checkpoint_name(2)));  // no update at step 3
  CHECK(model_tensors(a + "/checkpoints/" + train::checkpoint_name(4)) !=
        model_tensors(a + "/checkpoints/" + train::checkpoint_name(3)));
  CHECK(fs::exists(a + "/final/posenet.safetensors"));
  // resuming after the skipped step (AdamW made one update fewer than the steps) gives the same run
  const std::string a2 = base_dir() + "/run_nan1_resumed";
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a2 + "' --quiet --set checkpoint_every=1 --stop-after 4",
                     "COPROU_TRAIN_INJECT_NAN=3")
              .status == 0);
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a2 + "' --quiet --set checkpoint_every=1 --resume").status == 0);
  CHECK(slurp(a2 + "/final/posenet.safetensors") == slurp(a + "/final/posenet.safetensors"));
  // three in a row with max_bad_steps 3: stop, one line, a checkpoint holding step 2's weights
  const Run three = coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --set checkpoint_every=1 --set max_bad_steps=3",
                               "COPROU_TRAIN_INJECT_NAN=3,4,5");
  CHECK(three.status == 1);
  // a line per skipped step, then the one error line, last
  CHECK(three.err.find("step 4 skipped: non-finite gradient (2 in a row)") != std::string::npos);
  const std::string last_line = three.err.substr(three.err.rfind('\n', three.err.size() - 2) + 1);
  CHECK(last_line.rfind("coprou: error: train: 3 consecutive steps had a non-finite loss or gradient (up to step 5)", 0) == 0);
  CHECK_FALSE(fs::exists(b + "/final"));
  CHECK(model_tensors(b + "/checkpoints/" + train::checkpoint_name(5)) ==
        model_tensors(b + "/checkpoints/" + train::checkpoint_name(2)));
}

TEST_CASE("train: killed with SIGKILL at any point, then resumed, equals the uninterrupted run", "[train][resume]") {
  const std::string cfg = write_config("kill", tiny_config());
  const std::string a = base_dir() + "/run_kill_ref";
  const auto t0 = std::chrono::steady_clock::now();
  REQUIRE(coprou_cmd("train --config '" + cfg + "' --out '" + a + "' --quiet --set checkpoint_every=1").status == 0);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const std::string ref_pose = slurp(a + "/final/posenet.safetensors"), ref_depth = slurp(a + "/final/depthnet.safetensors");
  REQUIRE(!ref_pose.empty());
  // Kills at fractions of the reference's wall time land anywhere (inside a checkpoint write,
  // too) but may miss the run when the machine's load changes between runs; kills right after a
  // checkpoint file appears always land inside the run (its later steps are still to come).
  int killed_timed = 0, killed_after_checkpoint = 0;
  auto kill_and_resume = [&](const std::string& b, const std::string& wait_then_kill, int& killed) {
    const std::string cmd = std::string(COPROU_BINARY_DIR) + "/bin/coprou train --config '" + cfg + "' --out '" + b +
                            "' --quiet --set checkpoint_every=1 >/dev/null 2>&1 & pid=$!; " + wait_then_kill +
                            "; kill -9 $pid 2>/dev/null && echo killed; wait $pid";
    const std::string marker = base_dir() + "/killed";
    std::system(("(" + cmd + ") > '" + marker + "' 2>/dev/null").c_str());
    killed += slurp(marker).find("killed") != std::string::npos;
    const Run r = coprou_cmd("train --config '" + cfg + "' --out '" + b + "' --quiet --resume --set checkpoint_every=1");
    INFO(r.err);
    REQUIRE(r.status == 0);
    CHECK(slurp(b + "/final/posenet.safetensors") == ref_pose);
    CHECK(slurp(b + "/final/depthnet.safetensors") == ref_depth);
    CHECK(cli_test::logged_totals(b + "/log.jsonl") == cli_test::logged_totals(a + "/log.jsonl"));
  };
  for (double f : {0.15, 0.4, 0.65, 0.9}) {
    INFO("killed at " << f << " of " << wall << " s");
    kill_and_resume(base_dir() + "/run_kill_" + std::to_string(int(f * 100)), "sleep " + std::to_string(f * wall),
                    killed_timed);
  }
  for (int step : {2, 4}) {
    INFO("killed after the checkpoint of step " << step);
    const std::string b = base_dir() + "/run_kill_after_" + std::to_string(step);
    const std::string file = b + "/checkpoints/" + train::checkpoint_name(step);
    kill_and_resume(b, "while [ ! -e '" + file + "' ] && kill -0 $pid 2>/dev/null; do sleep 0.002; done",
                    killed_after_checkpoint);
  }
  CHECK(killed_after_checkpoint == 2);
  if (killed_timed == 0) WARN("none of the timed kills landed inside its run (the load changed)");

  // a latest checkpoint that does not read (truncated) is reported; the previous one is used
  const std::string c = base_dir() + "/run_kill_truncated";
  fs::copy(a, c, fs::copy_options::recursive);
  fs::remove_all(c + "/final");
  const std::string last = c + "/checkpoints/" + train::checkpoint_name(6);
  const std::string bytes = slurp(last);
  std::ofstream(last, std::ios::binary | std::ios::trunc) << bytes.substr(0, bytes.size() / 2);
  const Run r = coprou_cmd("train --config '" + cfg + "' --out '" + c + "' --quiet --resume --set checkpoint_every=1");
  INFO(r.err);
  REQUIRE(r.status == 0);
  CHECK(r.err.find("cannot resume from") != std::string::npos);
  CHECK(r.err.find("step_00000006.safetensors") != std::string::npos);
  CHECK(slurp(c + "/final/posenet.safetensors") == ref_pose);
}
