// Training checkpoints: one safetensors file per checkpoint, `RUN/checkpoints/step_<8 digits>.safetensors`,
// written atomically (io/file.hpp: unique temporary, fsync, rename, folder fsync), holding
//   posenet/…, depthnet/…             the model (VoModel's names; BatchNorm buffers and counters too)
//   optimizer/<param>.exp_avg|exp_avg_sq, optimizer/step     the AdamW state
// and in the metadata the step, the seed, the scalar type and the resolved configuration. The
// random state needs nothing more: the data order and every augmentation are counter-based
// functions of (seed, step) (train/dataset.hpp), so a run resumed from step s draws exactly what
// the uninterrupted run draws, and its final weights are byte-identical.
#pragma once

#include <algorithm>
#include <filesystem>
#include <map>
#include <string>
#include <type_traits>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/io/safetensors.hpp"
#include "coprou/nn/optim.hpp"
#include "coprou/nn/weights.hpp"
#include "coprou/train/model.hpp"

namespace coprou {
namespace train {

/// The model and its optimiser as one visitable module (for save_weights / load_weights).
template <typename T, typename Model = VoModel<T>>
struct TrainingState {
  Model& model;
  nn::AdamW<T>& optimizer;
  void visit(const std::string& prefix, const nn::ParamVisitor<T>& fn) {
    model.visit(prefix, fn);
    optimizer.init(model);
    optimizer.visit_state(prefix + "optimizer/", fn);
  }
};

struct CheckpointInfo {
  int64_t step = 0;
  uint64_t seed = 0;
  std::string config_json;  ///< the resolved configuration the run was started with
};

inline std::string checkpoint_name(int64_t step) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "step_%08lld.safetensors", static_cast<long long>(step));
  return buf;
}

template <typename T, typename Model>
void save_checkpoint(const std::string& path, Model& model, nn::AdamW<T>& opt, const CheckpointInfo& info) {
  TrainingState<T, Model> state{model, opt};
  const std::map<std::string, std::string> meta = {{"format", "coprou-checkpoint"},
                                                   {"version", "1"},
                                                   {"step", std::to_string(info.step)},
                                                   {"seed", std::to_string(info.seed)},
                                                   {"dtype", std::is_same<T, float>::value ? "float32" : "float64"},
                                                   {"config", info.config_json}};
  nn::save_weights<T>(state, path, std::is_same<T, float>::value ? StDtype::F32 : StDtype::F64, meta);
}

/// Loads a checkpoint into `model` and `opt` (every tensor must be there with its shape).
template <typename T, typename Model>
CheckpointInfo load_checkpoint(const std::string& path, Model& model, nn::AdamW<T>& opt) {
  const SafeTensorsFile f = read_safetensors(path);
  auto meta = [&](const char* key) -> std::string {
    auto it = f.metadata.find(key);
    if (it == f.metadata.end()) fail(path, ": not a coprou checkpoint (no '", key, "' in the metadata)");
    return it->second;
  };
  if (meta("format") != "coprou-checkpoint") fail(path, ": not a coprou checkpoint (format '", meta("format"), "')");
  const std::string dtype = std::is_same<T, float>::value ? "float32" : "float64";
  if (meta("dtype") != dtype) fail(path, ": checkpoint is ", meta("dtype"), ", this run trains in ", dtype);
  CheckpointInfo info;
  try {
    info.step = std::stoll(meta("step"));
    info.seed = std::stoull(meta("seed"));
  } catch (const std::logic_error&) {
    fail(path, ": malformed step or seed in the metadata");
  }
  info.config_json = meta("config");
  TrainingState<T, Model> state{model, opt};
  nn::LoadOptions lo;
  lo.ignore_prefix.clear();
  nn::load_weights<T>(state, f, lo);
  // AdamW counts its updates; a step skipped for a non-finite gradient made none, so the count
  // may trail the training step, never exceed it.
  if (opt.steps() > info.step || opt.steps() < 0)
    fail(path, ": optimizer/step is ", opt.steps(), " but the metadata says training step ", info.step);
  return info;
}

/// The checkpoints in `dir` (step_<N>.safetensors; temporaries of an interrupted write are not
/// listed), oldest first.
inline std::vector<std::string> list_checkpoints(const std::string& dir) {
  namespace fs = std::filesystem;
  std::vector<std::string> names;
  if (!fs::is_directory(dir)) return names;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string n = e.path().filename().string();
    if (n.size() == 25 && n.rfind("step_", 0) == 0 && n.substr(13) == ".safetensors") names.push_back(n);
  }
  std::sort(names.begin(), names.end());
  for (auto& n : names) n = (fs::path(dir) / n).string();
  return names;
}

/// The checkpoint with the highest step in `dir`, or "" when there is none.
inline std::string latest_checkpoint(const std::string& dir) {
  const std::vector<std::string> all = list_checkpoints(dir);
  return all.empty() ? std::string() : all.back();
}

}  // namespace train
}  // namespace coprou
