// Per-frame ray caster: one ray per pixel centre, through (x, y) integer pixel coordinates
// exactly as the warp back-projects them (X = λ·K⁻¹(x, y, 1)), against the road plane and
// every primitive whose screen bounding box covers the pixel's 16×16 tile. The nearest entry
// wins; its λ is the z-depth. Single-threaded per frame: callers parallelise over frames.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "coprou/synth/shapes.hpp"
#include "coprou/synth/textures.hpp"
#include "coprou/synth/world.hpp"

namespace coprou {
namespace synth {

/// One rendered view: 8-bit RGB (HWC), z-depth in metres (0 = sky), 1 where a moving car is hit.
struct Frame {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;
  std::vector<float> depth;
  std::vector<uint8_t> dynamic;
};

constexpr double kNearPlane = 0.05;
constexpr double kFarCull = 300;  ///< primitives farther than this are not drawn
constexpr int kTile = 16;

namespace render_detail {

struct Surface {
  double lambda = std::numeric_limits<double>::infinity();
  const Prim* prim = nullptr;  ///< null: the road plane (or sky when λ is infinite)
  Vec3d normal = Vec3d(0, -1, 0);
  int axis = 1, sign = -1;
  bool cap = false;
};

inline void intersect(const Ray& r, const Prim& p, Surface& best) {
  double lambda = 0;
  int axis = 0, sign = 0;
  Vec3d n;
  bool cap = false;
  switch (p.type) {
    case PrimType::box:
      if (intersect_aabb(r, p.lo, p.hi, kNearPlane, lambda, axis, sign) && lambda < best.lambda) {
        best.lambda = lambda;
        best.prim = &p;
        best.axis = axis;
        best.sign = sign;
        best.normal = Vec3d::Zero();
        best.normal(axis) = sign;
      }
      break;
    case PrimType::yaw_box:
      if (intersect_yaw_box(r, p.box, kNearPlane, lambda, axis, sign) && lambda < best.lambda) {
        best.lambda = lambda;
        best.prim = &p;
        best.axis = axis;
        best.sign = sign;
        Vec3d nl = Vec3d::Zero();
        nl(axis) = sign;
        best.normal = p.box.dir_to_world(nl);
      }
      break;
    case PrimType::cylinder:
      if (intersect_cylinder(r, p.cx, p.cz, p.radius, p.y_top, p.y_bottom, kNearPlane, lambda, n, cap) && lambda < best.lambda) {
        best.lambda = lambda;
        best.prim = &p;
        best.normal = n;
        best.cap = cap;
      }
      break;
    case PrimType::sphere:
      if (intersect_sphere(r, p.centre, p.radius, kNearPlane, lambda, n) && lambda < best.lambda) {
        best.lambda = lambda;
        best.prim = &p;
        best.normal = n;
      }
      break;
  }
}

/// Colour before lighting of the surface hit at X with footprint fp.
inline Vec3d surface_colour(const World& w, const Surface& s, const Vec3d& X, double fp) {
  if (!s.prim) return ground_colour(w, X.x(), X.z(), fp);
  const Prim& p = *s.prim;
  switch (p.type) {
    case PrimType::box: {
      if (s.axis == 1) {
        if (p.top == Material::sidewalk) return sidewalk_colour(w, X.x(), X.z(), fp);
        if (p.top == Material::barrier) return barrier_colour(w, X.z(), X.x(), fp);
        return roof_colour(w, X.x(), X.z(), fp);
      }
      const double u = s.axis == 0 ? X.z() : X.x(), v = p.hi.y() - X.y();
      if (p.side == Material::kerb) return kerb_colour(w, u, v, fp);
      if (p.side == Material::barrier) return barrier_colour(w, u, v, fp);
      return facade_colour(w, p.id, u, v, p.hi.y() - p.lo.y(), fp);
    }
    case PrimType::yaw_box: {
      Vec3d local = p.box.to_local(X);
      local.z() += p.car_along;
      const Material m = s.axis == 1 ? p.top : p.side;
      return car_colour(w, m, p.id, p.car, local, -X.y(), s.axis, s.sign, fp);
    }
    case PrimType::cylinder: {
      const double around = std::atan2(s.normal.x(), s.normal.z()) * p.radius, v = p.y_bottom - X.y();
      return p.side == Material::bark ? bark_colour(w, p.id, around, v, fp) : pole_colour(w, around, v, fp);
    }
    case PrimType::sphere: {
      const double a = std::atan2(s.normal.x(), s.normal.z()) * p.radius;
      const double b = std::asin(std::max(-1.0, std::min(1.0, -s.normal.y()))) * p.radius;
      return foliage_colour(w, p.id, a, b, fp);
    }
  }
  return Vec3d::Zero();
}

}  // namespace render_detail

/// Renders frame t of `w` seen from `cam` with intrinsics K into `out`. Moving cars are placed
/// at frame t; `exposure` multiplies the lit colour (the global lighting change).
inline void render_frame(const World& w, int t, const CameraPose& cam, const Mat3<double>& K, double exposure, Frame& out) {
  using namespace render_detail;
  const int W = w.params.width, H = w.params.height;
  out.width = W;
  out.height = H;
  out.rgb.assign(static_cast<size_t>(W) * H * 3, 0);
  out.depth.assign(static_cast<size_t>(W) * H, 0.f);
  out.dynamic.assign(static_cast<size_t>(W) * H, 0);
  const double fx = K(0, 0), fy = K(1, 1), cx = K(0, 2), cy = K(1, 2);
  const Mat3<double> Rt = cam.R.transpose();
  const Vec3d o = cam.p;

  std::vector<Prim> moving;
  for (const MovingCar& m : w.movers) {
    const CarPlacement pl = w.place(m, t);
    if (pl.visible) car_prims(m.shape, pl, m.id, true, moving);
  }
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  // per tile: (nearest possible z-depth, primitive), sorted, so that the pixel loop can stop
  // as soon as its current hit is nearer than the next primitive could be
  struct Entry {
    double z_min;
    uint32_t order;
    const Prim* prim;
  };
  std::vector<std::vector<Entry>> tiles(static_cast<size_t>(tiles_x) * tiles_y);
  uint32_t order = 0;
  // Screen bounding box of the primitive's world box: the projection of the part of a convex
  // solid in front of the near plane lies inside the box spanned by the projections of its
  // corners in front and of the points where its edges cross the near plane.
  auto bin = [&](const Prim& p) {
    const Vec3d nearest = o.cwiseMax(p.lo).cwiseMin(p.hi);
    if ((nearest - o).squaredNorm() > kFarCull * kFarCull) return;
    Vec3d q[8];
    double z_min = 1e30;
    for (int c = 0; c < 8; ++c) {
      const Vec3d corner((c & 1) ? p.hi.x() : p.lo.x(), (c & 2) ? p.hi.y() : p.lo.y(), (c & 4) ? p.hi.z() : p.lo.z());
      q[c] = Rt * (corner - o);
      z_min = std::min(z_min, q[c].z());
    }
    double umin = 1e30, umax = -1e30, vmin = 1e30, vmax = -1e30;
    bool any = false;
    auto add = [&](const Vec3d& a) {
      const double u = fx * a.x() / a.z() + cx, v = fy * a.y() / a.z() + cy;
      umin = std::min(umin, u);
      umax = std::max(umax, u);
      vmin = std::min(vmin, v);
      vmax = std::max(vmax, v);
      any = true;
    };
    for (int c = 0; c < 8; ++c) {
      if (q[c].z() >= kNearPlane) add(q[c]);
      for (int bit = 1; bit < 8; bit <<= 1) {  // the 12 edges, each once (from the corner without the bit)
        if (c & bit) continue;
        const Vec3d& a = q[c];
        const Vec3d& b = q[c | bit];
        if ((a.z() < kNearPlane) != (b.z() < kNearPlane)) add(a + (kNearPlane - a.z()) / (b.z() - a.z()) * (b - a));
      }
    }
    if (!any) return;
    if (umax < -1 || umin > W || vmax < -1 || vmin > H) return;
    const int x0 = std::max(0, static_cast<int>(std::floor(std::max(umin, -2.0))) - 1);
    const int x1 = std::min(W - 1, static_cast<int>(std::ceil(std::min(umax, W + 2.0))) + 1);
    const int y0 = std::max(0, static_cast<int>(std::floor(std::max(vmin, -2.0))) - 1);
    const int y1 = std::min(H - 1, static_cast<int>(std::ceil(std::min(vmax, H + 2.0))) + 1);
    const Entry e{std::max(z_min, 0.0), order++, &p};
    for (int ty = y0 / kTile; ty <= y1 / kTile; ++ty)
      for (int tx = x0 / kTile; tx <= x1 / kTile; ++tx) tiles[static_cast<size_t>(ty) * tiles_x + tx].push_back(e);
  };
  for (const Prim& p : w.statics) bin(p);
  for (const Prim& p : moving) bin(p);
  for (auto& list : tiles)
    std::sort(list.begin(), list.end(), [](const Entry& a, const Entry& b) {
      return a.z_min < b.z_min || (a.z_min == b.z_min && a.order < b.order);
    });

  const Vec3d sun = Vec3d(-0.35, -0.85, 0.40).normalized();
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const Vec3d dir = cam.R * Vec3d((x - cx) / fx, (y - cy) / fy, 1.0);
      const Ray ray{o, dir};
      Surface best;
      if (dir.y() > 0) best.lambda = -o.y() / dir.y();  // the road plane Y = 0
      for (const Entry& e : tiles[static_cast<size_t>(y / kTile) * tiles_x + x / kTile]) {
        if (e.z_min >= best.lambda) break;  // λ is the z-depth: nothing further can be nearer
        intersect(ray, *e.prim, best);
      }
      const size_t i = static_cast<size_t>(y) * W + x;
      const Vec3d unit = dir.normalized();
      Vec3d col;
      if (!std::isfinite(best.lambda)) {
        col = sky_colour(w, unit, 1.0 / fx);
      } else {
        const Vec3d X = o + best.lambda * dir;
        const double cos_incidence = std::max(0.1, std::abs(best.normal.dot(unit)));
        const double footprint = best.lambda / fx / cos_incidence;
        // Lambert with a fixed sun: a function of the surface only, so it is the same in every frame
        const double shade = 0.55 + 0.45 * std::max(0.0, best.normal.dot(sun));
        col = surface_colour(w, best, X, footprint) * shade;
        out.depth[i] = static_cast<float>(best.lambda);
        out.dynamic[i] = best.prim && best.prim->dynamic ? 1 : 0;
      }
      for (int c = 0; c < 3; ++c)
        out.rgb[3 * i + c] = static_cast<uint8_t>(std::lround(255.0 * clamp01(col(c) * exposure)));
    }
  }
}

}  // namespace synth
}  // namespace coprou
