// Constraint rows: Jacobians against finite differences of g, sparse assembly, and the end-to-end
// algebra of the four-step method (W λ = δ, dx = dx_free + A⁻¹ Hᵀ λ) on a linear bilateral g.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <functional>
#include <limits>
#include <random>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/constraint_solver.hpp"
#include "support/random_dense.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

using test::random_matrix;

Vec3 random_unit(std::mt19937& rng) {
  std::normal_distribution<double> n;
  Vec3 v(n(rng), n(rng), n(rng));
  return v.normalized();
}

/// Node positions of an object from its DOF vector (translations only; stride 3 or 6).
Positions positions_from_dofs(const VectorX& x, int dofs_per_node) {
  const Index nodes = x.size() / dofs_per_node;
  Positions p(nodes, 3);
  for (Index i = 0; i < nodes; ++i) p.row(i) = x.segment<3>(dofs_per_node * i).transpose();
  return p;
}

Eigen::Vector4d random_barycentric4(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(0.05, 1.0);
  Eigen::Vector4d b(u(rng), u(rng), u(rng), u(rng));
  return b / b.sum();
}

Eigen::Vector3d random_barycentric3(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(0.05, 1.0);
  Eigen::Vector3d b(u(rng), u(rng), u(rng));
  return b / b.sum();
}

/// Central finite difference of g with respect to every entry of x (g is linear: exact up to rounding).
VectorX finite_difference(const std::function<double(const VectorX&)>& g, const VectorX& x, double h) {
  VectorX d(x.size());
  for (Index i = 0; i < x.size(); ++i) {
    VectorX xp = x, xm = x;
    xp[i] += h;
    xm[i] -= h;
    d[i] = (g(xp) - g(xm)) / (2 * h);
  }
  return d;
}

TEST(ConstraintRows, PointPositionsInterpolate) {
  Positions p(3, 3);
  p << 0, 0, 0, 1, 0, 0, 1, 2, 0;
  EXPECT_TRUE(needle_point_position(p, PointOnNeedle{1, 0.25}).isApprox(Vec3(1, 0.5, 0)));
  EXPECT_TRUE(needle_point_position(p, PointOnNeedle{0, 0.0}).isApprox(Vec3(0, 0, 0)));
  Positions q(4, 3);
  q << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  const PointInTetrahedron t{0, Eigen::Vector4d(0.1, 0.2, 0.3, 0.4), {0, 1, 2, 3}};
  EXPECT_TRUE(tetrahedron_point_position(q, t).isApprox(Vec3(0.2, 0.3, 0.4)));
  const PointOnTriangle tri{0, Eigen::Vector3d(0.5, 0.25, 0.25), {1, 2, 3}};
  EXPECT_TRUE(triangle_point_position(q, tri).isApprox(Vec3(0.5, 0.25, 0.25)));
}

TEST(ConstraintRows, JacobianMatchesFiniteDifferencesOfG) {
  SEEDED_RNG(rng);
  const int needle_nodes = 5, tissue_nodes = 7, skin_nodes = 4;
  ConstraintRows rows({6 * needle_nodes, 3 * tissue_nodes, 3 * skin_nodes});
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int trial = 0; trial < 10; ++trial) {
    rows.clear();
    const VectorX xn = random_matrix(6 * needle_nodes, 1, rng);
    const VectorX xt = random_matrix(3 * tissue_nodes, 1, rng);
    const VectorX xs = random_matrix(3 * skin_nodes, 1, rng);
    const PointOnNeedle a{static_cast<Index>(rng() % (needle_nodes - 1)), unit(rng)};
    const PointInTetrahedron b{3, random_barycentric4(rng), {0, 2, 3, 6}};
    const PointOnTriangle c{1, random_barycentric3(rng), {3, 0, 2}};
    const Vec3 n1 = random_unit(rng), n2 = random_unit(rng);

    // g1 = n1·(p_needle − p_tet), g2 = n2·(p_needle − p_tri); free positions = the current ones.
    auto g1 = [&](const VectorX& x_needle, const VectorX& x_tissue) {
      return n1.dot(needle_point_position(positions_from_dofs(x_needle, 6), a) -
                    tetrahedron_point_position(positions_from_dofs(x_tissue, 3), b));
    };
    auto g2 = [&](const VectorX& x_needle, const VectorX& x_skin) {
      return n2.dot(needle_point_position(positions_from_dofs(x_needle, 6), a) -
                    triangle_point_position(positions_from_dofs(x_skin, 3), c));
    };
    const Vec3 pa = needle_point_position(positions_from_dofs(xn, 6), a);
    const Vec3 pb = tetrahedron_point_position(positions_from_dofs(xt, 3), b);
    const Vec3 pc = triangle_point_position(positions_from_dofs(xs, 3), c);
    const Index r1 = rows.add_point_pair_row(RowKind::unilateral, 0, a, pa, 1, b, pb, n1);
    const Index r2 = rows.add_point_pair_row(RowKind::bilateral, 0, a, pa, 2, c, pc, n2);
    ASSERT_EQ(rows.size(), 2);

    EXPECT_NEAR(rows.violations()[r1], -g1(xn, xt), 1e-14);
    EXPECT_NEAR(rows.violations()[r2], -g2(xn, xs), 1e-14);
    EXPECT_EQ(rows.kinds()[static_cast<std::size_t>(r1)], RowKind::unilateral);

    const MatrixX Hn = MatrixX(rows.jacobian(0));
    const MatrixX Ht = MatrixX(rows.jacobian(1));
    const MatrixX Hs = MatrixX(rows.jacobian(2));
    ASSERT_EQ(Hn.rows(), 2);
    ASSERT_EQ(Hn.cols(), 6 * needle_nodes);
    ASSERT_EQ(Ht.cols(), 3 * tissue_nodes);
    const double h = 1e-6;
    const VectorX d1n = finite_difference([&](const VectorX& x) { return g1(x, xt); }, xn, h);
    const VectorX d1t = finite_difference([&](const VectorX& x) { return g1(xn, x); }, xt, h);
    const VectorX d2n = finite_difference([&](const VectorX& x) { return g2(x, xs); }, xn, h);
    const VectorX d2s = finite_difference([&](const VectorX& x) { return g2(xn, x); }, xs, h);
    EXPECT_LT((Hn.row(r1).transpose() - d1n).lpNorm<Eigen::Infinity>(), 1e-8);
    EXPECT_LT((Ht.row(r1).transpose() - d1t).lpNorm<Eigen::Infinity>(), 1e-8);
    EXPECT_LT((Hn.row(r2).transpose() - d2n).lpNorm<Eigen::Infinity>(), 1e-8);
    EXPECT_LT((Hs.row(r2).transpose() - d2s).lpNorm<Eigen::Infinity>(), 1e-8);
    EXPECT_EQ(Hs.row(r1).norm(), 0.0);  // row 1 does not touch the skin
    EXPECT_EQ(Ht.row(r2).norm(), 0.0);
    // Rotational DOFs of the needle never enter a point row.
    for (int i = 0; i < needle_nodes; ++i) EXPECT_EQ(Hn.block(0, 6 * i + 3, 2, 3).norm(), 0.0);
    // The rows touch only the interpolated nodes (structural sparsity).
    EXPECT_EQ(rows.jacobian(0).nonZeros(), 2 * 2 * 3);
    EXPECT_EQ(rows.jacobian(1).nonZeros(), 4 * 3);
  }
}

TEST(ConstraintRows, JacobianSumsDuplicatesInAnyOrder) {
  SEEDED_RNG(rng);
  const Index dofs = 17;
  ConstraintRows rows({dofs});
  const int m = 9;
  for (int r = 0; r < m; ++r) rows.add_row(RowKind::bilateral, 0.1 * r);
  Triplets reference;
  std::uniform_real_distribution<double> value(-1.0, 1.0);
  for (int k = 0; k < 200; ++k) {  // random rows (not in order), random DOFs, many duplicates
    const int r = static_cast<int>(rng() % m);
    const int d = static_cast<int>(rng() % dofs);
    const double v = value(rng);
    rows.add_dof_term(r, 0, d, v);
    reference.emplace_back(r, d, v);
  }
  SparseMatrix expected(m, dofs);
  expected.setFromTriplets(reference.begin(), reference.end());
  const SparseMatrix H = rows.jacobian(0);
  EXPECT_TRUE(H.isCompressed());
  EXPECT_LT((MatrixX(H) - MatrixX(expected)).norm(), 1e-13);
  EXPECT_EQ(H.nonZeros(), expected.nonZeros());
  for (Index c = 0; c < H.outerSize(); ++c)
    for (int k = H.outerIndexPtr()[c] + 1; k < H.outerIndexPtr()[c + 1]; ++k)
      EXPECT_LT(H.innerIndexPtr()[k - 1], H.innerIndexPtr()[k]) << "rows sorted and unique in column " << c;
}

TEST(ConstraintRows, ClearKeepsCapacityAndJacobianReusesStorage) {
  ConstraintRows rows({12, 6});
  SparseMatrix H;
  const double* values = nullptr;
  for (int step = 0; step < 3; ++step) {
    rows.clear();
    EXPECT_EQ(rows.size(), 0);
    const double scale = 1.0 + step;
    const Index r0 = rows.add_row(RowKind::bilateral, scale);
    const Index r1 = rows.add_row(RowKind::unilateral, -scale);
    rows.add_point_term(r0, 0, PointOnNeedle{0, 0.5}, Vec3(scale, 0, 0), 1.0);
    rows.add_dof_term(r1, 0, 7, 2.0 * scale);
    rows.add_dof_term(r1, 1, 5, -scale);
    rows.jacobian(0, H);
    if (step == 0) values = H.valuePtr();
    EXPECT_EQ(H.valuePtr(), values) << "same pattern size: storage reused at step " << step;
    ASSERT_EQ(H.rows(), 2);
    ASSERT_EQ(H.cols(), 12);
    EXPECT_EQ(H.nonZeros(), 7);  // 2 nodes × 3 translations (zeros kept: the pattern is value-independent) + 1
    EXPECT_DOUBLE_EQ(H.coeff(0, 0), 0.5 * scale);
    EXPECT_DOUBLE_EQ(H.coeff(0, 6), 0.5 * scale);
    EXPECT_DOUBLE_EQ(H.coeff(1, 7), 2.0 * scale);
    EXPECT_DOUBLE_EQ(rows.violations()[1], -scale);
  }
  rows.set_violation(0, 42.0);
  EXPECT_DOUBLE_EQ(rows.violations()[0], 42.0);
  EXPECT_FALSE(rows.bilateral_only());
}

TEST(ConstraintRows, CorrectionDrivesLinearBilateralConstraintsToZero) {
  SEEDED_RNG(rng);
  // Three objects: needle (6 DOF nodes), tissue and skin (3 DOF nodes), each with a dense SPD A_n.
  const std::vector<int> nodes{6, 8, 5};
  const std::vector<int> stride{6, 3, 3};
  std::vector<Index> dof_counts;
  for (int n = 0; n < 3; ++n) dof_counts.push_back(nodes[n] * stride[n]);
  for (int trial = 0; trial < 5; ++trial) {
    std::vector<MatrixX> A(3);
    std::vector<VectorX> x0(3), dx_free(3);
    for (int n = 0; n < 3; ++n) {
      const MatrixX B = random_matrix(dof_counts[n], dof_counts[n], rng);
      A[n] = B * B.transpose() + MatrixX::Identity(dof_counts[n], dof_counts[n]);
      x0[n] = random_matrix(dof_counts[n], 1, rng);
      dx_free[n] = A[n].llt().solve(VectorX(random_matrix(dof_counts[n], 1, rng)));
    }
    auto positions = [&](int n, const VectorX& dx) { return positions_from_dofs(x0[n] + dx, stride[n]); };

    ConstraintRows rows(dof_counts);
    std::uniform_real_distribution<double> unit(0.0, 1.0);
    // Tip inside a tetrahedron: 3-row coincidence along an orthonormal frame of a random axis.
    const PointOnNeedle tip{4, 1.0};
    const PointInTetrahedron in_tet{0, random_barycentric4(rng), {1, 3, 4, 7}};
    const Vec3 axis = random_unit(rng);
    const auto [u, v] = orthonormal_complement(axis);
    const Vec3 frame[3] = {u, v, axis};
    rows.add_point_coincidence_rows(0, tip, needle_point_position(positions(0, dx_free[0]), tip), 1, in_tet,
                                    tetrahedron_point_position(positions(1, dx_free[1]), in_tet), frame);
    // Shaft point coupled to the skin: 2 lateral rows.
    const PointOnNeedle shaft{1, unit(rng)};
    const PointOnTriangle on_skin{0, random_barycentric3(rng), {0, 2, 4}};
    const Vec3 lateral[2] = {u, v};
    rows.add_point_coincidence_rows(0, shaft, needle_point_position(positions(0, dx_free[0]), shaft), 2, on_skin,
                                    triangle_point_position(positions(2, dx_free[2]), on_skin), lateral);
    // Base DOF prescribed: g = x_0 − 0.3 (x component of node 0) and a rotation DOF: g = θ_z − 0.1.
    const double target = 0.3, angle = 0.1;
    const Index base = rows.add_row(RowKind::bilateral, -(x0[0][0] + dx_free[0][0] - target));
    rows.add_dof_term(base, 0, 0, 1.0);
    const Index rot = rows.add_row(RowKind::bilateral, -(x0[0][5] + dx_free[0][5] - angle));
    rows.add_dof_term(rot, 0, 5, 1.0);
    ASSERT_EQ(rows.size(), 7);
    ASSERT_TRUE(rows.bilateral_only());

    // W = Σ H_n A_n⁻¹ H_nᵀ (paper eq. (2)), λ, corrected increments.
    MatrixX W = MatrixX::Zero(rows.size(), rows.size());
    std::vector<MatrixX> H(3);
    for (int n = 0; n < 3; ++n) {
      H[n] = MatrixX(rows.jacobian(n));
      W += H[n] * A[n].llt().solve(H[n].transpose());
    }
    ConstraintSolverOptions options;
    options.time_limit_ms = std::numeric_limits<double>::infinity();
    const ConstraintSolution sol = solve_constraints(W, rows, options);
    ASSERT_EQ(sol.status, SolveStatus::converged);
    std::vector<VectorX> dx(3);
    for (int n = 0; n < 3; ++n) dx[n] = dx_free[n] + A[n].llt().solve(H[n].transpose() * sol.lambda);

    const Vec3 tip_gap =
        needle_point_position(positions(0, dx[0]), tip) - tetrahedron_point_position(positions(1, dx[1]), in_tet);
    EXPECT_LT(tip_gap.norm(), 1e-12);
    const Vec3 skin_gap = needle_point_position(positions(0, dx[0]), shaft) -
                          triangle_point_position(positions(2, dx[2]), on_skin);
    EXPECT_LT(std::abs(skin_gap.dot(u)), 1e-12);
    EXPECT_LT(std::abs(skin_gap.dot(v)), 1e-12);
    EXPECT_NEAR(x0[0][0] + dx[0][0], target, 1e-12);
    EXPECT_NEAR(x0[0][5] + dx[0][5], angle, 1e-12);
    // The free motion did violate the constraints, so the test is not vacuous.
    EXPECT_GT(rows.violations().norm(), 1e-3);
  }
}

TEST(ConstraintRows, OrthonormalComplementIsOrthonormalRightHandedAndContinuous) {
  SEEDED_RNG(rng);
  for (int k = 0; k < 200; ++k) {
    const Vec3 a = random_unit(rng);
    const double length = 0.01 + k;
    const auto [u, v] = orthonormal_complement(length * a);
    EXPECT_NEAR(u.norm(), 1.0, 1e-14);
    EXPECT_NEAR(v.norm(), 1.0, 1e-14);
    EXPECT_NEAR(u.dot(a), 0.0, 1e-14);
    EXPECT_NEAR(v.dot(a), 0.0, 1e-14);
    EXPECT_LT((u.cross(v) - a).norm(), 1e-14);
    if (a.z() > -0.99) {  // continuity away from the one singular direction −e_z
      const Vec3 b = (a + 1e-7 * random_unit(rng)).normalized();
      const auto [ub, vb] = orthonormal_complement(b);
      EXPECT_LT((ub - u).norm(), 1e-4);
      EXPECT_LT((vb - v).norm(), 1e-4);
    }
    // With a reference: u follows the reference's projection; continuous in the axis.
    const Vec3 ref = random_unit(rng);
    const auto [ur, vr] = orthonormal_complement(a, ref);
    const Vec3 proj = (ref - ref.dot(a) * a).normalized();
    EXPECT_LT((ur - proj).norm(), 1e-12);
    EXPECT_LT((ur.cross(vr) - a).norm(), 1e-12);
  }
  // The singular direction still gives an orthonormal right-handed pair.
  for (const Vec3& a : {Vec3(0, 0, -1), Vec3(1e-9, 0, -1).normalized(), Vec3(0, 0, 1)}) {
    const auto [u, v] = orthonormal_complement(a);
    EXPECT_NEAR(u.dot(a), 0.0, 1e-14);
    EXPECT_LT((u.cross(v) - a).norm(), 1e-14);
  }
  // A reference parallel to the axis falls back to the single-argument choice.
  const auto fallback = orthonormal_complement(Vec3(0, 1, 0), Vec3(0, 2, 0));
  EXPECT_LT((fallback.first - orthonormal_complement(Vec3(0, 1, 0)).first).norm(), 1e-15);
  EXPECT_THROW(orthonormal_complement(Vec3::Zero()), ContractViolation);
}

TEST(ConstraintRows, ContractChecks) {
  ConstraintRows rows({12, 9});
  const Index r = rows.add_row(RowKind::unilateral, 0.0);
  EXPECT_THROW(rows.add_dof_term(r, 2, 0, 1.0), ContractViolation);     // no object 2
  EXPECT_THROW(rows.add_dof_term(r, 1, 9, 1.0), ContractViolation);     // dof out of range
  EXPECT_THROW(rows.add_dof_term(r + 1, 0, 0, 1.0), ContractViolation);  // no such row
  EXPECT_THROW(rows.add_point_term(r, 0, PointOnNeedle{1, 0.5}, Vec3::UnitX(), 1.0), ContractViolation);  // node 2
  EXPECT_THROW(rows.add_row(RowKind::friction, 0.0, 5, 0.3), ContractViolation);  // later normal row
  EXPECT_THROW(rows.add_row(RowKind::friction, 0.0, 0, -0.3), ContractViolation);  // μ < 0
  EXPECT_THROW(rows.add_row(RowKind::bilateral, 0.0, 0, 0.0), ContractViolation);  // normal on a non-friction row
  const Index f = rows.add_row(RowKind::friction, 0.0, 0, 0.3);
  EXPECT_THROW(rows.add_row(RowKind::friction, 0.0, static_cast<int>(f), 0.3), ContractViolation);  // friction→friction
  EXPECT_EQ(rows.normal_rows()[static_cast<std::size_t>(f)], 0);
  EXPECT_DOUBLE_EQ(rows.friction_coefficients()[static_cast<std::size_t>(f)], 0.3);
  const Vec3 four[4] = {Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ(), Vec3::UnitX()};
  EXPECT_THROW(rows.add_point_coincidence_rows(0, PointOnNeedle{0, 0.5}, Vec3::Zero(), 1,
                                               PointOnTriangle{0, Eigen::Vector3d::Constant(1.0 / 3), {0, 1, 2}},
                                               Vec3::Zero(), four),
               ContractViolation);
}

}  // namespace
}  // namespace isoneedle
