#include "isoneedle/core/collision/tetrahedron_locator.hpp"

#include <cmath>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/primitives.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

TetrahedronLocator::TetrahedronLocator(const Positions& positions, const Tetrahedra& tetrahedra)
    : m_positions(positions), m_tetrahedra(tetrahedra) {
  for (Index e = 0; e < tetrahedra.rows(); ++e)
    for (int i = 0; i < 4; ++i)
      if (tetrahedra(e, i) < 0 || tetrahedra(e, i) >= positions.rows())
        throw InputError("tetrahedron " + std::to_string(e),
                         "node index " + std::to_string(tetrahedra(e, i)) + " out of range [0, " +
                             std::to_string(positions.rows()) + ")");
  for (Index i = 0; i < positions.rows(); ++i)
    if (!positions.row(i).allFinite()) throw InputError("node " + std::to_string(i), "non-finite position");
  m_boxes.resize(static_cast<std::size_t>(tetrahedra.rows()));
  compute_boxes();
  m_tree.build(m_boxes);
}

void TetrahedronLocator::compute_boxes() {
  m_max_extent = 0.0;
  for (Index e = 0; e < m_tetrahedra.rows(); ++e) {
    Aabb b;
    for (int i = 0; i < 4; ++i) b.extend(node(e, i));
    m_boxes[static_cast<std::size_t>(e)] = b;
    m_max_extent = std::max(m_max_extent, b.max_extent());
  }
}

void TetrahedronLocator::update(const Positions& positions) {
  ISONEEDLE_ASSERT(positions.rows() == m_positions.rows(), "update needs the node count of construction");
  for (Index i = 0; i < positions.rows(); ++i)
    if (!positions.row(i).allFinite()) throw NumericalError("node " + std::to_string(i) + ": non-finite position");
  m_positions = positions;  // same size: Eigen copies in place
  compute_boxes();
  m_tree.refit(m_boxes);
}

Eigen::Vector4d TetrahedronLocator::barycentric(Index e, const Vec3& p) const {
  ISONEEDLE_ASSERT(e >= 0 && e < m_tetrahedra.rows(), "tetrahedron index out of range");
  return tetrahedron_barycentric(p, node(e, 0), node(e, 1), node(e, 2), node(e, 3));
}

Vec3 TetrahedronLocator::point(Index e, const Eigen::Vector4d& w) const {
  ISONEEDLE_ASSERT(e >= 0 && e < m_tetrahedra.rows(), "tetrahedron index out of range");
  return w[0] * node(e, 0) + w[1] * node(e, 1) + w[2] * node(e, 2) + w[3] * node(e, 3);
}

std::optional<PointLocation> TetrahedronLocator::locate(const Vec3& p, double tolerance) const {
  ISONEEDLE_ASSERT(tolerance >= 0.0, "locate tolerance must be ≥ 0");
  // {λ ≥ −τ} is the tetrahedron scaled by 1 + 4τ about its centroid, which stays inside its box
  // grown by 4τ·extent; the 1e-12 term absorbs rounding of the box and barycentric arithmetic.
  const double margin = (4.0 * tolerance + 1e-12) * m_max_extent;
  std::optional<PointLocation> best;
  const double bound = 0.0;
  m_tree.search([&](const Aabb& b) { return b.contains(p, margin) ? 0.0 : 1.0; },
                [&](Index e) {
                  if (best && best->tetrahedron < e) return;
                  if (!m_boxes[static_cast<std::size_t>(e)].contains(p, margin)) return;
                  const Eigen::Vector4d l = barycentric(e, p);
                  if ((l.array() >= -tolerance).all()) best = PointLocation{e, l, 0.0};
                },
                bound);
  return best;
}

std::optional<PointLocation> TetrahedronLocator::locate_nearest(const Vec3& p, double max_distance) const {
  ISONEEDLE_ASSERT(!(max_distance < 0.0), "max_distance must be ≥ 0");
  std::optional<PointLocation> best;
  double best_distance = max_distance;
  // The box lower bound is compared with a relative slack so rounding never prunes a tetrahedron
  // at exactly the best distance (needed for the lowest-index tie rule).
  double bound = max_distance * max_distance;
  m_tree.search([&](const Aabb& b) { return b.squared_distance(p) * (1.0 - 1e-12); },
                [&](Index e) {
                  const std::optional<TetrahedronPoint> c =
                      closest_point_in_tetrahedron(p, node(e, 0), node(e, 1), node(e, 2), node(e, 3));
                  if (!c || !(c->distance <= best_distance)) return;
                  if (best && c->distance == best->distance && e > best->tetrahedron) return;
                  best = PointLocation{e, c->barycentric, c->distance};
                  best_distance = c->distance;
                  bound = c->distance * c->distance;
                },
                bound);
  return best;
}

}  // namespace isoneedle
