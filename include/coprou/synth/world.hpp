// The synthetic street world of one sequence: scene parameters, the static primitives (block
// slabs with sidewalks, buildings, poles, trees, parked cars, highway barriers), the moving
// cars with their motion as pure functions of the frame index, and the camera trajectory.
//
// Frames: world X right, Y down, Z forward at the start (the camera's axes), ground Y = 0.
// Urban streets lie on the grid x = i·P, z = j·P; the road spans |offset| < road_half_width,
// beyond it a 0.15 m kerb raises the block slab. Traffic drives on the right.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/synth/noise.hpp"
#include "coprou/synth/path.hpp"
#include "coprou/synth/shapes.hpp"

namespace coprou {
namespace synth {

struct SceneParams {
  int width = 416, height = 128, frames = 300;
  uint64_t seed = 0;            ///< this sequence's seed (derived from the run seed and index)
  int moving_objects = 6;       ///< route traffic around the camera (see world.hpp)
  bool highway = false;
  double speed_min = 0.5, speed_max = 1.5;  ///< camera metres per frame (10 Hz)
  double texture_scale = 1.0;   ///< > 1: coarser texture features, < 1: finer
  bool lighting_change = false; ///< a slow global exposure change (breaks brightness constancy)
  bool stereo = false;          ///< also render image_3
};

/// KITTI odometry P2 (sequence 00): fx = fy = 718.856, (cx, cy) = (607.1928, 185.2157) at
/// 1241 × 376, scaled per axis to the rendered size (SPEC §2: row 0 by W/1241, row 1 by H/376).
inline Mat3<double> kitti_intrinsics(int width, int height) {
  const double sx = width / 1241.0, sy = height / 376.0;
  Mat3<double> K;
  K << 718.856 * sx, 0, 607.1928 * sx, 0, 718.856 * sy, 185.2157 * sy, 0, 0, 1;
  return K;
}
constexpr double kStereoBaseline = 0.54;  ///< metres, image_3 to the right of image_2 (KITTI)
constexpr double kCameraHeight = 1.65;    ///< metres above the road (KITTI)
constexpr double kKerbHeight = 0.15;

enum class Material : uint8_t { sky, ground, sidewalk, kerb, facade, roof, pole, bark, foliage, car_body, car_cabin, tyre, barrier };
enum class PrimType : uint8_t { box, yaw_box, cylinder, sphere };

struct CarShape {
  double length = 4.3, width = 1.8, body_height = 0.8, cabin_height = 0.55, cabin_length = 2.3, cabin_shift = -0.2;
  bool van = false;
};

/// One renderable solid. `box` uses lo/hi; `yaw_box` the YawBox; `cylinder` cx, cz, radius,
/// y_top, y_bottom; `sphere` centre, radius. `lo`/`hi` always hold a world bounding box.
struct Prim {
  PrimType type = PrimType::box;
  Material side = Material::facade, top = Material::roof;
  uint32_t id = 0;       ///< texture identity (a building, a car)
  bool dynamic = false;  ///< part of a moving car
  Vec3d lo = Vec3d::Zero(), hi = Vec3d::Zero();
  YawBox box;
  double cx = 0, cz = 0, radius = 0, y_top = 0, y_bottom = 0;
  Vec3d centre = Vec3d::Zero();
  CarShape car;          ///< car parts: the car's shape, and where this part sits along it
  double car_along = 0;
};


/// A moving car: on the route (lane offset, direction ±1, speed, phase in the wrap window) or
/// crossing a junction on a straight line.
struct MovingCar {
  bool crossing = false;
  double lane_offset = 0, speed = 1, phase = 0;
  int direction = 1;
  Vec2d origin = Vec2d::Zero(), heading = Vec2d::UnitY();  ///< crossing: position = origin + heading·speed·(t − t0)
  double t0 = 0;
  uint32_t id = 0;
  CarShape shape;
};

struct CameraPose {
  Mat3<double> R;  ///< camera-to-world rotation
  Vec3d p;         ///< camera centre in the world
  double s = 0;    ///< arc length along the route
};

/// Where a car stands at a frame: ground-plane position and yaw (heading (sin ψ, cos ψ)).
struct CarPlacement {
  Vec2d pos = Vec2d::Zero();
  double yaw = 0;
  bool visible = true;
};

constexpr double kTrafficWindowBehind = 40;  ///< route cars live in [s_cam − 40, s_cam − 40 + L)
constexpr double kTrafficWindow = 240;       ///< L
constexpr double kTrafficVisibleAhead = 190; ///< culled beyond, so a car never pops in visibly

/// Builds the four solids of a car (body, cabin, two axles with tyres) at a placement.
inline void car_prims(const CarShape& s, const CarPlacement& pl, uint32_t id, bool dynamic, std::vector<Prim>& out) {
  const double c = std::cos(pl.yaw), sn = std::sin(pl.yaw);
  auto add = [&](double along, double up_lo, double up_hi, double half_w, double half_l, Material side, Material top) {
    Prim p;
    p.type = PrimType::yaw_box;
    p.side = side;
    p.top = top;
    p.id = id;
    p.dynamic = dynamic;
    // centre: the local offset `along` on the heading, Y down so heights are negative
    p.box.c = Vec3d(pl.pos.x() + sn * along, -0.5 * (up_lo + up_hi), pl.pos.y() + c * along);
    p.box.half = Vec3d(half_w, 0.5 * (up_hi - up_lo), half_l);
    p.box.cos_yaw = c;
    p.box.sin_yaw = sn;
    p.car = s;
    p.car_along = along;
    const double r = std::sqrt(half_w * half_w + half_l * half_l);
    p.lo = Vec3d(p.box.c.x() - r, -up_hi, p.box.c.z() - r);
    p.hi = Vec3d(p.box.c.x() + r, -up_lo, p.box.c.z() + r);
    out.push_back(p);
  };
  const double body_lo = 0.3, body_hi = 0.3 + s.body_height;
  add(0, body_lo, body_hi, 0.5 * s.width, 0.5 * s.length, Material::car_body, Material::car_body);
  add(s.cabin_shift, body_hi, body_hi + s.cabin_height, 0.5 * s.width - 0.1, 0.5 * s.cabin_length, Material::car_cabin,
      Material::car_body);
  for (double axle : {0.32 * s.length, -0.3 * s.length})
    add(axle, 0.0, 0.62, 0.5 * s.width - 0.08, 0.31, Material::tyre, Material::tyre);
}

inline CarShape random_car_shape(Rng& rng) {
  CarShape s;
  s.van = rng.uniform() < 0.15;
  s.length = rng.uniform(3.8, 4.9);
  s.width = rng.uniform(1.7, 1.9);
  s.body_height = rng.uniform(0.65, 0.85);
  if (s.van) {
    s.length = rng.uniform(4.8, 5.6);
    s.cabin_length = s.length - 1.1;
    s.cabin_height = rng.uniform(0.9, 1.2);
    s.cabin_shift = -0.45;
  } else {
    s.cabin_length = s.length * rng.uniform(0.45, 0.58);
    s.cabin_height = rng.uniform(0.45, 0.6);
    s.cabin_shift = -rng.uniform(0.05, 0.35);
  }
  return s;
}

struct World {
  SceneParams params;
  bool urban = true;
  double block_pitch = 90;        ///< P, distance between parallel streets
  double road_half_width = 9;     ///< lanes + parking strip, to the kerb
  double camera_lane = 1.75;      ///< camera offset right of the route centreline
  Path route{{Vec2d(0, 0), Vec2d(0, 1)}, {0, 0}};
  std::vector<double> junction_s; ///< arc lengths of the route points nearest the junctions
  std::vector<Vec2d> junction_pos; ///< the junction centres (grid nodes)
  std::vector<CameraPose> cameras;
  std::vector<double> exposure;   ///< per-frame global gain (1 without --lighting)
  std::vector<Prim> statics;
  std::vector<MovingCar> movers;
  int parked_cars = 0, buildings = 0, trees = 0, poles = 0;
  uint64_t texture_seed = 0;

  /// Placement of moving car k at frame t (a pure function of t).
  CarPlacement place(const MovingCar& m, int t) const {
    CarPlacement pl;
    const double s_cam = cameras[static_cast<size_t>(t)].s;
    if (m.crossing) {
      pl.pos = m.origin + m.heading * (m.speed * (t - m.t0));
      pl.yaw = std::atan2(m.heading.x(), m.heading.y());
      pl.visible = (pl.pos - route.point(s_cam)).norm() < kTrafficVisibleAhead;
      return pl;
    }
    // wrap window: s = w + ((s_raw − w) mod L), w = s_cam − behind; a car leaves at one end of the
    // window and re-enters at the other, both out of sight (behind the camera or culled ahead)
    const double w = s_cam - kTrafficWindowBehind;
    const double raw = m.phase + m.direction * m.speed * t;
    double rel = std::fmod(raw - w, kTrafficWindow);
    if (rel < 0) rel += kTrafficWindow;
    const double s = w + rel;
    const Vec2d tan = route.tangent(s);
    pl.pos = route.point(s) + m.lane_offset * right_of(tan);
    pl.yaw = std::atan2(tan.x(), tan.y()) + (m.direction < 0 ? M_PI : 0.0);
    pl.visible = s - s_cam < kTrafficVisibleAhead;
    return pl;
  }
};

/// Rotation camera-to-world for heading ψ (about Y), pitch (about X) and roll (about Z).
inline Mat3<double> camera_rotation(double yaw, double pitch, double roll) {
  const double cy = std::cos(yaw), sy = std::sin(yaw), cp = std::cos(pitch), sp = std::sin(pitch);
  const double cr = std::cos(roll), sr = std::sin(roll);
  Mat3<double> Ry, Rx, Rz;
  Ry << cy, 0, sy, 0, 1, 0, -sy, 0, cy;
  Rx << 1, 0, 0, 0, cp, -sp, 0, sp, cp;
  Rz << cr, -sr, 0, sr, cr, 0, 0, 0, 1;
  return Ry * Rx * Rz;
}

}  // namespace synth
}  // namespace coprou
