// The training configuration: a nested JSON object validated on load. Unknown keys, wrong types
// and out-of-range values are one-line errors naming the file and the key (`dataset.widht`);
// every key has a default except `dataset.root`. `to_json` writes the resolved configuration
// (every key, defaults filled in), which `from_json` reads back to the same values.
//
//   {"dataset": {"root": "data/synth", "train_sequences": ["00"], "val_sequences": ["01"],
//                "width": 104, "height": 32, "frame_interval": 1, "cameras": [2], "cache_mib": 2048},
//    "seed": 0, "batch_size": 4, "steps": 1000, "epochs": 0, "checkpoint_every": 500,
//    "validate_every": 500, "log_every": 1, "preset": "coprou-official", "threads": 0,
//    "lr": 1e-4, "pose_lr": 0, "weight_decay": 0, "grad_clip": 0, "max_train_seconds": 0,
//    "max_bad_steps": 5,
//    "lr_schedule": {"milestones": [], "gamma": 0.5},
//    "augment": {"flip": true, "scale_crop": 0.15, "keep_original_intrinsics": false},
//    "loss": {"scales": 1, …any LossConfig option…},
//    "model": {"depth_width": 1.0, "pose_width": 1.0, "depth_arch": "resnet", "depth_weights": "",
//              "net_short_side": 256, "net_width": 0, "net_height": 0, "feature_cache": "memory",
//              "feature_cache_mib": 2048, "feature_cache_disk_mib": 0}}
// model.depth_arch "vits-dpt" trains the paper's DepthNet: the frozen ViT-S/14 from
// model.depth_weights (`pretrained.*`; `depth_head.*` too if the head should start from it),
// input net_width×net_height (0: the released resize of the training size, multiples of 14 with
// the short side at least net_short_side = S; 416×128 → 826×266 with the released S = 256), the
// DPT head trained, the backbone's features cached (train/vit_features.hpp).
#pragma once

#include <cmath>
#include <cstdint>
#include <functional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "coprou/core/error.hpp"
#include "coprou/io/file.hpp"
#include "coprou/io/image_prep_vit.hpp"
#include "coprou/loss/config.hpp"

namespace coprou {
namespace train {

struct TrainConfig {
  // dataset
  std::string root;
  std::vector<std::string> train_sequences{"00"}, val_sequences;
  int width = 416, height = 128, frame_interval = 1;
  std::vector<int> cameras{2};
  int64_t cache_mib = 2048;
  // run
  uint64_t seed = 0;
  int batch_size = 4;
  int64_t steps = 1000, epochs = 0;  ///< epochs > 0 overrides steps (epochs × ⌈samples / batch⌉)
  int64_t checkpoint_every = 500, validate_every = 500, log_every = 1;
  int threads = 0;                  ///< 0: OMP_NUM_THREADS / all cores
  double max_train_seconds = 0;     ///< > 0: stop (with a checkpoint) after this much training time
  int64_t max_bad_steps = 5;        ///< consecutive steps with a non-finite loss or gradient before stopping
  // optimiser (the release's defaults: AdamW lr 1e-4, betas (0.9, 0.999), weight decay 0)
  double lr = 1e-4, pose_lr = 0;    ///< pose_lr 0: the PoseNet uses lr too
  double weight_decay = 0, grad_clip = 0;
  std::vector<int64_t> milestones;  ///< lr × gamma at each milestone step
  double gamma = 0.5;
  // augmentation
  bool flip = true;
  double scale_crop = 0.15;
  bool keep_original_intrinsics = false;
  // objective and model
  std::string preset = "coprou-official";
  nlohmann::ordered_json loss_overrides = nlohmann::ordered_json::object();
  double depth_width = 1.0, pose_width = 1.0;
  std::string depth_arch = "resnet";  ///< resnet | vits-dpt
  std::string depth_weights;          ///< vits-dpt: the backbone's weights (safetensors)
  int net_short_side = 256;           ///< vits-dpt: S of the released resize (io/image_prep_vit.hpp)
  int net_width = 0, net_height = 0;  ///< vits-dpt: the backbone's input size; 0 = the released rule
  /// The backbone's input size [W, H].
  std::pair<int, int> net_size() const {
    return net_width > 0 ? std::make_pair(net_width, net_height) : vit_net_size(width, height, net_short_side);
  }
  std::string feature_cache = "memory";  ///< vits-dpt: memory | off
  int64_t feature_cache_mib = 2048, feature_cache_disk_mib = 0;
  bool vit() const { return depth_arch == "vits-dpt"; }
  /// The first N steps train without uncertainty (σ_eff `none`, plain geometry weighting), then
  /// the preset's σ_eff: from random weights Σ → 0 otherwise drags the shared decoder into a
  /// saturated, constant depth within a few dozen steps (docs/training.md).
  int64_t uncertainty_warmup_steps = 0;
  /// Scale of the gradient Σ sends into the DepthNet's shared layers (TrainStep::sigma_grad_scale).
  double sigma_grad_scale = 1.0;

  /// The loss of the warm-up steps: the configured one without uncertainty.
  LossConfig warmup_loss_config() const {
    LossConfig c = loss_config();
    c.uncertainty = UncertaintyMode::none;
    c.geometry_weighting = GeometryWeighting::plain;
    return c;
  }

  /// The preset with every `loss.*` override applied.
  LossConfig loss_config() const {
    LossConfig c = LossConfig::preset_config(preset);
    for (auto it = loss_overrides.begin(); it != loss_overrides.end(); ++it) c.set(it.key(), loss_value_text(it.value()));
    return c;
  }

  static std::string loss_value_text(const nlohmann::ordered_json& v) {
    if (v.is_boolean()) return v.get<bool>() ? "on" : "off";
    if (v.is_string()) return v.get<std::string>();
    if (v.is_number_integer()) return std::to_string(v.get<long long>());
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.17g", v.get<double>());
    return buf;
  }
};

namespace config_detail {

/// Reads one object, remembering which keys were used, so leftovers are reported.
class Section {
 public:
  Section(const std::string& file, const std::string& path, const nlohmann::ordered_json& j) : file_(file), path_(path), j_(j) {
    if (!j.is_object()) fail(file_, ": '", path_.empty() ? "(top level)" : path_, "' must be an object");
  }
  std::string key(const std::string& k) const { return path_.empty() ? k : path_ + "." + k; }
  const nlohmann::ordered_json* find(const std::string& k) {
    used_.insert(k);
    auto it = j_.find(k);
    return it == j_.end() ? nullptr : &*it;
  }
  [[noreturn]] void bad(const std::string& k, const std::string& what) const { fail(file_, ": key '", key(k), "' ", what); }

  void str(const std::string& k, std::string& dst) {
    if (auto v = find(k)) {
      if (!v->is_string()) bad(k, "must be a string");
      dst = v->get<std::string>();
    }
  }
  void boolean(const std::string& k, bool& dst) {
    if (auto v = find(k)) {
      if (!v->is_boolean()) bad(k, "must be true or false");
      dst = v->get<bool>();
    }
  }
  template <typename I>
  void integer(const std::string& k, I& dst, long long lo, long long hi) {
    if (auto v = find(k)) {
      if (!v->is_number_integer()) bad(k, "must be an integer");
      const long long x = v->get<long long>();
      if (x < lo || x > hi) bad(k, "must be between " + std::to_string(lo) + " and " + std::to_string(hi) + " (got " + std::to_string(x) + ")");
      dst = static_cast<I>(x);
    }
  }
  void number(const std::string& k, double& dst, double lo, double hi) {
    if (auto v = find(k)) {
      if (!v->is_number()) bad(k, "must be a number");
      const double x = v->get<double>();
      if (!std::isfinite(x) || x < lo || x > hi) {
        std::ostringstream os;
        os << "must be between " << lo << " and " << hi << " (got " << x << ")";
        bad(k, os.str());
      }
      dst = x;
    }
  }
  void strings(const std::string& k, std::vector<std::string>& dst) {
    if (auto v = find(k)) {
      if (!v->is_array()) bad(k, "must be a list of strings");
      dst.clear();
      for (const auto& e : *v) {
        if (!e.is_string()) bad(k, "must be a list of strings");
        dst.push_back(e.get<std::string>());
      }
    }
  }
  template <typename I>
  void integers(const std::string& k, std::vector<I>& dst, long long lo, long long hi) {
    if (auto v = find(k)) {
      if (!v->is_array()) bad(k, "must be a list of integers");
      dst.clear();
      for (const auto& e : *v) {
        if (!e.is_number_integer() || e.get<long long>() < lo || e.get<long long>() > hi)
          bad(k, "must be a list of integers between " + std::to_string(lo) + " and " + std::to_string(hi));
        dst.push_back(static_cast<I>(e.get<long long>()));
      }
    }
  }
  Section sub(const std::string& k) {
    static const nlohmann::ordered_json empty = nlohmann::ordered_json::object();
    const nlohmann::ordered_json* v = find(k);
    if (v && !v->is_object()) bad(k, "must be an object");
    return Section(file_, key(k), v ? *v : empty);
  }
  void finish() const {
    for (auto it = j_.begin(); it != j_.end(); ++it)
      if (!used_.count(it.key())) fail(file_, ": unknown key '", key(it.key()), "'");
  }
  const nlohmann::ordered_json& json() const { return j_; }

 private:
  std::string file_, path_;
  const nlohmann::ordered_json& j_;
  std::set<std::string> used_;
};

}  // namespace config_detail

/// Validates and reads a configuration; `file` names it in errors.
inline TrainConfig config_from_json(const nlohmann::ordered_json& j, const std::string& file) {
  using config_detail::Section;
  TrainConfig c;
  Section top(file, "", j);
  {
    Section d = top.sub("dataset");
    d.str("root", c.root);
    if (c.root.empty()) fail(file, ": key 'dataset.root' is required (the folder with sequences/)");
    d.strings("train_sequences", c.train_sequences);
    d.strings("val_sequences", c.val_sequences);
    if (c.train_sequences.empty()) d.bad("train_sequences", "must name at least one sequence");
    d.integer("width", c.width, 16, 4096);
    d.integer("height", c.height, 16, 4096);
    d.integer("frame_interval", c.frame_interval, 1, 100);
    d.integers("cameras", c.cameras, 2, 3);
    if (c.cameras.empty()) d.bad("cameras", "must name camera 2 and/or 3");
    d.integer("cache_mib", c.cache_mib, 0, 1 << 20);
    d.finish();
  }
  top.integer("seed", c.seed, 0, (1ll << 62));
  top.integer("batch_size", c.batch_size, 1, 1024);
  top.integer("steps", c.steps, 0, 1ll << 40);
  top.integer("epochs", c.epochs, 0, 100000);
  top.integer("checkpoint_every", c.checkpoint_every, 0, 1ll << 40);
  top.integer("validate_every", c.validate_every, 0, 1ll << 40);
  top.integer("log_every", c.log_every, 1, 1ll << 40);
  top.integer("threads", c.threads, 0, 1024);
  top.integer("uncertainty_warmup_steps", c.uncertainty_warmup_steps, 0, 1ll << 40);
  top.number("sigma_grad_scale", c.sigma_grad_scale, 0, 1);
  top.number("max_train_seconds", c.max_train_seconds, 0, 1e9);
  top.integer("max_bad_steps", c.max_bad_steps, 1, 1ll << 40);
  top.number("lr", c.lr, 0, 1);
  top.number("pose_lr", c.pose_lr, 0, 1);
  top.number("weight_decay", c.weight_decay, 0, 10);
  top.number("grad_clip", c.grad_clip, 0, 1e9);
  top.str("preset", c.preset);
  {
    bool known = false;
    for (const auto& p : LossConfig::preset_names()) known |= p == c.preset;
    if (!known) top.bad("preset", "must be one of coprou-official, coprou-paper, single-uncertainty, sc-depth (got '" + c.preset + "')");
  }
  {
    Section s = top.sub("lr_schedule");
    s.integers("milestones", c.milestones, 1, 1ll << 40);
    s.number("gamma", c.gamma, 0, 1);
    s.finish();
  }
  {
    Section a = top.sub("augment");
    a.boolean("flip", c.flip);
    a.number("scale_crop", c.scale_crop, 0, 1);
    a.boolean("keep_original_intrinsics", c.keep_original_intrinsics);
    a.finish();
  }
  {
    Section m = top.sub("model");
    m.number("depth_width", c.depth_width, 0.01, 4);
    m.number("pose_width", c.pose_width, 0.01, 4);
    m.str("depth_arch", c.depth_arch);
    if (c.depth_arch != "resnet" && c.depth_arch != "vits-dpt")
      m.bad("depth_arch", "must be resnet or vits-dpt (got '" + c.depth_arch + "')");
    m.str("depth_weights", c.depth_weights);
    if (c.vit() && c.depth_weights.empty())
      m.bad("depth_weights", "is required with depth_arch vits-dpt (the ViT-S/14 backbone's weights, safetensors "
                             "with the released names pretrained.*; tools/convert_checkpoint.py converts a .pth)");
    m.integer("net_short_side", c.net_short_side, 14, 4096);
    m.integer("net_width", c.net_width, 0, 4096);
    m.integer("net_height", c.net_height, 0, 4096);
    if (c.net_width % 14) m.bad("net_width", "must be a multiple of 14 (or 0)");
    if (c.net_height % 14) m.bad("net_height", "must be a multiple of 14 (or 0)");
    if ((c.net_width == 0) != (c.net_height == 0)) m.bad("net_width", "and model.net_height must both be 0 or both set");
    m.str("feature_cache", c.feature_cache);
    if (c.feature_cache != "memory" && c.feature_cache != "off")
      m.bad("feature_cache", "must be memory or off (got '" + c.feature_cache + "')");
    m.integer("feature_cache_mib", c.feature_cache_mib, 0, 1 << 24);
    m.integer("feature_cache_disk_mib", c.feature_cache_disk_mib, 0, 1 << 24);
    m.finish();
  }
  {
    Section l = top.sub("loss");
    LossConfig probe = LossConfig::preset_config(c.preset);
    const auto names = LossConfig::option_names();
    for (auto it = l.json().begin(); it != l.json().end(); ++it) {
      bool known = false;
      for (const auto& n : names) known |= n == it.key();
      if (!known) fail(file, ": unknown key 'loss.", it.key(), "'");
      if (!(it.value().is_string() || it.value().is_number() || it.value().is_boolean()))
        l.bad(it.key(), "must be a string, a number or true/false");
      l.find(it.key());
      try {
        probe.set(it.key(), TrainConfig::loss_value_text(it.value()));
      } catch (const Error& e) {
        fail(file, ": key 'loss.", it.key(), "': ", e.what());
      }
      c.loss_overrides[it.key()] = it.value();
    }
    l.finish();
  }
  if (c.vit() && c.feature_cache != "off" && c.scale_crop > 0)
    fail(file, ": key 'augment.scale_crop' must be 0 with model.depth_arch vits-dpt and its feature cache (a scaled "
         "crop changes the image, so the backbone's features could not be reused); or set model.feature_cache to \"off\"");
  top.finish();
  return c;
}

/// JSON text, parsed (one-line error naming the file `path` otherwise).
inline nlohmann::ordered_json parse_config_json(const std::string& text, const std::string& path) {
  try {
    return nlohmann::ordered_json::parse(text);
  } catch (const std::exception& e) {
    std::string msg = e.what();
    for (char& ch : msg)
      if (ch == '\n') ch = ' ';
    fail(path, ": not valid JSON (", msg, ")");
  }
}

/// The JSON text of a configuration file, parsed.
inline nlohmann::ordered_json read_config_json(const std::string& path) {
  return parse_config_json(read_file_text(path), path);
}

inline TrainConfig read_config(const std::string& path) { return config_from_json(read_config_json(path), path); }

/// Every key with its resolved value.
inline nlohmann::ordered_json config_to_json(const TrainConfig& c) {
  nlohmann::ordered_json j;
  j["dataset"] = {{"root", c.root},
                  {"train_sequences", c.train_sequences},
                  {"val_sequences", c.val_sequences},
                  {"width", c.width},
                  {"height", c.height},
                  {"frame_interval", c.frame_interval},
                  {"cameras", c.cameras},
                  {"cache_mib", c.cache_mib}};
  j["seed"] = c.seed;
  j["batch_size"] = c.batch_size;
  j["steps"] = c.steps;
  j["epochs"] = c.epochs;
  j["checkpoint_every"] = c.checkpoint_every;
  j["validate_every"] = c.validate_every;
  j["log_every"] = c.log_every;
  j["threads"] = c.threads;
  j["uncertainty_warmup_steps"] = c.uncertainty_warmup_steps;
  j["sigma_grad_scale"] = c.sigma_grad_scale;
  j["max_train_seconds"] = c.max_train_seconds;
  j["max_bad_steps"] = c.max_bad_steps;
  j["preset"] = c.preset;
  j["lr"] = c.lr;
  j["pose_lr"] = c.pose_lr;
  j["weight_decay"] = c.weight_decay;
  j["grad_clip"] = c.grad_clip;
  j["lr_schedule"] = {{"milestones", c.milestones}, {"gamma", c.gamma}};
  j["augment"] = {{"flip", c.flip}, {"scale_crop", c.scale_crop}, {"keep_original_intrinsics", c.keep_original_intrinsics}};
  j["loss"] = c.loss_overrides;
  j["model"] = {{"depth_width", c.depth_width},     {"pose_width", c.pose_width},
                {"depth_arch", c.depth_arch},       {"depth_weights", c.depth_weights},
                {"net_short_side", c.net_short_side}, {"net_width", c.net_width},
                {"net_height", c.net_height},
                {"feature_cache", c.feature_cache}, {"feature_cache_mib", c.feature_cache_mib},
                {"feature_cache_disk_mib", c.feature_cache_disk_mib}};
  return j;
}

/// Whether a run whose resolved configuration was `stored` (config.json, or a checkpoint's copy)
/// can go on under `current`: every key both have must hold the same value, and a key `stored`
/// lacks (added to coprou after the run began) must hold its default, as the run then used it
/// (a key `stored` has and `current` lacks is no longer known: not resumable). Returns "" when
/// it can, else the first key that differs and why; `added` gets the keys taken at their default.
inline std::string config_resume_difference(const std::string& stored, const TrainConfig& current,
                                            std::vector<std::string>* added = nullptr) {
  nlohmann::ordered_json old;
  try {
    old = nlohmann::ordered_json::parse(stored);
  } catch (const std::exception&) {
    return "the stored configuration is not JSON";
  }
  const nlohmann::ordered_json now = config_to_json(current), defaults = config_to_json(TrainConfig{});
  std::string why;
  // a key is a leaf unless both sides hold an object there (`loss` holds free-form overrides)
  std::function<void(const nlohmann::ordered_json&, const nlohmann::ordered_json&, const nlohmann::ordered_json*,
                     const std::string&)>
      walk = [&](const nlohmann::ordered_json& a, const nlohmann::ordered_json& b, const nlohmann::ordered_json* d,
                 const std::string& prefix) {
        for (auto it = b.begin(); it != b.end() && why.empty(); ++it) {
          const std::string key = prefix + it.key();
          const nlohmann::ordered_json* dk = d && d->is_object() && d->contains(it.key()) ? &d->at(it.key()) : nullptr;
          if (!a.contains(it.key())) {
            if (!dk || *dk != it.value())
              why = "'" + key + "' is " + it.value().dump() + ", and the run began before the key existed (so at " +
                    (dk ? dk->dump() : std::string("no value")) + ")";
            else if (added)
              added->push_back(key);
          } else if (a.at(it.key()).is_object() && it.value().is_object() && key != "loss") {
            walk(a.at(it.key()), it.value(), dk, key + ".");
          } else if (a.at(it.key()) != it.value()) {
            why = "'" + key + "' was " + a.at(it.key()).dump() + ", now " + it.value().dump();
          }
        }
        for (auto it = a.begin(); it != a.end() && why.empty(); ++it)
          if (!b.contains(it.key())) why = "'" + prefix + it.key() + "' is no longer a configuration key";
      };
  if (!old.is_object()) return "the stored configuration is not a JSON object";
  walk(old, now, &defaults, "");
  return why;
}

}  // namespace train
}  // namespace coprou
