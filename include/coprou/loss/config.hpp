// Every switch of the objective and the four presets of SPEC §3:
//
// | switch             | coprou-official | coprou-paper | single-uncertainty | sc-depth        |
// | sampling           | official        | exact        | official           | official        |
// | σ_eff              | combined        | combined     | single             | none            |
// | geometry weighting | sigma (const)   | plain        | sigma (const)      | plain           |
// | self-discovered    | off             | off          | off                | with gradient   |
// | auto-mask          | on              | on           | on                 | on              |
// | clamp |diff|       | no              | no           | no                 | yes             |
// | masked-mean rule   | fraction 5 %    | plain        | fraction 5 %       | count > 10000   |
// | w_p, w_g, w_s      | 1, 0.6, 0.1     | 1, 0.5, 0.1  | 1, 0.6, 0.1        | 1, 0.5, 0.1     |
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parse.hpp"
#include "coprou/geometry/warp.hpp"
#include "coprou/loss/masks.hpp"
#include "coprou/loss/photometric.hpp"
#include "coprou/loss/ssim.hpp"

namespace coprou {

/// How the geometry term is weighted: `plain` diff, or `sigma` diff·(1 − σ_eff) with the
/// factor held constant (the released CoProU code; 1 − σ_eff may be negative).
enum class GeometryWeighting { plain, sigma };
/// SC-Depth's self-discovered mask on the photometric map, r·(1 − diff): `off`, `with_gradient`
/// (released SC-Depth), or `constant` (the CoProU code's `with_mask`, detached).
enum class SelfMask { off, with_gradient, constant };

inline GeometryWeighting parse_geometry_weighting(const std::string& s) {
  if (s == "plain") return GeometryWeighting::plain;
  if (s == "sigma") return GeometryWeighting::sigma;
  fail("unknown geometry weighting '", s, "' (expected plain or sigma)");
}
inline SelfMask parse_self_mask(const std::string& s) {
  if (s == "off") return SelfMask::off;
  if (s == "with_gradient") return SelfMask::with_gradient;
  if (s == "constant") return SelfMask::constant;
  fail("unknown self-discovered mask mode '", s, "' (expected off, with_gradient or constant)");
}

struct LossConfig {
  std::string preset = "coprou-official";
  WarpOptions warp;  ///< sampling convention, rotation parameterisation, z clamp
  UncertaintyMode uncertainty = UncertaintyMode::combined;
  GeometryWeighting geometry_weighting = GeometryWeighting::sigma;
  SelfMask self_mask = SelfMask::off;
  bool auto_mask = true;
  bool clamp_l1 = false;  ///< clamp |I_t − Ĩ| to [0, 1] (SC-Depth)
  bool with_ssim = true;
  double alpha = 0.85;  ///< r = (1−α)·L1 + α·ssim_loss
  SsimOptions ssim;
  double sigma_min = 0, sigma_max = 1;  ///< clamp of the warped reference uncertainty
  double sigma_eff_min = 0;  ///< σ_eff = max(σ_eff, this); 0 (off) in every preset
  MaskedMeanOptions masked_mean;
  double w_photo = 1.0, w_geo = 0.6, w_smooth = 0.1;
  double smooth_eps = 1e-7;
  int scales = 1;  ///< pyramid levels: the objective at 1, ½, ¼ … resolution, averaged (loss/pyramid.hpp)
  /// Each pairwise term in row passes of one fused kernel (loss/fused.hpp) instead of op by op
  /// (loss/pairwise.hpp, the reference the fused kernel is tested against). The same function;
  /// the op-by-op path still runs where its intermediate maps are needed (user terms, freeze()).
  bool fused = true;

  static std::vector<std::string> preset_names() {
    return {"coprou-official", "coprou-paper", "single-uncertainty", "sc-depth"};
  }

  static LossConfig preset_config(const std::string& name) {
    LossConfig c;
    c.preset = name;
    if (name == "coprou-official") return c;
    if (name == "coprou-paper") {
      c.warp.sampling = Sampling::exact;
      c.geometry_weighting = GeometryWeighting::plain;
      c.masked_mean.rule = MaskedMeanRule::plain;
      c.w_geo = 0.5;
      return c;
    }
    if (name == "single-uncertainty") {
      c.uncertainty = UncertaintyMode::single;
      return c;
    }
    if (name == "sc-depth") {
      c.uncertainty = UncertaintyMode::none;
      c.geometry_weighting = GeometryWeighting::plain;
      c.self_mask = SelfMask::with_gradient;
      c.clamp_l1 = true;
      c.masked_mean.rule = MaskedMeanRule::count;
      c.w_geo = 0.5;
      return c;
    }
    fail("unknown loss preset '", name, "' (expected coprou-official, coprou-paper, single-uncertainty or sc-depth)");
  }

  bool uses_sigma() const { return uncertainty != UncertaintyMode::none; }

  /// Sets one switch by name (the tool's options and the trainer's config use the same keys):
  /// sampling, rotation, uncertainty, geometry_weighting, self_mask, auto_mask, clamp_l1,
  /// with_ssim, masked_mean, fraction_threshold, count_threshold, alpha, ssim_c1, ssim_c2,
  /// w_photo, w_geo, w_smooth, min_depth, scales, sigma_eff_min, fused.
  void set(const std::string& key, const std::string& value) {
    auto number = [&](double& dst) { dst = parse_number(value, "loss option " + key); };
    auto boolean = [&](bool& dst) {
      if (value == "on" || value == "true" || value == "1")
        dst = true;
      else if (value == "off" || value == "false" || value == "0")
        dst = false;
      else
        fail("loss option ", key, ": expected on/off, got '", value, "'");
    };
    if (key == "sampling")
      warp.sampling = parse_sampling(value);
    else if (key == "rotation")
      warp.rotation = parse_rotation_param(value);
    else if (key == "uncertainty")
      uncertainty = parse_uncertainty(value);
    else if (key == "geometry_weighting")
      geometry_weighting = parse_geometry_weighting(value);
    else if (key == "self_mask")
      self_mask = parse_self_mask(value);
    else if (key == "auto_mask")
      boolean(auto_mask);
    else if (key == "clamp_l1")
      boolean(clamp_l1);
    else if (key == "with_ssim")
      boolean(with_ssim);
    else if (key == "fused")
      boolean(fused);
    else if (key == "masked_mean")
      masked_mean.rule = parse_masked_mean_rule(value);
    else if (key == "fraction_threshold")
      number(masked_mean.fraction_threshold);
    else if (key == "count_threshold")
      number(masked_mean.count_threshold);
    else if (key == "alpha")
      number(alpha);
    else if (key == "ssim_c1")
      number(ssim.C1);
    else if (key == "ssim_c2")
      number(ssim.C2);
    else if (key == "w_photo")
      number(w_photo);
    else if (key == "w_geo")
      number(w_geo);
    else if (key == "w_smooth")
      number(w_smooth);
    else if (key == "sigma_eff_min") {
      number(sigma_eff_min);
      check(sigma_eff_min >= 0 && sigma_eff_min < 1, "loss option sigma_eff_min: expected 0 <= value < 1, got ", sigma_eff_min);
    } else if (key == "min_depth")
      number(warp.min_depth);
    else if (key == "scales") {
      const long long n = parse_integer(value, "loss option scales");
      check(n >= 1 && n <= 6, "loss option scales: expected 1 to 6 levels, got ", n);
      scales = static_cast<int>(n);
    } else
      fail("unknown loss option '", key, "'");
  }

  static std::vector<std::string> option_names() {
    return {
        "sampling",  "rotation",    "uncertainty",        "geometry_weighting", "self_mask", "auto_mask", "clamp_l1",
        "with_ssim", "masked_mean", "fraction_threshold", "count_threshold",    "alpha",     "ssim_c1",   "ssim_c2",
        "w_photo",   "w_geo",       "w_smooth",           "min_depth",          "scales",    "sigma_eff_min", "fused"};
  }
};

}  // namespace coprou
