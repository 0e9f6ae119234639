// The route: a street-centreline curve in the ground plane (x, z), made of straight pieces
// joined by circular fillets, parameterised by arc length s. Lanes are its parallel curves
// p(s) + offset·right(s), so the camera and the route traffic share one exact description.
//
// Fillet of the corner P between directions a (in) and b (out), turn angle θ, radius r: the arc
// starts at T₁ = P − r·tan(θ/2)·a; with m the unit component of b orthogonal to a and centre
// c = T₁ + r·m, the arc is p(φ) = c − r·m·cos φ + r·a·sin φ, tangent m·sin φ + a·cos φ, φ ∈ [0, θ].
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/synth/shapes.hpp"

namespace coprou {
namespace synth {

/// Right-hand direction of a heading in (x, z), world Y down: right(0, 1) = (1, 0).
inline Vec2d right_of(const Vec2d& h) { return Vec2d(h.y(), -h.x()); }

struct PathPiece {
  bool arc = false;
  double s0 = 0, length = 0;
  Vec2d start = Vec2d::Zero(), dir = Vec2d::UnitY();  ///< a straight piece
  Vec2d centre = Vec2d::Zero(), a = Vec2d::UnitY(), m = Vec2d::UnitX();
  double radius = 0, angle = 0;                      ///< an arc
};

class Path {
 public:
  /// Builds the curve through `corners` with fillet radius `radii[i]` at interior corner i.
  Path(const std::vector<Vec2d>& corners, const std::vector<double>& radii) {
    check(corners.size() >= 2, "synth: a path needs at least two points");
    Vec2d cursor = corners[0];
    double s = 0;
    for (size_t i = 1; i < corners.size(); ++i) {
      const Vec2d a = (corners[i] - corners[i - 1]).normalized();
      Vec2d end = corners[i];
      PathPiece arc;
      bool has_arc = false;
      if (i + 1 < corners.size()) {
        const Vec2d b = (corners[i + 1] - corners[i]).normalized();
        const double cos_t = std::max(-1.0, std::min(1.0, a.dot(b)));
        const double theta = std::acos(cos_t);
        if (theta > 1e-9) {
          const double r = radii[i];
          const double tangent_len = r * std::tan(0.5 * theta);
          end = corners[i] - tangent_len * a;
          arc.arc = true;
          arc.a = a;
          arc.m = (b - cos_t * a).normalized();
          arc.centre = end + r * arc.m;
          arc.radius = r;
          arc.angle = theta;
          arc.length = r * theta;
          has_arc = true;
        }
      }
      PathPiece line;
      line.start = cursor;
      line.dir = a;
      line.length = (end - cursor).norm();
      line.s0 = s;
      s += line.length;
      pieces_.push_back(line);
      if (has_arc) {
        arc.s0 = s;
        s += arc.length;
        pieces_.push_back(arc);
        cursor = point(s);
      } else {
        cursor = end;
      }
    }
    length_ = s;
  }

  double length() const { return length_; }
  const std::vector<PathPiece>& pieces() const { return pieces_; }

  /// Point at arc length s; beyond either end the end pieces continue straight.
  Vec2d point(double s) const {
    const PathPiece& p = piece_at(s);
    const double u = s - p.s0;
    if (!p.arc) return p.start + u * p.dir;
    const double phi = u / p.radius;
    return p.centre - p.radius * std::cos(phi) * p.m + p.radius * std::sin(phi) * p.a;
  }
  Vec2d tangent(double s) const {
    const PathPiece& p = piece_at(s);
    if (!p.arc) return p.dir;
    const double phi = (s - p.s0) / p.radius;
    return std::sin(phi) * p.m + std::cos(phi) * p.a;
  }
  /// Distance along the path from s to the nearest arc (0 on an arc).
  double distance_to_arc(double s) const {
    double best = 1e30;
    for (const PathPiece& p : pieces_) {
      if (!p.arc) continue;
      if (s >= p.s0 && s <= p.s0 + p.length) return 0;
      best = std::min(best, std::min(std::abs(s - p.s0), std::abs(s - p.s0 - p.length)));
    }
    return best;
  }

 private:
  const PathPiece& piece_at(double s) const {
    // the last piece whose start is ≤ s (the first one before the start)
    auto it = std::upper_bound(pieces_.begin(), pieces_.end(), s,
                               [](double v, const PathPiece& p) { return v < p.s0; });
    if (it == pieces_.begin()) return pieces_.front();
    return *(it - 1);
  }
  std::vector<PathPiece> pieces_;
  double length_ = 0;
};

}  // namespace synth
}  // namespace coprou
