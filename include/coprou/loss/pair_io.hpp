// The inputs, gradient destinations and statistics of one pairwise term L(T ← S), shared by the
// op-by-op term (loss/pairwise.hpp) and the fused one (loss/fused.hpp).
#pragma once

#include "coprou/core/tensor.hpp"
#include "coprou/loss/masks.hpp"

namespace coprou {

template <typename T>
struct PairwiseInputs {
  const Tensor4<T>* tgt_img = nullptr;     ///< [B,3,H,W] I_T
  const Tensor4<T>* ref_img = nullptr;     ///< [B,3,H,W] I_S
  const Tensor4<T>* tgt_depth = nullptr;   ///< [B,1,H,W] D_T
  const Tensor4<T>* ref_depth = nullptr;   ///< [B,1,H,W] D_S
  const Tensor4<T>* tgt_sigma = nullptr;   ///< [B,1,H,W] Σ_T (unused without uncertainty)
  const Tensor4<T>* ref_sigma = nullptr;   ///< [B,1,H,W] Σ_S (read only in `combined`)
  const Tensor2<T>* pose = nullptr;        ///< [B,6] T → S
  const Tensor3<T>* intrinsics = nullptr;  ///< [B,3,3]
};

/// Gradient destinations (accumulated; any may be null).
template <typename T>
struct PairwiseGrads {
  Tensor4<T>* tgt_depth = nullptr;
  Tensor4<T>* ref_depth = nullptr;
  Tensor4<T>* tgt_sigma = nullptr;
  Tensor4<T>* ref_sigma = nullptr;
  Tensor2<T>* pose = nullptr;
};

struct PairwiseStats {
  double photometric = 0, geometry = 0;
  MaskedMean photo_mean, geo_mean;
  double valid_inbounds = 0;  ///< in-image count before the auto-mask
};

}  // namespace coprou
