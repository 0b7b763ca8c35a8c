#pragma once
/// Elementary geometric queries used by the collision and proximity layer (issue 4 step 2):
/// closest points on segments, triangles and tetrahedra, tetrahedron barycentric coordinates and
/// segment–triangle intersection. Pure functions of their arguments (no state, no allocation), so
/// the same inputs give bit-identical results. Units: those of the inputs (m in the simulation).
/// Formulas and references: docs/collision.md.
#include <optional>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Closest point of a triangle to a query point.
struct TrianglePoint {
  Vec3 point;        ///< closest point on the triangle, m
  Vec3 barycentric;  ///< weights (w_a, w_b, w_c) of the corners, each in [0, 1], sum 1
};

/// Closest point of a tetrahedron (solid) to a query point.
struct TetrahedronPoint {
  Vec3 point;                   ///< closest point in the tetrahedron, m (p itself when p is inside)
  Eigen::Vector4d barycentric;  ///< clamped weights of x0..x3, each in [0, 1], sum 1
  double distance;              ///< |p − point|, m (0 when p is inside)
};

/// First crossing of a segment with a triangle.
struct SegmentTriangleHit {
  double t;          ///< segment parameter in [0, 1]: point = p0 + t (p1 − p0)
  Vec3 barycentric;  ///< weights (w_a, w_b, w_c) of the crossing point, sum 1
  Vec3 point;        ///< crossing point, m
};

/// Parameter s ∈ [0, 1] of the point a + s (b − a) closest to p:
/// s = clamp((p − a)·(b − a) / |b − a|², 0, 1); s = 0 for a zero-length segment.
double closest_point_on_segment(const Vec3& p, const Vec3& a, const Vec3& b);

/// Closest point of triangle (a, b, c) to p by Voronoi-region classification (Ericson,
/// "Real-Time Collision Detection", 2005, §5.1.5). Corner and edge regions return exact zeros in
/// the barycentric weights of the corners not involved, which callers use to identify the closest
/// feature (vertex, edge or face). A degenerate (zero-area) triangle falls back to the closest of
/// its three edges.
TrianglePoint closest_point_on_triangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c);

/// Unit normal (b − a) × (c − a) / |·| of triangle (a, b, c) (counter-clockwise seen from the side
/// it points to); the zero vector for a degenerate triangle.
Vec3 triangle_normal(const Vec3& a, const Vec3& b, const Vec3& c);

/// Barycentric coordinates λ of p in tetrahedron (x0, x1, x2, x3): p = Σ λ_i x_i, Σ λ_i = 1, by
/// ratios of signed volumes (Cramer's rule on [x1−x0, x2−x0, x3−x0] λ_{1..3} = p − x0),
/// λ0 = 1 − λ1 − λ2 − λ3. Valid for either orientation. Returns NaN entries when the tetrahedron
/// is degenerate (|det| ≤ 1e-14 |x1−x0||x2−x0||x3−x0|, zero volume up to rounding), so every
/// comparison `λ_i ≥ −tol` on it fails.
Eigen::Vector4d tetrahedron_barycentric(const Vec3& p, const Vec3& x0, const Vec3& x1, const Vec3& x2,
                                        const Vec3& x3);

/// Closest point of the solid tetrahedron (x0, x1, x2, x3) to p: p itself when all λ ≥ 0,
/// otherwise the closest point over the faces whose opposite weight is negative (the faces whose
/// supporting plane separates p from the tetrahedron; for a convex polytope the closest point lies
/// on one of them). Faces are visited in the order of their opposite vertex, the first strictly
/// closer one wins. Returns std::nullopt for a degenerate tetrahedron.
std::optional<TetrahedronPoint> closest_point_in_tetrahedron(const Vec3& p, const Vec3& x0, const Vec3& x1,
                                                             const Vec3& x2, const Vec3& x3);

/// Intersection of segment [p0, p1] with triangle (a, b, c) (Möller & Trumbore, "Fast, minimum
/// storage ray/triangle intersection", J. Graphics Tools 2(1), 1997): solves
/// p0 + t (p1 − p0) = (1 − u − v) a + u b + v c; a hit needs t ∈ [0, 1], u ≥ −τ, v ≥ −τ,
/// u + v ≤ 1 + τ with τ = `barycentric_tolerance` (dimensionless, ≥ 0; a small τ such as 1e-12
/// keeps a segment through a shared edge from slipping between the two triangles by rounding).
/// A segment parallel to the triangle's plane (|det| ≤ 1e-14 |e1||e2||d|) or of zero length never
/// hits. The barycentric weights returned are clamped into [0, 1] and renormalised.
std::optional<SegmentTriangleHit> segment_triangle_intersection(const Vec3& p0, const Vec3& p1, const Vec3& a,
                                                                const Vec3& b, const Vec3& c,
                                                                double barycentric_tolerance = 0.0);

}  // namespace isoneedle
