#include "isoneedle/core/collision/primitives.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

namespace isoneedle {

double closest_point_on_segment(const Vec3& p, const Vec3& a, const Vec3& b) {
  const Vec3 ab = b - a;
  const double len2 = ab.squaredNorm();
  if (!(len2 > 0.0)) return 0.0;
  return std::clamp((p - a).dot(ab) / len2, 0.0, 1.0);
}

namespace {

// Degenerate triangle: the closest of its three edges (first strictly closer wins).
TrianglePoint closest_on_edges(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const std::array<const Vec3*, 3> v{&a, &b, &c};
  TrianglePoint best{a, Vec3(1, 0, 0)};
  double best_d2 = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 3; ++k) {
    const int k1 = (k + 1) % 3;
    const double s = closest_point_on_segment(p, *v[k], *v[k1]);
    const Vec3 q = *v[k] + s * (*v[k1] - *v[k]);
    const double d2 = (p - q).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best.point = q;
      best.barycentric.setZero();
      best.barycentric[k] = 1.0 - s;
      best.barycentric[k1] = s;
    }
  }
  return best;
}

}  // namespace

TrianglePoint closest_point_on_triangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = b - a, ac = c - a;
  const double area2 = ab.cross(ac).squaredNorm();
  if (!(area2 > 1e-28 * ab.squaredNorm() * ac.squaredNorm())) return closest_on_edges(p, a, b, c);
  // Ericson 2005, §5.1.5: classify p against the Voronoi regions of the corners, then the edges.
  const Vec3 ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) return {a, Vec3(1, 0, 0)};
  const Vec3 bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0.0 && d4 <= d3) return {b, Vec3(0, 1, 0)};
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
    const double v = d1 / (d1 - d3);
    return {a + v * ab, Vec3(1.0 - v, v, 0.0)};
  }
  const Vec3 cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0.0 && d5 <= d6) return {c, Vec3(0, 0, 1)};
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
    const double w = d2 / (d2 - d6);
    return {a + w * ac, Vec3(1.0 - w, 0.0, w)};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {b + w * (c - b), Vec3(0.0, 1.0 - w, w)};
  }
  const double sum = va + vb + vc;
  if (!(sum > 0.0)) return closest_on_edges(p, a, b, c);
  const double v = vb / sum, w = vc / sum;
  return {a + v * ab + w * ac, Vec3(1.0 - v - w, v, w)};
}

Vec3 triangle_normal(const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 n = (b - a).cross(c - a);
  const double len = n.norm();
  if (!(len > 0.0) || !std::isfinite(len)) return Vec3::Zero();
  return n / len;
}

Eigen::Vector4d tetrahedron_barycentric(const Vec3& p, const Vec3& x0, const Vec3& x1, const Vec3& x2,
                                        const Vec3& x3) {
  const Vec3 e1 = x1 - x0, e2 = x2 - x0, e3 = x3 - x0, q = p - x0;
  const Vec3 e2xe3 = e2.cross(e3);
  const double det = e1.dot(e2xe3);  // 6 × signed volume
  // Degenerate up to rounding: |6V| at the level of the round-off of the triple product itself.
  const double scale = e1.norm() * e2.norm() * e3.norm();
  if (!(std::abs(det) > 1e-14 * scale) || !std::isfinite(det))
    return Eigen::Vector4d::Constant(std::numeric_limits<double>::quiet_NaN());
  // Cramer's rule: each weight is the signed volume with p in place of that vertex, over the total.
  const double l1 = q.dot(e2xe3) / det;
  const double l2 = e1.dot(q.cross(e3)) / det;
  const double l3 = e1.dot(e2.cross(q)) / det;
  return {1.0 - l1 - l2 - l3, l1, l2, l3};
}

std::optional<TetrahedronPoint> closest_point_in_tetrahedron(const Vec3& p, const Vec3& x0, const Vec3& x1,
                                                             const Vec3& x2, const Vec3& x3) {
  const Eigen::Vector4d l = tetrahedron_barycentric(p, x0, x1, x2, x3);
  if (!l.allFinite()) return std::nullopt;
  if ((l.array() >= 0.0).all()) return TetrahedronPoint{p, l, 0.0};
  const std::array<const Vec3*, 4> x{&x0, &x1, &x2, &x3};
  TetrahedronPoint best{p, l, std::numeric_limits<double>::infinity()};
  double best_d2 = std::numeric_limits<double>::infinity();
  for (int i = 0; i < 4; ++i) {
    if (!(l[i] < 0.0)) continue;
    const int a = (i + 1) % 4, b = (i + 2) % 4, c = (i + 3) % 4;
    const TrianglePoint tp = closest_point_on_triangle(p, *x[a], *x[b], *x[c]);
    const double d2 = (p - tp.point).squaredNorm();
    if (d2 < best_d2) {
      best_d2 = d2;
      best.point = tp.point;
      best.barycentric.setZero();
      best.barycentric[a] = tp.barycentric[0];
      best.barycentric[b] = tp.barycentric[1];
      best.barycentric[c] = tp.barycentric[2];
    }
  }
  best.distance = std::sqrt(best_d2);
  return best;
}

std::optional<SegmentTriangleHit> segment_triangle_intersection(const Vec3& p0, const Vec3& p1, const Vec3& a,
                                                                const Vec3& b, const Vec3& c,
                                                                double barycentric_tolerance) {
  const Vec3 d = p1 - p0;
  const Vec3 e1 = b - a, e2 = c - a;
  const Vec3 pvec = d.cross(e2);
  const double det = e1.dot(pvec);
  const double scale = e1.norm() * e2.norm() * d.norm();
  if (!(std::abs(det) > 1e-14 * scale)) return std::nullopt;  // parallel, degenerate or zero length
  const double inv = 1.0 / det;
  const Vec3 tvec = p0 - a;
  const double u = tvec.dot(pvec) * inv;
  const double tol = barycentric_tolerance;
  if (!(u >= -tol && u <= 1.0 + tol)) return std::nullopt;
  const Vec3 qvec = tvec.cross(e1);
  const double v = d.dot(qvec) * inv;
  if (!(v >= -tol && u + v <= 1.0 + tol)) return std::nullopt;
  const double t = e2.dot(qvec) * inv;
  if (!(t >= 0.0 && t <= 1.0)) return std::nullopt;
  Vec3 w(1.0 - u - v, u, v);
  w = w.cwiseMax(0.0);
  w /= w.sum();
  return SegmentTriangleHit{t, w, p0 + t * d};
}

}  // namespace isoneedle
