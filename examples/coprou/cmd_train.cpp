// coprou train — the reference training loop of CoProU-VO, composed from the library:
//   config (train/config.hpp) → dataset + augmentation (train/dataset.hpp) → model
//   (train/model.hpp) → one step (train/step.hpp) → AdamW (nn/optim.hpp) → checkpoints
//   (train/checkpoint.hpp) and validation (train/validate.hpp).
// Read it top to bottom as the training loop of the paper, minus the GPU.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "cli.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/io/file.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/checkpoint.hpp"
#include "coprou/train/config.hpp"
#include "coprou/train/dataset.hpp"
#include "coprou/train/init.hpp"
#include "coprou/train/step.hpp"
#include "coprou/train/validate.hpp"
#include "coprou/train/vit_features.hpp"
#include "train_report.hpp"

namespace {

const char* kHelp =
    "usage: coprou train --config CONFIG.json [--out RUN_DIR] [--resume] [--set KEY=VALUE]...\n"
    "                    [--quiet]\n\n"
    "Trains the DepthNet and the PoseNet from random weights (from the seed) on a KITTI-layout\n"
    "dataset with the CoProU objective. Writes into RUN_DIR (default runs/<config stem>):\n"
    "  config.json          the resolved configuration (every key)\n"
    "  log.jsonl            one line per logged step (losses, lr, images/s) and per validation\n"
    "  initial/, final/     posenet.safetensors and depthnet.safetensors (released names)\n"
    "  checkpoints/         step_<N>.safetensors: weights, optimiser state, step (atomic)\n"
    "  --config   nested JSON; every key has a default except dataset.root (docs/training.md)\n"
    "  --set      override one key, e.g. --set dataset.root=data/synth --set steps=200\n"
    "             (the value is read as JSON when it parses, else as a string; repeatable)\n"
    "  --resume   continue from the latest checkpoint in RUN_DIR/checkpoints; the final weights\n"
    "             equal those of an uninterrupted run byte for byte (same thread count)\n"
    "  --quiet    no progress bar\n"
    "  --stop-after N  stop after step N with a checkpoint, as Ctrl-C would (to test resuming)\n"
    "Ctrl-C (SIGINT/SIGTERM) writes a checkpoint and stops; --resume continues from it.\n";

std::atomic<int> g_stop_signal{0};
extern "C" void on_stop_signal(int sig) { g_stop_signal = sig; }

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

/// `--set a.b=v`: parse v as JSON if possible, else keep it as a string.
void apply_override(nlohmann::ordered_json& j, const std::string& kv, const std::string& file) {
  const size_t eq = kv.find('=');
  if (eq == std::string::npos || eq == 0) coprou::fail("train: --set expects KEY=VALUE, got '", kv, "'");
  const std::string key = kv.substr(0, eq), text = kv.substr(eq + 1);
  nlohmann::ordered_json value;
  try {
    value = nlohmann::ordered_json::parse(text);
  } catch (const std::exception&) {
    value = text;
  }
  nlohmann::ordered_json* node = &j;
  size_t start = 0;
  for (;;) {
    const size_t dot = key.find('.', start);
    const std::string part = key.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    if (part.empty()) coprou::fail("train: --set key '", key, "' is malformed");
    if (!node->is_object()) coprou::fail(file, ": --set ", key, ": '", part, "' is inside a non-object");
    if (dot == std::string::npos) {
      (*node)[part] = value;
      return;
    }
    node = &(*node)[part];
    if (node->is_null()) *node = nlohmann::ordered_json::object();
    start = dot + 1;
  }
}

template <typename Model>
void save_network_pair(Model& model, const std::string& dir) {
  using T = float;
  fs::create_directories(dir);
  coprou::nn::save_weights<T>(model.pose, dir + "/posenet.safetensors");
  coprou::nn::save_weights<T>(model.depth, dir + "/depthnet.safetensors");
}

/// What the loop needs besides the model: the configuration, the data and the run's options.
struct Run {
  coprou::train::TrainConfig cfg;
  coprou::LossConfig loss;
  std::string run_dir, resolved;
  bool resume = false, quiet = false;
  long long stop_after = -1;
  coprou::train::KittiDataset* data = nullptr;
  coprou::train::KittiDataset* val_data = nullptr;
  coprou::train::AugmentOptions aug;
  bool augment = false;
  int64_t total_steps = 0;
};

/// The paper's DepthNet: the backbone (and the head, when the file has one) from
/// model.depth_weights. Returns what was loaded, for the log.
std::string load_vit_weights(coprou::train::VitVoModel<float>& model, const std::string& path) {
  using namespace coprou;
  const SafeTensorsFile f = read_safetensors(path);
  bool has_head = false;
  for (const auto& t : f.tensors) has_head |= t.name.rfind("depth_head.", 0) == 0;
  if (has_head) {
    nn::load_weights<float>(model.depth, f);
    return "backbone and DPT head from " + path;
  }
  auto backbone = model.depth.backbone();
  nn::load_weights<float>(backbone, f);
  return "backbone from " + path + ", DPT head random (seed)";
}

template <typename Model>
int train_loop(Model& model, Run& r);

}  // namespace

int run_train(const std::vector<std::string>& argv_in) {
  using namespace coprou;
  using T = float;
  // --set may repeat: take those out first, the rest goes through the usual parser.
  std::vector<std::string> argv, sets;
  for (size_t i = 0; i < argv_in.size(); ++i) {
    if (argv_in[i] == "--set") {
      if (i + 1 >= argv_in.size()) fail("train: option --set needs a value");
      sets.push_back(argv_in[++i]);
    } else if (argv_in[i].rfind("--set=", 0) == 0) {
      sets.push_back(argv_in[i].substr(6));
    } else {
      argv.push_back(argv_in[i]);
    }
  }
  cli::Args args("train", argv, {"config", "out", "stop-after"}, {"resume", "quiet"});
  const std::string config_path = args.require("config");
  nlohmann::ordered_json raw = train::read_config_json(config_path);
  for (const auto& s : sets) apply_override(raw, s, config_path);
  const train::TrainConfig cfg = train::config_from_json(raw, config_path);
  const LossConfig loss = cfg.loss_config();
  const std::string run_dir = args.get("out", "runs/" + fs::path(config_path).stem().string());
  bool resume = args.flag("resume");
  const bool quiet = args.flag("quiet");
  const long long stop_after = args.get_int("stop-after", -1);
  const std::string resolved = train::config_to_json(cfg).dump(2) + "\n";

#ifdef _OPENMP
  if (cfg.threads > 0) omp_set_num_threads(cfg.threads);
#endif

  // Data: everything is checked before the run directory is touched.
  train::DatasetOptions dopt;
  dopt.root = cfg.root;
  dopt.sequences = cfg.train_sequences;
  dopt.cameras = cfg.cameras;
  dopt.frame_interval = cfg.frame_interval;
  dopt.width = cfg.width;
  dopt.height = cfg.height;
  dopt.cache_bytes = size_t(cfg.cache_mib) << 20;
  train::KittiDataset data(dopt);
  std::unique_ptr<train::KittiDataset> val_data;
  if (!cfg.val_sequences.empty()) {
    train::DatasetOptions vopt = dopt;
    vopt.sequences = cfg.val_sequences;
    vopt.cameras = {2};
    vopt.frame_interval = 1;
    vopt.cache_bytes = 0;
    val_data.reset(new train::KittiDataset(vopt));
  }
  train::AugmentOptions aug;
  aug.flip = cfg.flip;
  aug.scale_crop = cfg.scale_crop;
  aug.keep_original_intrinsics = cfg.keep_original_intrinsics;
  const bool augment = cfg.flip || cfg.scale_crop > 0;
  const int64_t steps_per_epoch = (data.size() + cfg.batch_size - 1) / cfg.batch_size;
  const int64_t total_steps = cfg.epochs > 0 ? cfg.epochs * steps_per_epoch : cfg.steps;

  Run r;
  r.cfg = cfg, r.loss = loss, r.run_dir = run_dir, r.resolved = resolved;
  r.resume = resume, r.quiet = quiet, r.stop_after = stop_after;
  r.data = &data, r.val_data = val_data.get(), r.aug = aug, r.augment = augment, r.total_steps = total_steps;
  // The model, from the seed (the ViT backbone from its file); the run directory is not touched yet.
  if (cfg.vit()) {
    const auto ns = cfg.net_size();
    train::VitVoModel<T> model(cfg.pose_width, ns.first, ns.second);
    train::init_weights(model, cfg.seed);
    const std::string loaded = load_vit_weights(model, cfg.depth_weights);
    if (!quiet)
      std::cerr << "coprou train: DepthNet vits-dpt at " << ns.first << "x" << ns.second << ": " << loaded << "\n";
    return train_loop(model, r);
  }
  train::VoModel<T> model(cfg.depth_width, cfg.pose_width, 4);
  train::init_weights(model, cfg.seed);
  return train_loop(model, r);
}

namespace {

template <typename Model>
int train_loop(Model& model, Run& r) {
  using namespace coprou;
  using T = float;
  constexpr bool kVit = std::is_same<Model, train::VitVoModel<T>>::value;
  const train::TrainConfig& cfg = r.cfg;
  const LossConfig& loss = r.loss;
  const std::string& run_dir = r.run_dir;
  const std::string& resolved = r.resolved;
  bool resume = r.resume;
  const bool quiet = r.quiet;
  const long long stop_after = r.stop_after;
  train::KittiDataset& data = *r.data;
  train::KittiDataset* val_data = r.val_data;
  const train::AugmentOptions& aug = r.aug;
  const bool augment = r.augment;
  const int64_t total_steps = r.total_steps;
  // The optimiser (per-network learning rates as parameter groups).
  nn::AdamWOptions ao;
  ao.lr = cfg.lr;
  ao.weight_decay = cfg.weight_decay;
  nn::AdamW<T> opt(ao, {{"posenet/", cfg.pose_lr > 0 ? cfg.pose_lr : cfg.lr, cfg.weight_decay},
                        {"depthnet/", cfg.lr, cfg.weight_decay}});
  const nn::MultiStepFactor schedule{cfg.milestones, cfg.gamma};

  fs::create_directories(run_dir + "/checkpoints");
  const std::string log_path = run_dir + "/log.jsonl";
  int64_t step = 0;
  std::vector<std::string> ckpts = train::list_checkpoints(run_dir + "/checkpoints");
  if (resume && ckpts.empty()) {
    // Stopped (or killed) before the first checkpoint: the run restarts from its seed, which
    // draws the same initial weights, if it is this configuration's run.
    std::error_code ec;
    if (fs::exists(run_dir + "/config.json", ec)) {
      const std::string why = train::config_resume_difference(read_file_text(run_dir + "/config.json"), cfg);
      if (!why.empty()) fail(run_dir, "/config.json: the run was started with another configuration: ", why);
    }
    std::cerr << "coprou train: " << run_dir << " has no checkpoint yet; starting it from step 0\n";
    resume = false;
    fs::remove(log_path, ec);
  }
  if (resume) {
    // The newest checkpoint that reads; one that does not (a disk fault: writes are atomic) is
    // reported and the previous one is used.
    std::string ckpt;
    train::CheckpointInfo info;
    for (auto it = ckpts.rbegin(); it != ckpts.rend() && ckpt.empty(); ++it) {
      try {
        info = train::load_checkpoint(*it, model, opt);
        ckpt = *it;
      } catch (const Error& e) {
        std::cerr << "coprou train: warning: cannot resume from " << *it << " (" << e.what()
                  << "); trying the previous checkpoint\n";
      }
    }
    if (ckpt.empty()) fail(run_dir, "/checkpoints: none of the ", ckpts.size(), " checkpoints can be read");
    std::vector<std::string> added;
    const std::string why = train::config_resume_difference(info.config_json, cfg, &added);
    if (!why.empty())
      fail(ckpt, ": the checkpoint was written with another configuration: ", why, " (see ", run_dir, "/config.json)");
    if (!added.empty() && !quiet) {
      std::cerr << "coprou train: keys added since the run began, at their defaults:";
      for (const std::string& k : added) std::cerr << " " << k;
      std::cerr << "\n";
    }
    step = info.step;
    train_report::truncate_log(log_path, step);
    std::cerr << "coprou train: resuming " << run_dir << " at step " << step << "\n";
  } else {
    if (fs::exists(log_path) || !train::latest_checkpoint(run_dir + "/checkpoints").empty())
      fail(run_dir, ": already holds a run (use --resume to continue it, or --out for a new folder)");
    write_file_atomic(run_dir + "/config.json", resolved);
    save_network_pair(model, run_dir + "/initial");
    write_file_atomic(log_path, std::string());
  }

  std::signal(SIGINT, on_stop_signal);
  std::signal(SIGTERM, on_stop_signal);
  train::TrainStep<T, Model> trainer(loss), warmup_trainer(cfg.warmup_loss_config());
  trainer.sigma_grad_scale = cfg.sigma_grad_scale;
  train::Batch<T> batch;
  // vits-dpt: the frozen backbone's features of each frame, computed once and cached
  train::VitBatchFeatures<T> vit_features;
  std::unique_ptr<train::VitFeatureCache<T>> feature_cache;
  if (kVit && cfg.feature_cache == "memory") {
    train::FeatureCacheOptions fo;
    fo.memory_bytes = size_t(cfg.feature_cache_mib) << 20;
    fo.disk_bytes = size_t(cfg.feature_cache_disk_mib) << 20;
    fo.disk_dir = run_dir + "/feature_cache";
    feature_cache.reset(new train::VitFeatureCache<T>(fo));
  }
  train::SampleOrder order;
  std::vector<int64_t> indices;
  train_report::Progress progress(total_steps, cfg.batch_size, quiet || !isatty(2));
  std::ofstream log(log_path, std::ios::app);
  const auto t_start = Clock::now();
  auto checkpoint = [&](int64_t s) {
    train::CheckpointInfo info{s, cfg.seed, resolved};
    train::save_checkpoint(run_dir + "/checkpoints/" + train::checkpoint_name(s), model, opt, info);
  };
  auto validate = [&](int64_t s) {
    if (!val_data) return;
    train::ValidationOptions vo;
    vo.loss = loss;
    for (int q = 0; q < int(val_data->sequence_names().size()); ++q) {
      const train::ValidationResult res = train::validate_sequence(model, *val_data, q, vo);
      const nlohmann::ordered_json j = train_report::validation_json(res);
      log << nlohmann::ordered_json{{"step", s}, {"validation", j}}.dump() << "\n" << std::flush;
      progress.message(train_report::validation_line(s, res));
    }
  };

  // Fault injection for the tests of the non-finite guard (docs/training.md): a NaN in one
  // gradient at the listed steps (1-based), e.g. COPROU_TRAIN_INJECT_NAN=3,4.
  std::set<int64_t> inject_nan;
  if (const char* e = std::getenv("COPROU_TRAIN_INJECT_NAN")) {
    std::stringstream ss(e);
    std::string item;
    while (std::getline(ss, item, ','))
      if (!item.empty()) inject_nan.insert(parse_integer(item, "COPROU_TRAIN_INJECT_NAN"));
  }
  int64_t bad_run = 0;  // consecutive steps skipped for a non-finite loss or gradient
  std::vector<T> buffers_before;
  std::vector<int64_t> counters_before;

  bool interrupted = false;
  while (step < total_steps) {
    if (g_stop_signal || step == stop_after) {
      interrupted = true;
      break;
    }
    const double elapsed = std::chrono::duration<double>(Clock::now() - t_start).count();
    if (cfg.max_train_seconds > 0 && elapsed >= cfg.max_train_seconds) {
      progress.message("time limit of " + std::to_string(cfg.max_train_seconds) + " s reached at step " +
                       std::to_string(step));
      break;
    }
    order.batch_indices(cfg.seed, data.size(), step, cfg.batch_size, indices);
    data.load_batch(indices, augment ? &aug : nullptr, cfg.seed, step, batch);
    train::StepInputs<T> in;
    in.tgt = &batch.tgt;
    in.refs = {&batch.refs[0], &batch.refs[1]};
    in.intrinsics = &batch.intrinsics;
    if constexpr (kVit) {
      vit_features.gather(model, data, batch, feature_cache.get());
      in.features = {&vit_features.slot(0), &vit_features.slot(1), &vit_features.slot(2)};
    }
    // The BatchNorm buffers move in every forward; a skipped step puts them back (a NaN batch
    // must not poison the running statistics).
    buffers_before.clear();
    counters_before.clear();
    model.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
      if (r.kind == nn::ParamKind::buffer) buffers_before.insert(buffers_before.end(), r.value, r.value + r.size);
      if (r.kind == nn::ParamKind::counter) counters_before.push_back(*r.count);
    }));
    if (step == cfg.uncertainty_warmup_steps) warmup_trainer.release_copies();  // its network copies, if any
    const LossValues v = (step < cfg.uncertainty_warmup_steps ? warmup_trainer : trainer).run(model, in);
    if (inject_nan.count(step + 1))
      model.visit("", nn::ParamVisitor<T>([](nn::ParamRef<T>& r) {
        if (r.kind == nn::ParamKind::parameter) r.grad[0] = std::numeric_limits<T>::quiet_NaN();
      }));
    // A non-finite loss or gradient: no update (the batch counts as used), logged; after
    // max_bad_steps in a row, stop with a checkpoint of the last good state.
    const bool loss_ok = std::isfinite(v.total);
    const bool finite = loss_ok && nn::gradients_finite<T>(model);
    if (!finite) {
      size_t at = 0, ct = 0;
      model.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
        if (r.kind == nn::ParamKind::buffer) {
          std::copy(buffers_before.begin() + long(at), buffers_before.begin() + long(at) + r.size, r.value);
          at += size_t(r.size);
        }
        if (r.kind == nn::ParamKind::counter) *r.count = counters_before[ct++];
      }));
      ++bad_run;
      const std::string what = loss_ok ? "gradient" : "loss";
      log << nlohmann::ordered_json{{"step", step + 1}, {"skipped", "non-finite " + what}, {"total", v.total}}.dump()
          << "\n" << std::flush;
      progress.message("step " + std::to_string(step + 1) + " skipped: non-finite " + what + " (" +
                       std::to_string(bad_run) + " in a row)");
      if (bad_run >= cfg.max_bad_steps) {
        checkpoint(step + 1);
        fail("train: ", bad_run, " consecutive steps had a non-finite loss or gradient (up to step ", step + 1,
             "); stopped with the last good weights in ", run_dir, "/checkpoints/", train::checkpoint_name(step + 1),
             " (lower lr, set grad_clip, or check the data)");
      }
      ++step;
    } else {
      bad_run = 0;
      if (cfg.grad_clip > 0) nn::clip_grad_norm<T>(model, cfg.grad_clip);
      opt.lr_scale = schedule.factor(step);
      opt.step(model);
      ++step;
      progress.update(step, v);
      if (step % cfg.log_every == 0 || step == total_steps)
        log << train_report::step_json(step, v, opt.lr_for("depthnet/"), progress).dump() << "\n" << std::flush;
    }
    if (cfg.checkpoint_every > 0 && step % cfg.checkpoint_every == 0) checkpoint(step);
    if (cfg.validate_every > 0 && step % cfg.validate_every == 0 && step < total_steps) validate(step);
  }
  progress.finish();
  if (interrupted) {
    checkpoint(step);
    std::cerr << "coprou train: stopped at step " << step << "; checkpoint written, continue with --resume\n";
    return g_stop_signal ? 130 : 0;
  }
  checkpoint(step);
  save_network_pair(model, run_dir + "/final");
  validate(step);
  const double secs = std::chrono::duration<double>(Clock::now() - t_start).count();
  nlohmann::ordered_json summary{{"steps", step},
                                 {"train_seconds", progress.train_seconds()},
                                 {"wall_seconds", secs},
                                 {"images_per_second", progress.images_per_second()},
                                 {"samples", data.size()}};
  if (feature_cache) {
    const auto& st = feature_cache->stats();
    summary["feature_cache"] = {{"computed", st.computed},
                                {"memory_hits", st.memory_hits},
                                {"disk_hits", st.disk_hits},
                                {"memory_mib", double(st.memory_bytes) / (1 << 20)},
                                {"disk_mib", double(st.disk_bytes) / (1 << 20)}};
    feature_cache->clear_disk();
  }
  write_file_atomic(run_dir + "/train_summary.json", summary.dump(2) + "\n");
  std::cerr << "coprou train: " << step << " steps in " << progress.train_seconds() << " s; final weights in "
            << run_dir << "/final\n";
  return 0;
}

coprou::cli::Command reg("train", "train the DepthNet and PoseNet on a KITTI-layout dataset", kHelp, run_train);
}  // namespace
