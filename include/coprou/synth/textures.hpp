// Surface colours of the street's materials as functions of surface coordinates (metres) and
// the pixel footprint f (noise.hpp): asphalt with lane markings and zebra crossings, paving,
// kerbs, façades with windows, poles, bark, foliage, car paint, glass, lights and tyres.
// Colours are linear RGB in [0, 1] before lighting; --texture-scale S divides the coordinates
// (and the footprint) by S, so S > 1 gives coarser features.
#pragma once

#include <cmath>

#include "coprou/synth/noise.hpp"
#include "coprou/synth/world.hpp"

namespace coprou {
namespace synth {

namespace tex_detail {

inline Vec3d palette(const Vec3d* colours, int n, double u) { return colours[static_cast<int>(u * n) % n]; }

/// Lane markings of a street at lateral offset `lat` and position `along`, `to_junction` metres
/// from the nearest cross street's centreline (urban); returns the white coverage.
inline double urban_marks(double lat, double along, double to_junction, double hw, double f) {
  const double a = std::abs(lat);
  if (to_junction < hw) return 0;  // inside the junction: plain asphalt
  if (to_junction < hw + 3.5)      // zebra crossing: 0.5 m bars every metre across the lanes
    return a < 7 ? stripes(lat + 7.0, 1.0, 0.5, f) * interval_coverage(to_junction, hw + 0.5, hw + 3.5, f) : 0;
  if (to_junction < hw + 4.5) return interval_coverage(to_junction, hw + 3.8, hw + 4.2, f) * (lat > 0 && a < 7 ? 1 : 0);
  const double centre = interval_coverage(a, 0.08, 0.22, f);
  const double divider = interval_coverage(a, 3.43, 3.57, f) * stripes(along, 6.0, 3.0, f);
  const double edge = interval_coverage(a, 6.93, 7.07, f);
  return std::min(1.0, centre + divider + edge);
}

inline double highway_marks(double lat, double along, double f) {
  const double a = std::abs(lat);
  const double dashed = (interval_coverage(a, 3.43, 3.57, f) + interval_coverage(a, 6.93, 7.07, f)) * stripes(along, 12.0, 3.0, f);
  const double solid = interval_coverage(a, 0.55, 0.7, f) + interval_coverage(a, 10.4, 10.6, f);
  return std::min(1.0, dashed + solid);
}

}  // namespace tex_detail

/// The road plane Y = 0 at (x, z).
inline Vec3d ground_colour(const World& w, double x, double z, double fp) {
  const double S = w.params.texture_scale, xs = x / S, zs = z / S, f = fp / S;
  const uint64_t s = w.texture_seed;
  const double contrast = w.urban ? 1.0 : 0.55;  // the highway's sparse texture
  const double P = w.block_pitch, hw = w.road_half_width;
  const double dx = w.urban ? x - P * std::round(x / P) : x;
  const double dz = w.urban ? z - P * std::round(z / P) : 1e9;
  const bool on_ns = std::abs(dx) < hw, on_ew = std::abs(dz) < hw;
  const double patches = fbm(s + 11, xs, zs, 5.0, 9, 0.62, f);
  const double grain = fbm(s + 23, xs * 1.7, zs * 1.7, 0.25, 3, 0.6, f);
  if (!on_ns && !on_ew) {  // open ground beyond the generated blocks or the highway verge
    const double g = 0.5 + contrast * (0.9 * patches + 0.3 * grain);
    return Vec3d(0.30, 0.36, 0.18) * (0.6 + 0.8 * g);
  }
  const double g = 0.31 + contrast * (0.26 * patches + 0.10 * grain);
  Vec3d col(g, 0.99 * g, 1.03 * g);
  double mark = 0;
  if (!w.urban)
    mark = tex_detail::highway_marks(x, z, fp);
  else if (on_ns && !on_ew)
    mark = tex_detail::urban_marks(dx, z, std::abs(dz), hw, fp);
  else if (on_ew && !on_ns)
    mark = tex_detail::urban_marks(-dz, x, std::abs(dx), hw, fp);
  if (mark > 0) {
    const Vec3d paint = Vec3d(0.86, 0.86, 0.82) * (1 + 0.15 * grain);
    col += mark * (paint - col);
  }
  return col;
}

/// Paving slabs of the sidewalk (the top of a block slab).
inline Vec3d sidewalk_colour(const World& w, double x, double z, double fp) {
  const double S = w.params.texture_scale, xs = x / S, zs = z / S, f = fp / S;
  const double n = fbm(w.texture_seed + 31, xs, zs, 2.0, 7, 0.6, f);
  const double joints = std::min(1.0, stripes(xs, 0.6, 0.04, f) + stripes(zs, 0.6, 0.04, f));
  const Vec3d base = Vec3d(0.62, 0.59, 0.54) * (1 + 0.45 * n);
  return base + joints * (Vec3d(0.30, 0.29, 0.28) - base);
}

inline Vec3d kerb_colour(const World& w, double u, double v, double fp) {
  const double S = w.params.texture_scale;
  const double n = fbm(w.texture_seed + 37, u / S, v / S, 0.8, 6, 0.6, fp / S);
  return Vec3d(0.72, 0.71, 0.68) * (1 + 0.35 * n);
}

/// A façade at horizontal coordinate u and height v above its base; `height` of the building.
inline Vec3d facade_colour(const World& w, uint32_t id, double u, double v, double height, double fp) {
  static const Vec3d walls[8] = {{0.62, 0.32, 0.24}, {0.80, 0.74, 0.62}, {0.55, 0.55, 0.56}, {0.88, 0.86, 0.80},
                                 {0.48, 0.36, 0.28}, {0.70, 0.62, 0.45}, {0.40, 0.46, 0.50}, {0.76, 0.55, 0.40}};
  const double S = w.params.texture_scale, us = u / S, vs = v / S, f = fp / S;
  const uint64_t s = w.texture_seed;
  const double h0 = hash01(s ^ 0xFACADE, id), h1 = hash01(s ^ 0xF100, id), h2 = hash01(s ^ 0xC01, id);
  Vec3d wall = tex_detail::palette(walls, 8, h0) * (0.85 + 0.3 * h1);
  const double dirt = fbm(s + 41 + (id & 7), us, vs, 3.0, 8, 0.62, f);
  wall *= 1 + 0.45 * dirt;
  if (h2 < 0.35) wall *= 1 - 0.35 * stripes(vs, 0.075, 0.012, f);  // brick courses
  const double floor_h = 3.0 + 0.5 * h1, col_w = 2.6 + 1.2 * h2, win_w = col_w * (0.42 + 0.2 * h0);
  const double u0 = 7.3 * h1, win_h = floor_h * (0.45 + 0.15 * h2);
  const Vec3d glass_base(0.10, 0.13, 0.19);
  Vec3d col = wall;
  if (v > floor_h && v < height - 0.9) {
    const double cornice = stripes(v, floor_h, 0.22, fp);
    col += cornice * (Vec3d(0.85, 0.84, 0.8) - col);
    const double lo = 0.5 * (col_w - win_w), hi = 0.5 * (col_w + win_w);
    const double frame = grid_cells(u - u0, v, col_w, lo - 0.12, hi + 0.12, floor_h, 0.75, 0.87 + win_h, fp);
    const double glass = grid_cells(u - u0, v, col_w, lo, hi, floor_h, 0.87, 0.75 + win_h, fp);
    const double cell = std::floor((u - u0) / col_w) * 31 + std::floor(v / floor_h);
    const Vec3d glass_col = glass_base * (0.7 + 0.9 * hash01(s ^ 0x61A55, static_cast<uint64_t>(static_cast<int64_t>(cell)) ^ id)) +
                            Vec3d::Constant(0.25 * value_noise(s + 5, u / 4.0, v / 6.0));
    col += frame * (Vec3d(0.82, 0.82, 0.8) - col);
    col += glass * (glass_col - col);
  } else if (v <= floor_h && h0 > 0.4) {  // shop fronts on the ground floor
    const double glass = grid_cells(u - u0, v, 5.5, 0.4, 4.6, 1e6, 0.35, floor_h - 0.5, fp);
    const double sign = grid_cells(u - u0, v, 5.5, 0.2, 5.3, 1e6, floor_h - 0.4, floor_h - 0.05, fp);
    const Vec3d sign_col = Vec3d(hash01(s, id * 3 + 1), hash01(s, id * 3 + 2), hash01(s, id * 3 + 3)) * 0.8 + Vec3d::Constant(0.1);
    col += sign * (sign_col - col);
    col += glass * (Vec3d(0.16, 0.14, 0.12) + Vec3d::Constant(0.2 * value_noise(s + 9, u / 2.0, v)) - col);
  }
  return col;
}

inline Vec3d roof_colour(const World& w, double x, double z, double fp) {
  return Vec3d(0.28, 0.27, 0.27) * (1 + 0.4 * fbm(w.texture_seed + 43, x, z, 2.0, 6, 0.6, fp));
}

/// Cylinder surfaces: `around` is the arc length around the axis, v the height.
inline Vec3d pole_colour(const World& w, double around, double v, double fp) {
  const double n = fbm(w.texture_seed + 47, around * 4, v, 0.6, 5, 0.6, fp);
  const double band = stripes(v, 1.5, 0.08, fp);
  return Vec3d(0.50, 0.51, 0.53) * (1 + 0.3 * n - 0.3 * band);
}

inline Vec3d bark_colour(const World& w, uint32_t id, double around, double v, double fp) {
  const double n = fbm(w.texture_seed + 53 + (id & 3), around * 3, v * 0.6, 0.35, 5, 0.65, fp);
  return Vec3d(0.36, 0.26, 0.17) * (1 + 0.9 * n);
}

/// Crown of a tree at spherical surface coordinates (metres along azimuth and elevation).
inline Vec3d foliage_colour(const World& w, uint32_t id, double a, double b, double fp) {
  const double S = w.params.texture_scale;
  const double n = fbm(w.texture_seed + 59, a / S, b / S, 1.2, 7, 0.68, fp / S);
  const double tint = hash01(w.texture_seed ^ 0x7EE, id);
  return Vec3d(0.20 + 0.1 * tint, 0.38 + 0.08 * tint, 0.13) * (0.95 + 1.3 * n);
}

/// Car surfaces in the car's frame: local x lateral, z along the heading (+ front), `up`
/// the height above the road; `axis` of the face normal (0 side, 1 top, 2 ends), `sign` ±1.
inline Vec3d car_colour(const World& w, Material mat, uint32_t id, const CarShape& shape, const Vec3d& local, double up,
                        int axis, int sign, double fp) {
  static const Vec3d paints[10] = {{0.85, 0.85, 0.86}, {0.08, 0.08, 0.09}, {0.55, 0.57, 0.60}, {0.62, 0.08, 0.07},
                                   {0.10, 0.22, 0.52}, {0.12, 0.32, 0.18}, {0.86, 0.70, 0.12}, {0.35, 0.36, 0.40},
                                   {0.55, 0.35, 0.18}, {0.25, 0.55, 0.75}};
  const uint64_t s = w.texture_seed;
  const Vec3d paint = tex_detail::palette(paints, 10, hash01(s ^ 0xCA7, id));
  const double grime = fbm(s + 61 + (id & 7), local.z() + local.x(), up + local.x(), 0.8, 5, 0.6, fp);
  if (mat == Material::tyre) return Vec3d(0.05, 0.05, 0.055) * (1 + 0.6 * grime);
  const double top_body = 0.3 + shape.body_height;
  Vec3d col = paint * (1 + 0.25 * grime);
  const double hwid = 0.5 * shape.width;
  if (mat == Material::car_body) {
    if (axis == 0) {  // sides: sill, door seams, a reflection band
      col *= 1 - 0.45 * interval_coverage(up, 0.3, 0.42, fp);
      col *= 1 - 0.6 * (interval_coverage(local.z(), 0.12 * shape.length - 0.02, 0.12 * shape.length + 0.02, fp) +
                        interval_coverage(local.z(), -0.18 * shape.length - 0.02, -0.18 * shape.length + 0.02, fp));
      col += 0.12 * interval_coverage(up, top_body - 0.25, top_body - 0.15, fp) * Vec3d::Ones();
    } else if (axis == 2) {  // ends: lights, plate, grille
      const double lights = interval_coverage(std::abs(local.x()), hwid - 0.45, hwid - 0.08, fp) *
                            interval_coverage(up, top_body - 0.28, top_body - 0.1, fp);
      const Vec3d light_col = sign > 0 ? Vec3d(0.95, 0.93, 0.8) : Vec3d(0.75, 0.05, 0.04);
      col += lights * (light_col - col);
      const double plate = interval_coverage(local.x(), -0.26, 0.26, fp) * interval_coverage(up, 0.42, 0.54, fp);
      col += plate * (Vec3d(0.92, 0.92, 0.9) - col);
      if (sign > 0)
        col += 0.8 * interval_coverage(local.x(), -0.45, 0.45, fp) * interval_coverage(up, top_body - 0.3, top_body - 0.12, fp) *
               (Vec3d(0.06, 0.06, 0.06) - col);
    }
    return col;
  }
  // cabin: glass all round with pillars, roof in paint
  if (axis == 1) return col;
  const double cab_lo = top_body, cab_hi = top_body + shape.cabin_height;
  const double vband = interval_coverage(up, cab_lo + 0.06, cab_hi - 0.07, fp);
  double glass = 0;
  if (axis == 0) {
    const double zl = local.z() - shape.cabin_shift, half = 0.5 * shape.cabin_length;
    glass = vband * interval_coverage(zl, -half + 0.2, half - 0.25, fp) * (1 - interval_coverage(zl, -0.06, 0.06, fp));
  } else {
    glass = vband * interval_coverage(local.x(), -(hwid - 0.25), hwid - 0.25, fp);
  }
  const Vec3d glass_col = Vec3d(0.07, 0.09, 0.12) + Vec3d::Constant(0.18 * value_noise(s + 67, local.z() * 0.7 + local.x(), up * 2));
  return col + glass * (glass_col - col);
}

inline Vec3d barrier_colour(const World& w, double u, double v, double fp) {
  const double n = fbm(w.texture_seed + 71, u, v, 1.5, 7, 0.6, fp);
  const double reflectors = stripes(u, 4.0, 0.15, fp) * interval_coverage(v, 0.45, 0.6, fp);
  return Vec3d(0.66, 0.65, 0.62) * (1 + 0.35 * n) + reflectors * Vec3d(0.2, 0.1, -0.3);
}

/// Sky: a vertical gradient with soft clouds, a function of the ray direction only.
inline Vec3d sky_colour(const World& w, const Vec3d& dir_unit, double angular_footprint) {
  const double e = -dir_unit.y(), az = std::atan2(dir_unit.x(), dir_unit.z());
  const Vec3d horizon(0.80, 0.85, 0.90), zenith(0.36, 0.55, 0.86);
  Vec3d col = horizon + clamp01(e * 2.5) * (zenith - horizon);
  const double n = fbm(w.texture_seed + 73, az * 8, e * 16, 0.9, 5, 0.55, angular_footprint * 16);
  const double cloud = clamp01((n + 0.05) * 4);
  return col + cloud * (Vec3d(0.95, 0.95, 0.96) - col);
}

}  // namespace synth
}  // namespace coprou
