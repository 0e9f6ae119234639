// Random initial weights of the trained model, as `coprou train` draws them (RUN/initial/).
#pragma once

#include <cmath>
#include <string>

#include "coprou/core/rng.hpp"
#include "coprou/train/model.hpp"

namespace coprou {
namespace train {

/// Random initialisation as the released networks get it without a pretrained encoder:
/// torchvision's ResNet convs kaiming-normal (fan_out, ReLU: std = √(2/(C_out·k²))), the decoder
/// convs PyTorch's Conv2d default (weight and bias uniform in ±1/√fan_in), BatchNorm γ = 1,
/// β = 0. Each tensor draws from its own stream Rng(hash64(seed, tensor index)).
/// The same rule serves VitVoModel, whose visitor lists the PoseNet and the DPT head: the head's
/// convolutions and transposed convolutions get PyTorch's default (fan_in = size(1)·k², as
/// PyTorch computes it for both), the released head's initialisation.
template <typename T, template <typename> class Model>
void init_weights(Model<T>& model, uint64_t seed) {
  uint64_t index = 0;
  double last_fan_in = 1;
  model.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) {
    ++index;
    if (r.kind != nn::ParamKind::parameter) return;
    Rng rng(hash64(seed, index));
    if (r.shape.size() == 4) {
      last_fan_in = double(r.shape[1] * r.shape[2] * r.shape[3]);
      if (r.name.find("encoder.encoder.") != std::string::npos) {
        const double std_dev = std::sqrt(2.0 / double(r.shape[0] * r.shape[2] * r.shape[3]));
        for (int64_t i = 0; i < r.size; ++i) r.value[i] = T(std_dev * rng.normal());
      } else {
        const double bound = 1.0 / std::sqrt(last_fan_in);
        for (int64_t i = 0; i < r.size; ++i) r.value[i] = T(rng.uniform(-bound, bound));
      }
    } else if (r.name.size() > 5 && r.name.compare(r.name.size() - 5, 5, ".bias") == 0 &&
               r.name.find(".bn") == std::string::npos && r.name.find("downsample.1.") == std::string::npos) {
      const double bound = 1.0 / std::sqrt(last_fan_in);  // a conv bias follows its weight
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = T(rng.uniform(-bound, bound));
    }
  }));
}

}  // namespace train
}  // namespace coprou
