// Exact ray intersections with the street's primitives: axis-aligned boxes, boxes turned about
// the vertical axis, vertical cylinders with a top cap, and spheres. The world is Y-down like
// the camera (X right, Y down, Z forward at the start; the ground is the plane Y = 0).
//
// Rays are o + λ·d with d = R_wc · K⁻¹ (x, y, 1), so λ is the z-depth in the camera; every
// routine returns the smallest λ > λ_min where the ray enters the solid from outside, with the
// outward normal there. Rays starting inside a solid miss it (the camera is never inside one).
#pragma once

#include <cmath>
#include <limits>

#include <Eigen/Core>

namespace coprou {
namespace synth {

using Vec3d = Eigen::Vector3d;
using Vec2d = Eigen::Vector2d;

struct Ray {
  Vec3d o, d;
};

/// Slab test for the box [lo, hi]. On a hit sets λ and the entry face (axis 0..2, sign ±1).
inline bool intersect_aabb(const Ray& r, const Vec3d& lo, const Vec3d& hi, double lambda_min, double& lambda,
                           int& axis, int& sign) {
  double t_near = -std::numeric_limits<double>::infinity(), t_far = std::numeric_limits<double>::infinity();
  int near_axis = -1;
  for (int k = 0; k < 3; ++k) {
    if (r.d(k) == 0) {
      if (r.o(k) <= lo(k) || r.o(k) >= hi(k)) return false;
      continue;
    }
    const double inv = 1.0 / r.d(k);
    double t0 = (lo(k) - r.o(k)) * inv, t1 = (hi(k) - r.o(k)) * inv;
    if (t0 > t1) std::swap(t0, t1);
    if (t0 > t_near) {
      t_near = t0;
      near_axis = k;
    }
    t_far = std::min(t_far, t1);
    if (t_near > t_far) return false;
  }
  if (near_axis < 0 || !(t_near > lambda_min)) return false;  // behind, or starting inside
  lambda = t_near;
  axis = near_axis;
  sign = r.d(near_axis) > 0 ? -1 : 1;
  return true;
}

/// A box of half extents `half` (x lateral, y vertical, z along the heading) centred at `c`
/// and turned by `yaw` about Y: world = c + Ry(yaw)·local, Ry(ψ) mapping +z to (sin ψ, 0, cos ψ).
struct YawBox {
  Vec3d c, half;
  double cos_yaw = 1, sin_yaw = 0;
  Vec3d to_local(const Vec3d& p) const {
    const Vec3d q = p - c;
    return Vec3d(cos_yaw * q.x() - sin_yaw * q.z(), q.y(), sin_yaw * q.x() + cos_yaw * q.z());
  }
  Vec3d dir_to_local(const Vec3d& d) const {
    return Vec3d(cos_yaw * d.x() - sin_yaw * d.z(), d.y(), sin_yaw * d.x() + cos_yaw * d.z());
  }
  Vec3d dir_to_world(const Vec3d& d) const {
    return Vec3d(cos_yaw * d.x() + sin_yaw * d.z(), d.y(), -sin_yaw * d.x() + cos_yaw * d.z());
  }
};

/// The yaw box in its own frame (the slab test there is exact: rotations preserve λ).
inline bool intersect_yaw_box(const Ray& r, const YawBox& b, double lambda_min, double& lambda, int& axis, int& sign) {
  const Ray local{b.to_local(r.o), b.dir_to_local(r.d)};
  return intersect_aabb(local, -b.half, b.half, lambda_min, lambda, axis, sign);
}

/// Vertical cylinder of radius `radius` about (cx, cz) for Y in [y_top, y_bottom] (Y down),
/// with its top disc. `on_cap` tells which surface was hit.
inline bool intersect_cylinder(const Ray& r, double cx, double cz, double radius, double y_top, double y_bottom,
                               double lambda_min, double& lambda, Vec3d& normal, bool& on_cap) {
  const double ox = r.o.x() - cx, oz = r.o.z() - cz;
  const double a = r.d.x() * r.d.x() + r.d.z() * r.d.z();
  bool hit = false;
  if (a > 1e-18) {
    // |o + λd|² = r² in XZ: a λ² + b λ + c = 0, entry root (−b − √disc)/(2a)
    const double b = 2 * (ox * r.d.x() + oz * r.d.z()), c = ox * ox + oz * oz - radius * radius;
    const double disc = b * b - 4 * a * c;
    if (disc >= 0 && c > 0) {
      const double t = (-b - std::sqrt(disc)) / (2 * a);
      const double y = r.o.y() + t * r.d.y();
      if (t > lambda_min && y >= y_top && y <= y_bottom) {
        lambda = t;
        normal = Vec3d(ox + t * r.d.x(), 0, oz + t * r.d.z()) / radius;
        on_cap = false;
        hit = true;
      }
    }
  }
  if (r.d.y() > 0 && r.o.y() < y_top) {  // looking down on the top disc
    const double t = (y_top - r.o.y()) / r.d.y();
    const double x = ox + t * r.d.x(), z = oz + t * r.d.z();
    if (t > lambda_min && x * x + z * z <= radius * radius && (!hit || t < lambda)) {
      lambda = t;
      normal = Vec3d(0, -1, 0);
      on_cap = true;
      hit = true;
    }
  }
  return hit;
}

/// Sphere |p − c| = radius: entry root of λ²|d|² + 2λ d·(o − c) + |o − c|² − r² = 0.
inline bool intersect_sphere(const Ray& r, const Vec3d& c, double radius, double lambda_min, double& lambda,
                             Vec3d& normal) {
  const Vec3d oc = r.o - c;
  const double a = r.d.squaredNorm(), b = 2 * oc.dot(r.d), cc = oc.squaredNorm() - radius * radius;
  if (cc <= 0) return false;
  const double disc = b * b - 4 * a * cc;
  if (disc < 0) return false;
  const double t = (-b - std::sqrt(disc)) / (2 * a);
  if (!(t > lambda_min)) return false;
  lambda = t;
  normal = (oc + t * r.d) / radius;
  return true;
}

}  // namespace synth
}  // namespace coprou
