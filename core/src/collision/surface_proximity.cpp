#include "isoneedle/core/collision/surface_proximity.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/primitives.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

SurfaceProximity::SurfaceProximity(const Positions& positions, const Triangles& triangles)
    : m_positions(positions), m_triangles(triangles) {
  const Index nf = triangles.rows();
  for (Index f = 0; f < nf; ++f)
    for (int i = 0; i < 3; ++i)
      if (triangles(f, i) < 0 || triangles(f, i) >= positions.rows())
        throw InputError("triangle " + std::to_string(f),
                         "node index " + std::to_string(triangles(f, i)) + " out of range [0, " +
                             std::to_string(positions.rows()) + ")");
  for (Index i = 0; i < positions.rows(); ++i)
    if (!positions.row(i).allFinite()) throw InputError("node " + std::to_string(i), "non-finite position");
  // Unique undirected edges, numbered in sorted (min node, max node) order.
  struct EdgeRecord {
    std::array<int, 2> key;
    int face;
    int local;
  };
  std::vector<EdgeRecord> edges;
  edges.reserve(static_cast<std::size_t>(3 * nf));
  for (Index f = 0; f < nf; ++f)
    for (int k = 0; k < 3; ++k) {
      const int a = triangles(f, k), b = triangles(f, (k + 1) % 3);
      edges.push_back({{std::min(a, b), std::max(a, b)}, static_cast<int>(f), k});
    }
  std::sort(edges.begin(), edges.end(), [](const EdgeRecord& x, const EdgeRecord& y) {
    if (x.key != y.key) return x.key < y.key;
    return x.face < y.face || (x.face == y.face && x.local < y.local);
  });
  m_face_edges.resize(nf, 3);
  int edge_count = 0;
  for (std::size_t i = 0; i < edges.size(); ++i) {
    if (i > 0 && edges[i].key != edges[i - 1].key) ++edge_count;
    m_face_edges(edges[i].face, edges[i].local) = edge_count;
  }
  if (!edges.empty()) ++edge_count;
  m_edge_normals.resize(static_cast<std::size_t>(edge_count));
  m_vertex_normals.resize(static_cast<std::size_t>(positions.rows()));
  m_face_normals.resize(static_cast<std::size_t>(nf));
  m_boxes.resize(static_cast<std::size_t>(nf));
  compute_geometry();
  m_tree.build(m_boxes);
}

void SurfaceProximity::compute_geometry() {
  const Index nf = m_triangles.rows();
  std::fill(m_edge_normals.begin(), m_edge_normals.end(), Vec3::Zero());
  std::fill(m_vertex_normals.begin(), m_vertex_normals.end(), Vec3::Zero());
  Aabb all;
  for (Index f = 0; f < nf; ++f) {
    const std::array<Vec3, 3> x{node(f, 0), node(f, 1), node(f, 2)};
    Aabb b;
    for (const Vec3& v : x) b.extend(v);
    m_boxes[static_cast<std::size_t>(f)] = b;
    all.extend(b);
    const Vec3 n = triangle_normal(x[0], x[1], x[2]);
    m_face_normals[static_cast<std::size_t>(f)] = n;
    for (int k = 0; k < 3; ++k) {
      m_edge_normals[static_cast<std::size_t>(m_face_edges(f, k))] += n;
      // Angle-weighted vertex pseudo-normal (Thürmer & Wüthrich 1998; Bærentzen & Aanæs 2005).
      const Vec3 e1 = x[static_cast<std::size_t>((k + 1) % 3)] - x[static_cast<std::size_t>(k)];
      const Vec3 e2 = x[static_cast<std::size_t>((k + 2) % 3)] - x[static_cast<std::size_t>(k)];
      const double angle = std::atan2(e1.cross(e2).norm(), e1.dot(e2));
      m_vertex_normals[static_cast<std::size_t>(m_triangles(f, k))] += angle * n;
    }
  }
  for (Vec3& n : m_edge_normals) n = n.norm() > 0.0 ? Vec3(n.normalized()) : Vec3::Zero();
  for (Vec3& n : m_vertex_normals) n = n.norm() > 0.0 ? Vec3(n.normalized()) : Vec3::Zero();
  m_margin = nf > 0 ? 1e-12 * (all.hi - all.lo).norm() : 0.0;
}

void SurfaceProximity::update(const Positions& positions) {
  ISONEEDLE_ASSERT(positions.rows() == m_positions.rows(), "update needs the node count of construction");
  for (Index i = 0; i < positions.rows(); ++i)
    if (!positions.row(i).allFinite()) throw NumericalError("node " + std::to_string(i) + ": non-finite position");
  m_positions = positions;
  compute_geometry();
  m_tree.refit(m_boxes);
}

Vec3 SurfaceProximity::pseudo_normal(Index f, const Vec3& w) const {
  const int zeros = int(w[0] == 0.0) + int(w[1] == 0.0) + int(w[2] == 0.0);
  Vec3 n = m_face_normals[static_cast<std::size_t>(f)];
  if (zeros == 2) {  // a corner: the one nonzero weight
    int k = 0;
    w.maxCoeff(&k);
    n = m_vertex_normals[static_cast<std::size_t>(m_triangles(f, k))];
  } else if (zeros == 1) {  // an edge: the one opposite the zero weight, edge (k+1, k+2)
    int k = 0;
    w.minCoeff(&k);
    n = m_edge_normals[static_cast<std::size_t>(m_face_edges(f, (k + 1) % 3))];
  }
  return n.squaredNorm() > 0.0 ? n : m_face_normals[static_cast<std::size_t>(f)];
}

std::optional<SurfacePoint> SurfaceProximity::closest_point(const Vec3& p, double max_distance) const {
  ISONEEDLE_ASSERT(!(max_distance < 0.0), "max_distance must be ≥ 0");
  Index best_f = -1;
  TrianglePoint best_tp{};
  double best_d2 = max_distance * max_distance;
  double bound = best_d2;
  // Relative slack on the box bound: rounding never prunes a triangle at exactly the best distance.
  m_tree.search([&](const Aabb& b) { return b.squared_distance(p) * (1.0 - 1e-12); },
                [&](Index f) {
                  const TrianglePoint tp = closest_point_on_triangle(p, node(f, 0), node(f, 1), node(f, 2));
                  const double d2 = (p - tp.point).squaredNorm();
                  if (!(d2 <= best_d2)) return;
                  if (best_f >= 0 && d2 == best_d2 && f > best_f) return;
                  best_f = f;
                  best_tp = tp;
                  best_d2 = d2;
                  bound = d2;
                },
                bound);
  if (best_f < 0) return std::nullopt;
  SurfacePoint r;
  r.triangle = best_f;
  r.barycentric = best_tp.barycentric;
  r.point = best_tp.point;
  r.distance = std::sqrt(best_d2);
  r.face_normal = m_face_normals[static_cast<std::size_t>(best_f)];
  r.normal = pseudo_normal(best_f, best_tp.barycentric);
  r.signed_distance = (p - r.point).dot(r.normal) < 0.0 ? -r.distance : r.distance;
  return r;
}

std::optional<SurfaceCrossing> SurfaceProximity::segment_intersection(const Vec3& p0, const Vec3& p1) const {
  const Vec3 d = p1 - p0;
  Index best_f = -1;
  SegmentTriangleHit best_hit{};
  double bound = 1.0;
  m_tree.search([&](const Aabb& b) { return segment_box_entry(p0, d, b, m_margin); },
                [&](Index f) {
                  const std::optional<SegmentTriangleHit> h =
                      segment_triangle_intersection(p0, p1, node(f, 0), node(f, 1), node(f, 2), k_crossing_tolerance);
                  if (!h) return;
                  if (best_f >= 0 && (h->t > best_hit.t || (h->t == best_hit.t && f > best_f))) return;
                  best_f = f;
                  best_hit = *h;
                  bound = h->t;
                },
                bound);
  if (best_f < 0) return std::nullopt;
  SurfaceCrossing c;
  c.triangle = best_f;
  c.barycentric = best_hit.barycentric;
  c.t = best_hit.t;
  c.point = best_hit.point;
  c.normal = m_face_normals[static_cast<std::size_t>(best_f)];
  c.entering = d.dot(c.normal) < 0.0;
  return c;
}

}  // namespace isoneedle
