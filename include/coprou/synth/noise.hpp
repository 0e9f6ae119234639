// Procedural texture primitives for the synthetic street: lattice value noise, octave sums and
// box-filtered stripes, all pure functions of surface coordinates in metres (so a world point
// has the same colour in every frame — brightness constancy) plus the pixel footprint.
//
// Band limiting: the warp resamples images bilinearly, which reproduces a texture only if it
// carries no detail much finer than a pixel. Every pattern therefore takes the footprint f
// (metres covered by one pixel on the surface) and fades detail out before it aliases: a noise
// octave of cell size c has weight clamp((c/f − 1.5)/1.5, 0, 1), i.e. it is full above 3 px and
// gone below 1.5 px, and a stripe is the exact box filter of width f of its indicator.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "coprou/core/rng.hpp"

namespace coprou {
namespace synth {

/// Uniform [0, 1) value of a lattice cell (i, j) under `seed` (counter-based, order-free).
inline double lattice01(uint64_t seed, int64_t i, int64_t j) {
  const uint64_t index = static_cast<uint64_t>(i) * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(j) * 0xC2B2AE3D27D4EB4Full;
  return static_cast<double>(hash64(seed, index) >> 11) * (1.0 / 9007199254740992.0);
}

/// Uniform [0, 1) from a seed and one integer (object identities, colours).
inline double hash01(uint64_t seed, uint64_t i) {
  return static_cast<double>(hash64(seed, i) >> 11) * (1.0 / 9007199254740992.0);
}

/// Value noise in [0, 1] with unit cells: bilinear blend of the four corner values with the
/// quintic fade 6t⁵ − 15t⁴ + 10t³ (C² across cells, so no visible creases).
inline double value_noise(uint64_t seed, double x, double y) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t i = static_cast<int64_t>(fx), j = static_cast<int64_t>(fy);
  const double tx = x - fx, ty = y - fy;
  const double sx = tx * tx * tx * (tx * (tx * 6 - 15) + 10);
  const double sy = ty * ty * ty * (ty * (ty * 6 - 15) + 10);
  const double v00 = lattice01(seed, i, j), v10 = lattice01(seed, i + 1, j);
  const double v01 = lattice01(seed, i, j + 1), v11 = lattice01(seed, i + 1, j + 1);
  return (1 - sy) * ((1 - sx) * v00 + sx * v10) + sy * ((1 - sx) * v01 + sx * v11);
}

/// Weight of detail of size `cell` metres seen with a footprint of `footprint` metres per pixel.
inline double detail_weight(double cell, double footprint) {
  return std::min(1.0, std::max(0.0, (cell / footprint - 1.5) / 1.5));
}

/// Octave sum Σ_k g^k w_k (n_k − ½) / Σ_k g^k with cell sizes cell·2^{−k}; zero-mean, in about
/// [−½, ½]. Octaves that the footprint fades out contribute their mean (0), so distant surfaces
/// become smooth instead of aliasing.
inline double fbm(uint64_t seed, double x, double y, double cell, int octaves, double gain,
                  double footprint) {
  double sum = 0, norm = 0, amp = 1;
  for (int k = 0; k < octaves; ++k) {
    const double w = detail_weight(cell, footprint);
    norm += amp;
    if (w <= 0) {
      // the remaining octaves are finer still: only their weights enter the normalisation
      for (int r = k + 1; r < octaves; ++r) norm += (amp *= gain);
      break;
    }
    sum += amp * w * (value_noise(seed + static_cast<uint64_t>(k), x / cell + 0.37 * k, y / cell - 0.61 * k) - 0.5);
    cell *= 0.5;
    amp *= gain;
  }
  return sum / norm;
}

/// Fraction of the pixel window [u − f/2, u + f/2] inside [a, b] (the box-filtered indicator).
inline double interval_coverage(double u, double a, double b, double footprint) {
  const double lo = std::max(u - 0.5 * footprint, a), hi = std::min(u + 0.5 * footprint, b);
  return hi > lo ? (hi - lo) / footprint : 0.0;
}

/// Box-filtered periodic stripes: 1 on [0, width) + k·period. When the period is under two
/// footprints the pattern is replaced by its mean width/period (it could only alias).
inline double stripes(double u, double period, double width, double footprint) {
  if (period < 2 * footprint) return width / period;
  const double k = std::floor(u / period);
  const double local = u - k * period;  // in [0, period)
  return interval_coverage(local, 0, width, footprint) + interval_coverage(local, period, period + width, footprint) +
         interval_coverage(local, -period, -period + width, footprint);
}

/// Box-filtered rectangle cells: 1 inside [x0, x1) × [y0, y1) of every (px, py) cell.
inline double grid_cells(double u, double v, double px, double x0, double x1, double py, double y0, double y1,
                         double footprint) {
  const double cu = std::floor(u / px), cv = std::floor(v / py);
  const double lu = u - cu * px, lv = v - cv * py;
  const double a = px < 2 * footprint ? (x1 - x0) / px : interval_coverage(lu, x0, x1, footprint);
  const double b = py < 2 * footprint ? (y1 - y0) / py : interval_coverage(lv, y0, y1, footprint);
  return a * b;
}

inline double clamp01(double v) { return v < 0 ? 0 : (v > 1 ? 1 : v); }
inline double mix(double a, double b, double t) { return a + (b - a) * t; }

}  // namespace synth
}  // namespace coprou
