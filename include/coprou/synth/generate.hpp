// Generation of one sequence's world from its SceneParams: route, camera trajectory, city
// blocks (or the highway), street furniture, parked and moving cars. Everything draws from
// Rngs seeded by the sequence seed in a fixed order, so the world is a pure function of it.
#pragma once

#include <algorithm>
#include <cmath>
#include <set>
#include <utility>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/synth/world.hpp"

namespace coprou {
namespace synth {

namespace gen_detail {

inline double smooth_wave(double t, double period, double phase) { return std::sin(2 * M_PI * t / period + phase); }

/// Route through the grid: legs of 1–3 blocks, each ending in a left or right turn (urban), or
/// one straight road (highway). Records the junctions the route crosses.
inline void build_route(World& w, Rng& rng, double needed_length) {
  const double back = 400;  // route length before the camera start (traffic behind)
  std::vector<Vec2d> corners{Vec2d(0, -back)};
  std::vector<double> radii{0};
  if (!w.urban) {
    corners.push_back(Vec2d(0, needed_length + 2 * back));
    radii.push_back(0);
    w.route = Path(corners, radii);
    return;
  }
  const double P = w.block_pitch;
  Vec2d node(0, 0), dir(0, 1);
  double length = back;
  std::vector<Vec2d> junction_nodes{node};
  while (length < needed_length + back) {
    const int blocks = 1 + static_cast<int>(rng.below(3));
    for (int k = 1; k < blocks; ++k) junction_nodes.push_back(node + dir * (k * P));
    node += dir * (blocks * P);
    length += blocks * P;
    junction_nodes.push_back(node);
    corners.push_back(node);
    radii.push_back(rng.uniform(10, 15));
    dir = rng.uniform() < 0.5 ? right_of(dir) : Vec2d(-dir.y(), dir.x());
  }
  corners.push_back(node + dir * (needed_length + back));
  radii.push_back(0);
  w.route = Path(corners, radii);
  // arc length of each junction centre: straight-through ones lie on the path, turning ones at
  // the middle of their fillet (the point of the path nearest to the corner)
  for (const Vec2d& j : junction_nodes) {
    double best_s = 0, best_d = 1e30;
    for (double s = 0; s < w.route.length(); s += 0.5) {
      const double d = (w.route.point(s) - j).squaredNorm();
      if (d < best_d) {
        best_d = d;
        best_s = s;
      }
    }
    w.junction_s.push_back(best_s);
    w.junction_pos.push_back(j);
  }
}

/// Camera speed profile (two slow waves between min and max, capped before and in turns,
/// acceleration-limited), lane drift, and a small height/pitch/roll/yaw jitter.
inline void build_cameras(World& w, Rng& rng, double s_start) {
  const SceneParams& p = w.params;
  const double range = p.speed_max - p.speed_min;
  const double T1 = rng.uniform(120, 260), T2 = rng.uniform(40, 90), ph1 = rng.uniform(0, 6.283), ph2 = rng.uniform(0, 6.283);
  const double Tl = rng.uniform(80, 200), phl = rng.uniform(0, 6.283);
  const double pitch_amp = rng.uniform(0.003, 0.008), roll_amp = rng.uniform(0.002, 0.005);
  const double phj[4] = {rng.uniform(0, 6.283), rng.uniform(0, 6.283), rng.uniform(0, 6.283), rng.uniform(0, 6.283)};
  const double Tg = rng.uniform(150, 400), phg = rng.uniform(0, 6.283);
  double s = s_start, v = p.speed_min + 0.5 * range;
  w.cameras.resize(static_cast<size_t>(p.frames));
  w.exposure.resize(static_cast<size_t>(p.frames));
  for (int t = 0; t < p.frames; ++t) {
    const double wave = 0.5 + 0.35 * smooth_wave(t, T1, ph1) + 0.15 * smooth_wave(t, T2, ph2);
    double target = p.speed_min + range * wave;
    if (w.urban) target = std::min(target, p.speed_min + range * std::min(1.0, w.route.distance_to_arc(s) / 40.0));
    const double max_step = 0.04 * range + 0.01;
    v += std::max(-max_step, std::min(max_step, target - v));
    v = std::max(p.speed_min, std::min(p.speed_max, v));
    CameraPose& c = w.cameras[static_cast<size_t>(t)];
    c.s = s;
    const Vec2d tan = w.route.tangent(s);
    const double lateral = w.camera_lane + 0.25 * smooth_wave(t, Tl, phl);
    const Vec2d ground = w.route.point(s) + lateral * right_of(tan);
    const double height = kCameraHeight + 0.015 * smooth_wave(t, 9.1, phj[0]);
    c.p = Vec3d(ground.x(), -height, ground.y());
    const double pitch = pitch_amp * (0.6 * smooth_wave(t, 57, phj[1]) + 0.4 * smooth_wave(t, 6.7, phj[2]));
    const double roll = roll_amp * (0.6 * smooth_wave(t, 71, phj[2]) + 0.4 * smooth_wave(t, 5.3, phj[3]));
    const double yaw = std::atan2(tan.x(), tan.y()) + 0.003 * smooth_wave(t, 43, phj[3]);
    c.R = camera_rotation(yaw, pitch, roll);
    w.exposure[static_cast<size_t>(t)] = p.lighting_change ? 1.0 + 0.18 * smooth_wave(t, Tg, phg) : 1.0;
    s += v;
  }
}

/// True when a ground-plane disc (centre, radius) stays clear of every camera position.
inline bool clear_of_cameras(const World& w, const Vec2d& c, double radius) {
  for (const CameraPose& cam : w.cameras)
    if ((Vec2d(cam.p.x(), cam.p.z()) - c).squaredNorm() < radius * radius) return false;
  return true;
}

inline Prim make_box(const Vec3d& lo, const Vec3d& hi, Material side, Material top, uint32_t id) {
  Prim p;
  p.type = PrimType::box;
  p.lo = lo;
  p.hi = hi;
  p.side = side;
  p.top = top;
  p.id = id;
  return p;
}

inline void add_tree(World& w, Rng& rng, const Vec2d& at, double ground_y, uint32_t id) {
  Prim trunk;
  trunk.type = PrimType::cylinder;
  trunk.side = trunk.top = Material::bark;
  trunk.id = id;
  trunk.cx = at.x();
  trunk.cz = at.y();
  trunk.radius = rng.uniform(0.12, 0.22);
  const double h = rng.uniform(2.0, 3.2);
  trunk.y_top = ground_y - h;
  trunk.y_bottom = ground_y;
  trunk.lo = Vec3d(at.x() - trunk.radius, trunk.y_top, at.y() - trunk.radius);
  trunk.hi = Vec3d(at.x() + trunk.radius, ground_y, at.y() + trunk.radius);
  w.statics.push_back(trunk);
  Prim crown;
  crown.type = PrimType::sphere;
  crown.side = crown.top = Material::foliage;
  crown.id = id;
  crown.radius = rng.uniform(1.3, 2.2);
  crown.centre = Vec3d(at.x(), trunk.y_top - 0.6 * crown.radius, at.y());
  crown.lo = crown.centre - Vec3d::Constant(crown.radius);
  crown.hi = crown.centre + Vec3d::Constant(crown.radius);
  w.statics.push_back(crown);
  ++w.trees;
}

inline void add_pole(World& w, Rng& rng, const Vec2d& at, double ground_y, uint32_t id) {
  Prim pole;
  pole.type = PrimType::cylinder;
  pole.side = pole.top = Material::pole;
  pole.id = id;
  pole.cx = at.x();
  pole.cz = at.y();
  pole.radius = rng.uniform(0.07, 0.12);
  pole.y_top = ground_y - rng.uniform(4.5, 7.0);
  pole.y_bottom = ground_y;
  pole.lo = Vec3d(at.x() - pole.radius, pole.y_top, at.y() - pole.radius);
  pole.hi = Vec3d(at.x() + pole.radius, ground_y, at.y() + pole.radius);
  w.statics.push_back(pole);
  ++w.poles;
}

/// A row of façades along one block side: from `a` to `b` (ground points on the building line),
/// extending `inward` (unit vector into the block).
inline void building_row(World& w, Rng& rng, const Vec2d& a, const Vec2d& b, const Vec2d& inward, uint32_t& next_id) {
  const double len = (b - a).norm();
  const Vec2d along = (b - a) / len;
  double u = 0;
  while (u < len - 3) {
    if (rng.uniform() < 0.15) u += rng.uniform(2, 7);  // a gap between buildings
    double width = rng.uniform(7, 22);
    if (u + width > len) width = len - u;
    if (width < 3) break;
    const double depth = rng.uniform(8, 14), height = rng.uniform(5, 24);
    const Vec2d p0 = a + along * u, p1 = a + along * (u + width) + inward * depth;
    const Vec3d lo(std::min(p0.x(), p1.x()), -kKerbHeight - height, std::min(p0.y(), p1.y()));
    const Vec3d hi(std::max(p0.x(), p1.x()), -kKerbHeight, std::max(p0.y(), p1.y()));
    w.statics.push_back(make_box(lo, hi, Material::facade, Material::roof, next_id++));
    ++w.buildings;
    u += width;
  }
}

/// Parked cars in the parking strip of one block side, trees and poles on its sidewalk.
inline void street_side(World& w, Rng& rng, const Vec2d& a, const Vec2d& b, const Vec2d& outward, uint32_t& next_id) {
  const double len = (b - a).norm();
  const Vec2d along = (b - a) / len;
  const double yaw_along = std::atan2(along.x(), along.y());
  for (double u = 7; u < len - 7;) {  // parking: the strip centre 1.1 m off the kerb
    Rng local(hash64(w.params.seed ^ 0xCA25, next_id));
    CarShape shape = random_car_shape(local);
    if (rng.uniform() < 0.55) {
      CarPlacement pl;
      pl.pos = a + along * (u + 0.5 * shape.length) + outward * 1.1;
      pl.yaw = yaw_along + (rng.uniform() < 0.5 ? 0.0 : M_PI);
      if (clear_of_cameras(w, pl.pos, 4.0)) {
        car_prims(shape, pl, next_id, false, w.statics);
        ++w.parked_cars;
      }
    }
    ++next_id;
    u += shape.length + rng.uniform(1.0, 6.0);
  }
  for (double u = rng.uniform(2, 10); u < len - 2; u += rng.uniform(7, 16)) {
    const Vec2d at = a + along * u - outward * 1.0;  // 1 m inside the kerb
    if (!clear_of_cameras(w, at, 3.0)) continue;
    if (rng.uniform() < 0.6)
      add_tree(w, rng, at, -kKerbHeight, next_id++);
    else if (rng.uniform() < 0.5)
      add_pole(w, rng, at, -kKerbHeight, next_id++);
  }
}

inline void build_blocks(World& w) {
  const double P = w.block_pitch, hw = w.road_half_width, walk = 4.0;
  std::set<std::pair<int64_t, int64_t>> cells;
  const double s0 = w.cameras.front().s - 60, s1 = w.cameras.back().s + 220;
  for (double s = s0; s <= s1; s += 10) {
    const Vec2d q = w.route.point(s);
    const int64_t i = static_cast<int64_t>(std::floor(q.x() / P)), j = static_cast<int64_t>(std::floor(q.y() / P));
    for (int64_t di = -1; di <= 1; ++di)
      for (int64_t dj = -1; dj <= 1; ++dj) cells.insert({i + di, j + dj});
  }
  for (const auto& cell : cells) {
    // each block from its own stream: the same block looks the same whatever else is generated
    Rng brng(hash64(w.params.seed ^ 0xB10C, static_cast<uint64_t>(cell.first * 1000003 + cell.second)));
    uint32_t next_id = static_cast<uint32_t>(hash64(w.params.seed, static_cast<uint64_t>(cell.first * 7919 + cell.second)));
    const double x0 = cell.first * P + hw, x1 = (cell.first + 1) * P - hw;
    const double z0 = cell.second * P + hw, z1 = (cell.second + 1) * P - hw;
    w.statics.push_back(make_box(Vec3d(x0, -kKerbHeight, z0), Vec3d(x1, 0, z1), Material::kerb, Material::sidewalk, next_id++));
    const double bx0 = x0 + walk, bx1 = x1 - walk, bz0 = z0 + walk, bz1 = z1 - walk, dmax = 14;
    building_row(w, brng, Vec2d(bx0, bz0), Vec2d(bx1, bz0), Vec2d(0, 1), next_id);
    building_row(w, brng, Vec2d(bx1, bz1), Vec2d(bx0, bz1), Vec2d(0, -1), next_id);
    building_row(w, brng, Vec2d(bx0, bz1 - dmax), Vec2d(bx0, bz0 + dmax), Vec2d(1, 0), next_id);
    building_row(w, brng, Vec2d(bx1, bz0 + dmax), Vec2d(bx1, bz1 - dmax), Vec2d(-1, 0), next_id);
    street_side(w, brng, Vec2d(x0, z0), Vec2d(x1, z0), Vec2d(0, -1), next_id);
    street_side(w, brng, Vec2d(x1, z1), Vec2d(x0, z1), Vec2d(0, 1), next_id);
    street_side(w, brng, Vec2d(x0, z1), Vec2d(x0, z0), Vec2d(-1, 0), next_id);
    street_side(w, brng, Vec2d(x1, z0), Vec2d(x1, z1), Vec2d(1, 0), next_id);
  }
}

/// Highway: barriers along both edges and the median, sparse trees and distant sheds.
inline void build_highway(World& w, Rng& rng) {
  const double z0 = w.cameras.front().s - 450, z1 = w.cameras.back().s + 300, hw = w.road_half_width;
  uint32_t id = 1;
  for (double side : {-1.0, 1.0})
    w.statics.push_back(make_box(Vec3d(side > 0 ? hw + 0.3 : -hw - 0.5, -0.75, z0), Vec3d(side > 0 ? hw + 0.5 : -hw - 0.3, 0, z1),
                                 Material::barrier, Material::barrier, id++));
  w.statics.push_back(make_box(Vec3d(-0.25, -0.85, z0), Vec3d(0.25, 0, z1), Material::barrier, Material::barrier, id++));
  for (double z = z0; z < z1; z += rng.uniform(15, 45)) {
    const double side = rng.uniform() < 0.5 ? -1 : 1;
    const double x = side * rng.uniform(hw + 6, hw + 40);
    if (rng.uniform() < 0.75) {
      add_tree(w, rng, Vec2d(x, z), 0.0, id++);
    } else {
      const double wd = rng.uniform(8, 20), dp = rng.uniform(8, 20), h = rng.uniform(4, 9);
      const double xs = side * (hw + rng.uniform(30, 60));
      w.statics.push_back(make_box(Vec3d(xs - 0.5 * wd, -h, z), Vec3d(xs + 0.5 * wd, 0, z + dp), Material::facade, Material::roof, id++));
      ++w.buildings;
    }
  }
}

/// True when car `m` keeps ≥ `gap` metres (centre to centre) from the cameras and from every car
/// in `others` at every frame.
inline bool traffic_clear(const World& w, const MovingCar& m, const std::vector<MovingCar>& others) {
  for (int t = 0; t < w.params.frames; ++t) {
    const CarPlacement a = w.place(m, t);
    const Vec3d& cp = w.cameras[static_cast<size_t>(t)].p;
    if ((a.pos - Vec2d(cp.x(), cp.z())).norm() < 4.0) return false;
    for (const MovingCar& o : others)
      if ((w.place(o, t).pos - a.pos).norm() < 6.0) return false;
  }
  return true;
}

inline void build_traffic(World& w, Rng& rng) {
  const SceneParams& p = w.params;
  if (p.moving_objects <= 0) return;
  const double v_mid = 0.5 * (p.speed_min + p.speed_max);
  // lanes (offset right of the route centreline, direction) other than the camera's
  std::vector<std::pair<double, int>> lanes;
  if (w.urban)
    lanes = {{5.25, 1}, {-1.75, -1}, {-5.25, -1}};
  else
    lanes = {{1.75, 1}, {8.75, 1}, {-1.75, -1}, {-5.25, -1}, {-8.75, -1}};
  std::vector<int> per_lane(lanes.size(), 0);
  for (int k = 0; k < p.moving_objects; ++k) ++per_lane[static_cast<size_t>(k) % lanes.size()];
  uint32_t id = 0x40000000u;
  for (size_t l = 0; l < lanes.size(); ++l) {
    // one speed per lane, so cars of a lane keep their spacing and never run into each other
    const double factor = lanes[l].second > 0 ? (rng.uniform() < 0.5 ? rng.uniform(0.45, 0.75) : rng.uniform(1.3, 1.6))
                                              : rng.uniform(0.7, 1.3);
    const double speed = v_mid * factor;
    const int n = per_lane[l];
    const double slot = kTrafficWindow / std::max(1, n);
    for (int k = 0; k < n; ++k) {
      MovingCar m;
      m.lane_offset = lanes[l].first;
      m.direction = lanes[l].second;
      m.speed = speed;
      m.phase = w.cameras.front().s - kTrafficWindowBehind + slot * (k + rng.uniform(0.0, 0.4));
      m.id = id++;
      m.shape = random_car_shape(rng);
      w.movers.push_back(m);
    }
  }
  if (!w.urban) return;
  // crossing traffic: at each junction the camera reaches, cars that cross its path ahead of it
  const int per_junction = std::max(1, p.moving_objects / 4);
  const double s_first = w.cameras.front().s, s_last = w.cameras.back().s;
  for (size_t jn = 0; jn < w.junction_s.size(); ++jn) {
    const double sj = w.junction_s[jn];
    if (sj < s_first + 10 || sj > s_last + 40) continue;
    const Vec2d centre = w.junction_pos[jn];
    // the cross street is perpendicular to the route where it enters the junction
    const Vec2d in_dir = w.route.tangent(sj - 25);
    for (int k = 0; k < per_junction; ++k) {
      for (int attempt = 0; attempt < 8; ++attempt) {
        MovingCar m;
        m.crossing = true;
        m.heading = (rng.uniform() < 0.5 ? 1.0 : -1.0) * right_of(in_dir);
        m.lane_offset = rng.uniform() < 0.5 ? 1.75 : 5.25;
        m.speed = rng.uniform(0.6, 1.3);
        m.origin = centre + m.lane_offset * right_of(m.heading);
        // it is at the junction centre when the camera is d metres before it
        const double d = rng.uniform(12, 45);
        int tc = 0;
        while (tc + 1 < p.frames && w.cameras[static_cast<size_t>(tc)].s < sj - d) ++tc;
        m.t0 = tc + rng.uniform(-3.0, 3.0);
        m.id = id++;
        m.shape = random_car_shape(rng);
        if (traffic_clear(w, m, w.movers)) {
          w.movers.push_back(m);
          break;
        }
      }
    }
  }
}

}  // namespace gen_detail

/// The whole world of one sequence.
inline World generate_world(const SceneParams& params) {
  World w;
  w.params = params;
  w.urban = !params.highway;
  Rng rng(params.seed);
  w.texture_seed = hash64(params.seed, 0x7E57);
  if (w.urban) {
    w.block_pitch = rng.uniform(80, 110);
    w.road_half_width = 9;
    w.camera_lane = 1.75;
  } else {
    w.block_pitch = 1e9;
    w.road_half_width = 13;
    w.camera_lane = 5.25;
  }
  const double travel = params.frames * params.speed_max;
  gen_detail::build_route(w, rng, travel + 600);
  const double s_start = 400 - (w.urban ? 0.5 * w.block_pitch : 0.0);
  gen_detail::build_cameras(w, rng, s_start);
  if (w.urban)
    gen_detail::build_blocks(w);
  else
    gen_detail::build_highway(w, rng);
  gen_detail::build_traffic(w, rng);
  return w;
}

}  // namespace synth
}  // namespace coprou
