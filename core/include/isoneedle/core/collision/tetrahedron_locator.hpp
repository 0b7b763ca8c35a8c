#pragma once
/// Point location in a (deforming) tetrahedral mesh: which tetrahedron holds a point and its
/// barycentric coordinates there. Used to fix shaft coupling points in tissue material
/// coordinates and to find the tissue material point ahead of the tip (docs/design.md §4.4).
#include <limits>
#include <optional>
#include <vector>

#include "isoneedle/core/collision/aabb_tree.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// A point expressed in one tetrahedron: p = Σ_i barycentric_i · x_{tet(i)}.
struct PointLocation {
  Index tetrahedron = -1;       ///< row of the tetrahedra matrix
  Eigen::Vector4d barycentric;  ///< weights of the tetrahedron's 4 nodes, sum 1
  double distance = 0.0;        ///< m: 0 for locate(); |p − closest point| for locate_nearest()
};

/// AABB tree over the bounding boxes of the tetrahedra (no all-pairs loop): a query visits only
/// the tetrahedra whose (tolerance-grown) box holds the point, O(log #T) on a well-shaped mesh.
class TetrahedronLocator {
public:
  /// `positions`: `#V by 3`, m (current positions). `tetrahedra`: `#T by 4`, 0-based node indices,
  /// either orientation. Throws InputError naming "tetrahedron e" for a node index out of range,
  /// "node i" for a non-finite position.
  TetrahedronLocator(const Positions& positions, const Tetrahedra& tetrahedra);

  /// Refits to new positions of the same nodes (`#V by 3`, same #V as at construction; a
  /// ContractViolation otherwise): O(#T + #V), no allocation. The tree keeps its topology, so
  /// queries stay exact after any deformation; only their speed depends on how far the mesh moved.
  /// Throws NumericalError naming "node i" for a non-finite position.
  void update(const Positions& positions);

  /// The tetrahedron holding p: the lowest-index tetrahedron e whose barycentric coordinates
  /// (tetrahedron_barycentric) are all ≥ −tolerance, with those coordinates; std::nullopt when
  /// none. `tolerance` is dimensionless (relative to the tetrahedron size, e.g. 1e-10), ≥ 0.
  /// Choosing the lowest index makes points on shared faces, edges and vertices resolve the same
  /// way on every run. Degenerate (zero-volume) tetrahedra never hold a point. No allocation.
  std::optional<PointLocation> locate(const Vec3& p, double tolerance = 1e-10) const;

  /// Fallback for points slightly outside the mesh: the tetrahedron closest to p (solid distance,
  /// closest_point_in_tetrahedron) with the clamped barycentric coordinates of the closest point
  /// (all in [0, 1]) and `distance` = |p − closest point| (m, 0 inside). Ties in distance go to
  /// the lowest tetrahedron index. std::nullopt when no tetrahedron lies within `max_distance`
  /// (m). No allocation.
  std::optional<PointLocation> locate_nearest(const Vec3& p,
                                              double max_distance = std::numeric_limits<double>::infinity()) const;

  /// Barycentric coordinates of p in tetrahedron `e` (may be negative outside it).
  Eigen::Vector4d barycentric(Index e, const Vec3& p) const;
  /// The point Σ_i w_i x_{tet(e, i)} of tetrahedron `e` at the current positions, m.
  Vec3 point(Index e, const Eigen::Vector4d& w) const;

  const Positions& positions() const { return m_positions; }
  const Tetrahedra& tetrahedra() const { return m_tetrahedra; }

private:
  Vec3 node(Index e, int i) const { return m_positions.row(m_tetrahedra(e, i)).transpose(); }
  void compute_boxes();

  Positions m_positions;
  Tetrahedra m_tetrahedra;
  std::vector<Aabb> m_boxes;  ///< per tetrahedron
  double m_max_extent = 0.0;  ///< largest box side over all tetrahedra, m
  AabbTree m_tree;
};

}  // namespace isoneedle
