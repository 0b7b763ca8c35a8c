#include "isoneedle/core/collision/polyline.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/primitives.hpp"

namespace isoneedle {

namespace {
Vec3 node(const Positions& nodes, Index k) { return nodes.row(k).transpose(); }
}  // namespace

PolylinePoint closest_point_on_polyline(const Positions& nodes, const Vec3& p) {
  ISONEEDLE_ASSERT(nodes.rows() >= 2, "a polyline needs at least 2 nodes");
  PolylinePoint best;
  double best_d2 = std::numeric_limits<double>::infinity();
  for (Index k = 0; k + 1 < nodes.rows(); ++k) {
    const Vec3 a = node(nodes, k), b = node(nodes, k + 1);
    const double s = closest_point_on_segment(p, a, b);
    const Vec3 q = a + s * (b - a);
    const double d2 = (p - q).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best = PolylinePoint{k, s, q, 0.0};
    }
  }
  best.distance = std::sqrt(best_d2);
  return best;
}

double arc_length_of(const Positions& nodes, const PolylinePoint& point) {
  ISONEEDLE_ASSERT(point.segment >= 0 && point.segment + 1 < nodes.rows(), "polyline segment out of range");
  double length = 0.0;
  for (Index k = 0; k < point.segment; ++k) length += (node(nodes, k + 1) - node(nodes, k)).norm();
  return length + point.s * (node(nodes, point.segment + 1) - node(nodes, point.segment)).norm();
}

double polyline_length(const Positions& nodes) {
  double length = 0.0;
  for (Index k = 0; k + 1 < nodes.rows(); ++k) length += (node(nodes, k + 1) - node(nodes, k)).norm();
  return length;
}

PolylinePoint point_at_arc_length(const Positions& nodes, double arc_length) {
  ISONEEDLE_ASSERT(nodes.rows() >= 2, "a polyline needs at least 2 nodes");
  ISONEEDLE_ASSERT(std::isfinite(arc_length), "arc length must be finite");
  const Index last = nodes.rows() - 2;
  if (!(arc_length > 0.0)) return PolylinePoint{0, 0.0, node(nodes, 0), 0.0};
  double start = 0.0;
  for (Index k = 0; k <= last; ++k) {
    const Vec3 a = node(nodes, k), b = node(nodes, k + 1);
    const double len = (b - a).norm();
    if (len > 0.0 && arc_length <= start + len) {
      const double s = std::clamp((arc_length - start) / len, 0.0, 1.0);
      return PolylinePoint{k, s, a + s * (b - a), 0.0};
    }
    start += len;
  }
  return PolylinePoint{last, 1.0, node(nodes, last + 1), 0.0};
}

}  // namespace isoneedle
