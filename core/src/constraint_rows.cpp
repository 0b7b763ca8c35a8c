#include "isoneedle/core/constraint_rows.hpp"

#include <cmath>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {

namespace {

Vec3 row_of(const Positions& positions, Index node) {
  ISONEEDLE_ASSERT(node >= 0 && node < positions.rows(), "point node index out of range");
  return positions.row(node).transpose();
}

}  // namespace

Vec3 needle_point_position(const Positions& positions, const PointOnNeedle& point) {
  return (1.0 - point.s) * row_of(positions, point.element) + point.s * row_of(positions, point.element + 1);
}

Vec3 tetrahedron_point_position(const Positions& positions, const PointInTetrahedron& point) {
  Vec3 p = Vec3::Zero();
  for (int i = 0; i < 4; ++i) p += point.barycentric[i] * row_of(positions, point.nodes[static_cast<std::size_t>(i)]);
  return p;
}

Vec3 triangle_point_position(const Positions& positions, const PointOnTriangle& point) {
  Vec3 p = Vec3::Zero();
  for (int i = 0; i < 3; ++i) p += point.barycentric[i] * row_of(positions, point.nodes[static_cast<std::size_t>(i)]);
  return p;
}

std::pair<Vec3, Vec3> orthonormal_complement(const Vec3& axis) {
  const double length = axis.norm();
  ISONEEDLE_ASSERT(std::isfinite(length) && length > 0.0, "orthonormal_complement needs a finite non-zero axis");
  const Vec3 a = axis / length;
  // Minimal rotation R taking e_z to a, applied to e_x (Frisvad 2012). Singular only at a = −e_z.
  const double one_plus_z = 1.0 + a.z();
  Vec3 u;
  if (one_plus_z > 1e-12) {
    u = Vec3(1.0 - a.x() * a.x() / one_plus_z, -a.x() * a.y() / one_plus_z, -a.x());
  } else {
    u = Vec3::UnitX();
  }
  // Re-orthonormalise: removes the cancellation error of 1/(1+z) near the south pole.
  u -= u.dot(a) * a;
  u.normalize();
  const Vec3 v = a.cross(u);
  return {u, v};
}

std::pair<Vec3, Vec3> orthonormal_complement(const Vec3& axis, const Vec3& reference) {
  const double length = axis.norm();
  ISONEEDLE_ASSERT(std::isfinite(length) && length > 0.0, "orthonormal_complement needs a finite non-zero axis");
  const Vec3 a = axis / length;
  Vec3 u = reference - reference.dot(a) * a;
  const double ref_norm = reference.norm();
  const double u_norm = u.norm();
  if (!(std::isfinite(u_norm) && ref_norm > 0.0 && u_norm > 1e-9 * ref_norm)) return orthonormal_complement(axis);
  u /= u_norm;
  return {u, a.cross(u)};
}

ConstraintRows::ConstraintRows(std::vector<Index> dof_counts)
    : m_dof_counts(std::move(dof_counts)), m_terms(m_dof_counts.size()) {
  for (Index n : m_dof_counts) ISONEEDLE_ASSERT(n >= 0, "dof counts must be non-negative");
}

Index ConstraintRows::dof_count(int object) const {
  ISONEEDLE_ASSERT(object >= 0 && object < object_count(), "object id out of range");
  return m_dof_counts[static_cast<std::size_t>(object)];
}

Index ConstraintRows::add_row(RowKind kind, double violation_delta, int normal_row, double friction_coefficient) {
  if (kind == RowKind::friction) {
    ISONEEDLE_ASSERT(normal_row == -1 || (normal_row >= 0 && normal_row < size()),
                     "a friction row's normal row must be an earlier row or -1");
    ISONEEDLE_ASSERT(normal_row == -1 || m_kinds[static_cast<std::size_t>(normal_row)] != RowKind::friction,
                     "a friction row's normal row must not be a friction row");
    ISONEEDLE_ASSERT(std::isfinite(friction_coefficient) && friction_coefficient >= 0.0,
                     "friction coefficient must be finite and >= 0");
  } else {
    ISONEEDLE_ASSERT(normal_row == -1 && friction_coefficient == 0.0,
                     "only friction rows take a normal row and a friction coefficient");
  }
  m_kinds.push_back(kind);
  m_delta.push_back(violation_delta);
  m_normal_rows.push_back(normal_row);
  m_friction.push_back(friction_coefficient);
  m_violations_dirty = true;
  return size() - 1;
}

void ConstraintRows::set_violation(Index row, double violation_delta) {
  ISONEEDLE_ASSERT(row >= 0 && row < size(), "row index out of range");
  m_delta[static_cast<std::size_t>(row)] = violation_delta;
  m_violations_dirty = true;
}

void ConstraintRows::check_row_object(Index row, int object) const {
  ISONEEDLE_ASSERT(row >= 0 && row < size(), "row index out of range");
  ISONEEDLE_ASSERT(object >= 0 && object < object_count(), "object id out of range");
}

void ConstraintRows::add_dof_term(Index row, int object, Index dof, double coefficient) {
  check_row_object(row, object);
  ISONEEDLE_ASSERT(dof >= 0 && dof < m_dof_counts[static_cast<std::size_t>(object)], "dof index out of range");
  m_terms[static_cast<std::size_t>(object)].push_back(
      Term{static_cast<int>(row), static_cast<int>(dof), coefficient});
}

void ConstraintRows::add_point_term(Index row, int object, const PointOnNeedle& point, const Vec3& direction,
                                    double sign) {
  const Index a = point.element, b = point.element + 1;
  const Vec3 d = sign * direction;
  for (int k = 0; k < 3; ++k) {
    add_dof_term(row, object, 6 * a + k, (1.0 - point.s) * d[k]);
    add_dof_term(row, object, 6 * b + k, point.s * d[k]);
  }
}

void ConstraintRows::add_point_term(Index row, int object, const PointInTetrahedron& point, const Vec3& direction,
                                    double sign) {
  const Vec3 d = sign * direction;
  for (int i = 0; i < 4; ++i)
    for (int k = 0; k < 3; ++k)
      add_dof_term(row, object, 3 * point.nodes[static_cast<std::size_t>(i)] + k, point.barycentric[i] * d[k]);
}

void ConstraintRows::add_point_term(Index row, int object, const PointOnTriangle& point, const Vec3& direction,
                                    double sign) {
  const Vec3 d = sign * direction;
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k)
      add_dof_term(row, object, 3 * point.nodes[static_cast<std::size_t>(i)] + k, point.barycentric[i] * d[k]);
}

Index ConstraintRows::add_point_pair_row(RowKind kind, int needle_object, const PointOnNeedle& a, const Vec3& a_free,
                                         int tissue_object, const PointInTetrahedron& b, const Vec3& b_free,
                                         const Vec3& n, int normal_row, double friction_coefficient) {
  const Index row = add_row(kind, -n.dot(a_free - b_free), normal_row, friction_coefficient);
  add_point_term(row, needle_object, a, n, 1.0);
  add_point_term(row, tissue_object, b, n, -1.0);
  return row;
}

Index ConstraintRows::add_point_pair_row(RowKind kind, int needle_object, const PointOnNeedle& a, const Vec3& a_free,
                                         int tissue_object, const PointOnTriangle& b, const Vec3& b_free,
                                         const Vec3& n, int normal_row, double friction_coefficient) {
  const Index row = add_row(kind, -n.dot(a_free - b_free), normal_row, friction_coefficient);
  add_point_term(row, needle_object, a, n, 1.0);
  add_point_term(row, tissue_object, b, n, -1.0);
  return row;
}

template <class TissuePoint>
Index ConstraintRows::coincidence_rows(int needle_object, const PointOnNeedle& needle_point, const Vec3& needle_free,
                                       int tissue_object, const TissuePoint& tissue_point, const Vec3& tissue_free,
                                       std::span<const Vec3> directions) {
  ISONEEDLE_ASSERT(directions.size() == 2 || directions.size() == 3, "coincidence takes 2 or 3 directions");
  const Index first = size();
  for (const Vec3& n : directions)
    add_point_pair_row(RowKind::bilateral, needle_object, needle_point, needle_free, tissue_object, tissue_point,
                       tissue_free, n);
  return first;
}

Index ConstraintRows::add_point_coincidence_rows(int needle_object, const PointOnNeedle& needle_point,
                                                 const Vec3& needle_free, int tissue_object,
                                                 const PointInTetrahedron& tissue_point, const Vec3& tissue_free,
                                                 std::span<const Vec3> directions) {
  return coincidence_rows(needle_object, needle_point, needle_free, tissue_object, tissue_point, tissue_free,
                          directions);
}

Index ConstraintRows::add_point_coincidence_rows(int needle_object, const PointOnNeedle& needle_point,
                                                 const Vec3& needle_free, int tissue_object,
                                                 const PointOnTriangle& tissue_point, const Vec3& tissue_free,
                                                 std::span<const Vec3> directions) {
  return coincidence_rows(needle_object, needle_point, needle_free, tissue_object, tissue_point, tissue_free,
                          directions);
}

SparseMatrix ConstraintRows::jacobian(int object) const {
  SparseMatrix H;
  jacobian(object, H);
  return H;
}

void ConstraintRows::jacobian(int object, SparseMatrix& H) const {
  ISONEEDLE_ASSERT(object >= 0 && object < object_count(), "object id out of range");
  const std::vector<Term>& terms = m_terms[static_cast<std::size_t>(object)];
  const Index cols = m_dof_counts[static_cast<std::size_t>(object)];
  // resize() keeps the value/index capacity and only reallocates the outer index if cols changes.
  H.resize(size(), cols);
  int* outer = H.outerIndexPtr();
  // Counting sort of the terms by column (stable: insertion order kept within a column).
  for (const Term& t : terms) ++outer[t.dof + 1];
  for (Index c = 0; c < cols; ++c) outer[c + 1] += outer[c];
  m_scratch.resize(terms.size());
  {
    // outer[c] is used as the insertion cursor of column c, then restored.
    for (const Term& t : terms) m_scratch[static_cast<std::size_t>(outer[t.dof]++)] = t;
    for (Index c = cols; c > 0; --c) outer[c] = outer[c - 1];
    outer[0] = 0;
  }
  // Rows within a column: usually already increasing (rows are added in order); insertion sort otherwise.
  for (Index c = 0; c < cols; ++c) {
    for (int k = outer[c] + 1; k < outer[c + 1]; ++k) {
      const Term t = m_scratch[static_cast<std::size_t>(k)];
      int j = k - 1;
      while (j >= outer[c] && m_scratch[static_cast<std::size_t>(j)].row > t.row) {
        m_scratch[static_cast<std::size_t>(j + 1)] = m_scratch[static_cast<std::size_t>(j)];
        --j;
      }
      m_scratch[static_cast<std::size_t>(j + 1)] = t;
    }
  }
  // Compress, summing duplicate (row, column) entries.
  H.resizeNonZeros(static_cast<Index>(terms.size()));
  int* inner = H.innerIndexPtr();
  double* value = H.valuePtr();
  int write = 0;
  int read_begin = 0;
  for (Index c = 0; c < cols; ++c) {
    const int read_end = outer[c + 1];
    const int column_begin = write;
    outer[c] = column_begin;
    for (int k = read_begin; k < read_end; ++k) {
      const Term& t = m_scratch[static_cast<std::size_t>(k)];
      if (write > column_begin && inner[write - 1] == t.row) {
        value[write - 1] += t.value;
      } else {
        inner[write] = t.row;
        value[write] = t.value;
        ++write;
      }
    }
    read_begin = read_end;
  }
  outer[cols] = write;
  H.data().resize(write);
}

const VectorX& ConstraintRows::violations() const {
  if (m_violations_dirty) {
    m_violations = Eigen::Map<const VectorX>(m_delta.data(), size());
    m_violations_dirty = false;
  }
  return m_violations;
}

bool ConstraintRows::bilateral_only() const {
  for (RowKind k : m_kinds)
    if (k != RowKind::bilateral) return false;
  return true;
}

void ConstraintRows::clear() {
  for (auto& t : m_terms) t.clear();
  m_kinds.clear();
  m_delta.clear();
  m_normal_rows.clear();
  m_friction.clear();
  m_violations_dirty = true;
}

}  // namespace isoneedle
