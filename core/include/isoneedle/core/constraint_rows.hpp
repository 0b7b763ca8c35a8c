#pragma once
/// Constraint rows of the four-step Lagrange-multiplier method (paper §II, eq. (1)–(2); docs/design.md §4;
/// docs/constraints.md): the per-object Jacobians H_n, the violations δ and the row laws.
#include <array>
#include <span>
#include <utility>
#include <vector>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// The law a row obeys (docs/constraints.md "Row kinds"). With w = Wλ − δ the value of g after the
/// correction (to first order):
///  - bilateral:  w = 0, λ free;
///  - unilateral: w ≥ 0, λ ≥ 0, w·λ = 0 (contact, puncture before entry);
///  - friction:   tangential row bounded by its normal row k: |λ| ≤ μ|λ_k|, w = 0 strictly inside the
///                bound, λ·w ≤ 0 on it (the force opposes the slip). Without a normal row (k = −1)
///                the bound is the constant μ itself, in N (Tresca friction, e.g. axial needle friction).
enum class RowKind { bilateral, unilateral, friction };

/// A point on needle element `element` (chain: node a = element, node b = element + 1) at parameter
/// s ∈ [0,1]: p = (1−s) p_a + s p_b. Only the node translations enter (linear interpolation); the node
/// rotations are not used by a row built on this point. Needle nodes carry 6 DOFs (translation first).
struct PointOnNeedle {
  Index element = 0;
  double s = 0.0;
};

/// A tissue material point in tetrahedron `tetrahedron` with barycentric coordinates (sum 1) on
/// `nodes` (the tetrahedron's 4 mesh nodes): p = Σ b_i p_{nodes[i]}. Tissue nodes carry 3 DOFs.
struct PointInTetrahedron {
  Index tetrahedron = 0;
  Eigen::Vector4d barycentric = Eigen::Vector4d::Constant(0.25);
  std::array<Index, 4> nodes{};
};

/// A point on surface triangle `triangle` (skin membrane or organ surface), barycentric coordinates
/// (sum 1) on its 3 nodes: p = Σ b_i p_{nodes[i]}. Surface nodes carry 3 DOFs.
struct PointOnTriangle {
  Index triangle = 0;
  Eigen::Vector3d barycentric = Eigen::Vector3d::Constant(1.0 / 3.0);
  std::array<Index, 3> nodes{};
};

/// p = (1−s) p_a + s p_b (m) of `point` on a needle with `#N by 3` node positions (m).
Vec3 needle_point_position(const Positions& positions, const PointOnNeedle& point);
/// p = Σ b_i p_{nodes[i]} (m) of `point` in a tetrahedron, `#N by 3` node positions (m).
Vec3 tetrahedron_point_position(const Positions& positions, const PointInTetrahedron& point);
/// p = Σ b_i p_{nodes[i]} (m) of `point` on a triangle, `#N by 3` node positions (m).
Vec3 triangle_point_position(const Positions& positions, const PointOnTriangle& point);

/// Two unit vectors (u, v) orthogonal to `axis` (any non-zero length), with u × v = â (right-handed).
/// Choice: (u, v) = R(e_x, e_y), R the minimal rotation taking e_z to â (Frisvad 2012's formula,
/// re-orthonormalised). It is smooth on the whole sphere except at â = −e_z, where no continuous
/// choice exists (hairy-ball theorem) and the fixed value u = e_x, v = −e_y is returned.
/// For frames that must stay continuous along a moving needle, use the overload with a reference.
/// Throws ContractViolation (assert) for a zero or non-finite axis.
std::pair<Vec3, Vec3> orthonormal_complement(const Vec3& axis);

/// As above, but u is the normalised projection of `reference` onto the plane ⟂ â (v = â × u), which
/// is continuous in â wherever `reference` is not parallel to it: pass the previous step's u to
/// transport the pair along the needle. Falls back to orthonormal_complement(axis) when the
/// projection is shorter than 1e-9·|reference| (or reference is zero).
std::pair<Vec3, Vec3> orthonormal_complement(const Vec3& axis, const Vec3& reference);

/// Accumulates the rows of one constraint problem over objects 0..N−1 (needle, tissue, skin, ...).
///
/// Row r stands for a scalar constraint function g_r(x) of the DOFs of one or two objects. Its
/// Jacobian row in object n is ∂g_r/∂x_n (linearised at the start of the step), stored sparse;
/// δ_r = −g_r(x_free) is supplied by the caller. With W = Σ_n H_n A_n⁻¹ H_nᵀ the solver finds
/// W λ = δ (bilateral case) and the corrected increments are dx_n = dx_free,n + A_n⁻¹ H_nᵀ λ
/// (λ in N, or N·m for angular rows). See docs/constraints.md "Sign and scale of λ".
///
/// Typical use per step: clear(), then add_row + add_point_term/add_dof_term (or the helpers), then
/// jacobian(n, H_n) for every object. clear() keeps all capacity, and jacobian(n, H) reuses H's
/// storage, so a step with the same row pattern as the previous one does not allocate.
class ConstraintRows {
public:
  /// `dof_counts[n]` = #DOFs of object n (ObjectState::dof_count()), each ≥ 0.
  explicit ConstraintRows(std::vector<Index> dof_counts);

  int object_count() const { return static_cast<int>(m_dof_counts.size()); }
  Index dof_count(int object) const;
  /// Number of rows m.
  Index size() const { return static_cast<Index>(m_kinds.size()); }

  /// Appends an empty row and returns its index. `violation_delta` δ = −g(x_free) (m, or rad for an
  /// angular row). For a friction row, `normal_row` is the index of an earlier non-friction row (its
  /// normal force bounds this row: |λ| ≤ μ|λ_k|) or −1 for a constant bound μ in N; μ =
  /// `friction_coefficient` ≥ 0. Non-friction rows must pass normal_row = −1 and μ = 0 (asserted).
  Index add_row(RowKind kind, double violation_delta, int normal_row = -1, double friction_coefficient = 0.0);
  /// Overwrites δ of `row`.
  void set_violation(Index row, double violation_delta);

  /// Adds sign·dᵀ ∂p/∂x_object to `row`: for a needle point (6-DOF nodes) the entries
  /// sign·(1−s)·d and sign·s·d on the translations of nodes a, b; for a tetrahedron or triangle point
  /// (3-DOF nodes) sign·b_i·d on node i. `direction` d is not normalised here (its length scales the
  /// row); `sign` is typically +1 for the needle side and −1 for the tissue side of g = n·(p_needle − p_tissue).
  void add_point_term(Index row, int object, const PointOnNeedle& point, const Vec3& direction, double sign);
  void add_point_term(Index row, int object, const PointInTetrahedron& point, const Vec3& direction, double sign);
  void add_point_term(Index row, int object, const PointOnTriangle& point, const Vec3& direction, double sign);
  /// Adds `coefficient` to H(row, dof) of `object` (e.g. a prescribed base DOF: g = x_dof − target).
  /// Entries added twice to the same (row, dof) are summed.
  void add_dof_term(Index row, int object, Index dof, double coefficient);

  /// One row of g = n·(p_a − p_b) between needle point `a` (object `needle_object`) and a tissue
  /// point `b` (object `tissue_object`), δ = −n·(p_a_free − p_b_free) from the caller's free positions
  /// (m). Returns the row index. `kind`, `normal_row`, `friction_coefficient` as in add_row.
  Index add_point_pair_row(RowKind kind, int needle_object, const PointOnNeedle& a, const Vec3& a_free,
                           int tissue_object, const PointInTetrahedron& b, const Vec3& b_free, const Vec3& n,
                           int normal_row = -1, double friction_coefficient = 0.0);
  Index add_point_pair_row(RowKind kind, int needle_object, const PointOnNeedle& a, const Vec3& a_free,
                           int tissue_object, const PointOnTriangle& b, const Vec3& b_free, const Vec3& n,
                           int normal_row = -1, double friction_coefficient = 0.0);

  /// Bilateral coincidence of a needle point and a tissue point along the given orthonormal
  /// `directions` (2 rows: the lateral directions of a shaft coupling or of the tip; 3 rows: full
  /// coincidence, e.g. skin entry): g_k = n_kᵀ(p_needle − p_tissue), δ_k = −n_kᵀ(p_needle_free −
  /// p_tissue_free). Returns the index of the first row; the rows are consecutive.
  Index add_point_coincidence_rows(int needle_object, const PointOnNeedle& needle_point, const Vec3& needle_free,
                                   int tissue_object, const PointInTetrahedron& tissue_point,
                                   const Vec3& tissue_free, std::span<const Vec3> directions);
  Index add_point_coincidence_rows(int needle_object, const PointOnNeedle& needle_point, const Vec3& needle_free,
                                   int tissue_object, const PointOnTriangle& tissue_point, const Vec3& tissue_free,
                                   std::span<const Vec3> directions);

  /// H_n (`m by dof_count(object)`), duplicates summed, compressed, rows sorted within columns.
  SparseMatrix jacobian(int object) const;
  /// Same, written into `H`, reusing its storage (no allocation when the pattern size repeats).
  void jacobian(int object, SparseMatrix& H) const;

  /// δ (`m`), m or rad.
  const VectorX& violations() const;
  const std::vector<RowKind>& kinds() const { return m_kinds; }
  /// Normal row of each row (−1 for none).
  const std::vector<int>& normal_rows() const { return m_normal_rows; }
  /// μ of each row (0 for non-friction rows).
  const std::vector<double>& friction_coefficients() const { return m_friction; }
  /// True if every row is bilateral (the solver then uses a direct factorization).
  bool bilateral_only() const;

  /// Removes all rows; keeps the object list and all capacity.
  void clear();

private:
  struct Term {
    int row;
    int dof;
    double value;
  };
  void check_row_object(Index row, int object) const;
  template <class TissuePoint>
  Index coincidence_rows(int needle_object, const PointOnNeedle& needle_point, const Vec3& needle_free,
                         int tissue_object, const TissuePoint& tissue_point, const Vec3& tissue_free,
                         std::span<const Vec3> directions);

  std::vector<Index> m_dof_counts;
  std::vector<std::vector<Term>> m_terms;  // per object, in insertion order
  std::vector<RowKind> m_kinds;
  std::vector<double> m_delta;
  std::vector<int> m_normal_rows;
  std::vector<double> m_friction;
  mutable VectorX m_violations;  // cache of m_delta as an Eigen vector
  mutable bool m_violations_dirty = true;
  mutable std::vector<Term> m_scratch;  // column-sorted terms while building a Jacobian
};

}  // namespace isoneedle
