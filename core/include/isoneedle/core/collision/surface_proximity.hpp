#pragma once
/// Proximity queries against a triangle surface (organ boundary, skin): closest point with a
/// signed distance, and the first crossing of a segment (the tip's motion over one step), used for
/// the puncture contact before entry (docs/design.md §4.4, issue 4 step 2).
#include <limits>
#include <optional>
#include <vector>

#include "isoneedle/core/collision/aabb_tree.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Closest surface point to a query point p.
struct SurfacePoint {
  Index triangle = -1;     ///< row of the triangles matrix
  Vec3 barycentric;        ///< weights of the triangle's 3 nodes, each in [0, 1], sum 1
  Vec3 point;              ///< closest point, m
  double distance = 0.0;   ///< |p − point|, m
  /// Outward unit angle-weighted pseudo-normal of the closest feature: the face normal inside a
  /// face, the normalised sum of the adjacent face normals on an edge, the angle-weighted sum on a
  /// vertex (Bærentzen & Aanæs 2005).
  Vec3 normal;
  Vec3 face_normal;        ///< outward unit normal of `triangle`
  /// ±distance, negative when p is inside a closed, outward-oriented surface:
  /// sign((p − point)·normal), which is exact for the pseudo-normal (Bærentzen & Aanæs 2005).
  double signed_distance = 0.0;
};

/// First crossing of a segment [p0, p1] with the surface.
struct SurfaceCrossing {
  Index triangle = -1;  ///< row of the triangles matrix
  Vec3 barycentric;     ///< weights of the triangle's 3 nodes, sum 1
  double t = 0.0;       ///< segment parameter in [0, 1] of the crossing
  Vec3 point;           ///< crossing point p0 + t (p1 − p0), m
  Vec3 normal;          ///< outward unit face normal of `triangle`
  bool entering = false;  ///< (p1 − p0)·normal < 0: the segment goes from outside to inside
};

/// AABB tree over triangle bounding boxes, refittable as the surface deforms.
class SurfaceProximity {
public:
  /// `positions`: `#V by 3`, m (may hold nodes no triangle uses, e.g. the whole tetrahedral
  /// mesh). `triangles`: `#F by 3`, 0-based, oriented counter-clockwise seen from outside (as
  /// boundary_faces returns them). Throws InputError naming "triangle f" for a node index out of
  /// range, "node i" for a non-finite position.
  SurfaceProximity(const Positions& positions, const Triangles& triangles);

  /// Refits to new positions (same #V as at construction, ContractViolation otherwise) and
  /// recomputes face and pseudo-normals: O(#F + #V), no allocation. Throws NumericalError naming
  /// "node i" for a non-finite position.
  void update(const Positions& positions);

  /// Closest surface point to p (closest_point_on_triangle on the triangles whose boxes can hold
  /// it), std::nullopt when none lies within `max_distance` (m). Ties in distance go to the
  /// lowest triangle index. No allocation.
  std::optional<SurfacePoint> closest_point(const Vec3& p,
                                            double max_distance = std::numeric_limits<double>::infinity()) const;

  /// First crossing of segment [p0, p1] (smallest t, ties to the lowest triangle index) by
  /// segment_triangle_intersection with barycentric tolerance 1e-12; std::nullopt when the segment
  /// crosses no triangle. Segments lying in a triangle's plane do not cross it. No allocation.
  std::optional<SurfaceCrossing> segment_intersection(const Vec3& p0, const Vec3& p1) const;

  /// Outward unit normal of triangle f at the current positions (zero when degenerate).
  const Vec3& face_normal(Index f) const { return m_face_normals[static_cast<std::size_t>(f)]; }
  const Positions& positions() const { return m_positions; }
  const Triangles& triangles() const { return m_triangles; }

  /// The barycentric tolerance segment_intersection passes to segment_triangle_intersection.
  static constexpr double k_crossing_tolerance = 1e-12;

private:
  Vec3 node(Index f, int i) const { return m_positions.row(m_triangles(f, i)).transpose(); }
  void compute_geometry();
  Vec3 pseudo_normal(Index f, const Vec3& barycentric) const;

  Positions m_positions;
  Triangles m_triangles;
  Eigen::Matrix<int, Eigen::Dynamic, 3> m_face_edges;  ///< edge id of edge (v_k, v_{k+1}) of face f
  std::vector<Aabb> m_boxes;            ///< per triangle
  std::vector<Vec3> m_face_normals;     ///< per triangle, unit
  std::vector<Vec3> m_edge_normals;     ///< per unique edge, unit (sum of adjacent face normals)
  std::vector<Vec3> m_vertex_normals;   ///< per node, unit (angle-weighted), zero when unused
  double m_margin = 0.0;                ///< box growth absorbing rounding, m
  AabbTree m_tree;
};

}  // namespace isoneedle
