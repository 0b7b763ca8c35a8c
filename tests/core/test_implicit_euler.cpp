// Linearized backward Euler assembly: the formula for A and b, Dirichlet handling, pattern reuse.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <Eigen/SparseCholesky>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

/// Linear springs between nodes (3 DOF) with a constant stiffness: the simplest force field,
/// enough to pin down the integrator's algebra independently of the element models.
class LinearSprings final : public ForceField {
public:
  LinearSprings(Positions rest, std::vector<std::pair<int, int>> springs, double k, double node_mass)
      : m_rest(std::move(rest)), m_springs(std::move(springs)), m_k(k), m_node_mass(node_mass) {}
  double potential_energy(const ObjectState& s) const override {
    double e = 0;
    for (auto [a, b] : m_springs) {
      const Vec3 u = (s.positions.row(b) - m_rest.row(b) - s.positions.row(a) + m_rest.row(a)).transpose();
      e += 0.5 * m_k * u.squaredNorm();
    }
    return e;
  }
  void add_force(const ObjectState& s, Eigen::Ref<VectorX> f) const override {
    for (auto [a, b] : m_springs) {
      const Vec3 u = (s.positions.row(b) - m_rest.row(b) - s.positions.row(a) + m_rest.row(a)).transpose();
      f.segment<3>(3 * a) += m_k * u;
      f.segment<3>(3 * b) -= m_k * u;
    }
  }
  void add_stiffness(const ObjectState&, double scale, Triplets& K) const override {
    for (auto [a, b] : m_springs)
      for (int d = 0; d < 3; ++d) {
        K.emplace_back(3 * a + d, 3 * a + d, scale * m_k);
        K.emplace_back(3 * b + d, 3 * b + d, scale * m_k);
        K.emplace_back(3 * a + d, 3 * b + d, -scale * m_k);
        K.emplace_back(3 * b + d, 3 * a + d, -scale * m_k);
      }
  }
  void add_lumped_mass(Eigen::Ref<VectorX> m) const override { m.array() += m_node_mass; }

private:
  Positions m_rest;
  std::vector<std::pair<int, int>> m_springs;
  double m_k, m_node_mass;
};

ObjectState chain_state(int nodes) {
  ObjectState s;
  s.positions = Positions::Zero(nodes, 3);
  for (int i = 0; i < nodes; ++i) s.positions(i, 0) = i;
  s.velocity = VectorX::Zero(3 * nodes);
  return s;
}

std::vector<std::pair<int, int>> chain_springs(int nodes) {
  std::vector<std::pair<int, int>> springs;
  for (int i = 0; i + 1 < nodes; ++i) springs.emplace_back(i, i + 1);
  return springs;
}

TEST(ImplicitEuler, MatrixAndRightHandSideFollowTheDocumentedFormula) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const int n = 4;
  ObjectState s = chain_state(n);
  LinearSprings springs(s.positions, chain_springs(n), 50.0, 0.3);
  for (int i = 0; i < 3 * n; ++i) s.velocity[i] = u(rng);
  s.positions(2, 1) += 0.1;
  ImplicitEulerParameters p;
  p.time_step = 0.01;
  p.rayleigh_mass = 0.2;
  p.rayleigh_stiffness = 0.05;
  p.gravity = Vec3(0, 0, -9.81);
  ImplicitEulerSystem system({&springs}, s.dof_count(), 3, p);
  SparseMatrix A;
  VectorX b;
  system.assemble(s, VectorX(), A, b);

  Triplets t;
  springs.add_stiffness(s, 1.0, t);
  SparseMatrix K(3 * n, 3 * n);
  K.setFromTriplets(t.begin(), t.end());
  const MatrixX M = 0.3 * MatrixX::Identity(3 * n, 3 * n);
  const double h = p.time_step;
  const MatrixX A_expected = (1 / (h * h) + p.rayleigh_mass / h) * M + (1 + p.rayleigh_stiffness / h) * MatrixX(K);
  VectorX f = VectorX::Zero(3 * n);
  springs.add_force(s, f);
  VectorX g = VectorX::Zero(3 * n);
  for (int i = 0; i < n; ++i) g[3 * i + 2] = -9.81 * 0.3;
  const VectorX b_expected = f + g + M * s.velocity / h;
  EXPECT_LT((MatrixX(A) - A_expected).norm(), 1e-9 * A_expected.norm());
  EXPECT_LT((b - b_expected).norm(), 1e-12 * b_expected.norm());
}

TEST(ImplicitEuler, OneDofOscillatorMatchesTheBackwardEulerRecurrence) {
  // Two nodes, node 0 fixed: node 1 is a spring-mass oscillator. Backward Euler on
  // m a = -k x - c v gives (m/h² + c/h + k) dx = -k x + m v / h exactly (linear problem).
  ObjectState s = chain_state(2);
  LinearSprings springs(s.positions, chain_springs(2), 40.0, 0.5);
  ImplicitEulerParameters p;
  p.time_step = 0.02;
  p.rayleigh_mass = 0.0;
  p.rayleigh_stiffness = 0.0;
  p.gravity.setZero();
  ImplicitEulerSystem system({&springs}, 6, 3, p);
  system.fix_node(0);
  s.positions(1, 0) += 0.1;  // initial stretch
  double x = 0.1, v = 0.0;
  SparseMatrix A;
  VectorX b, dx;
  for (int step = 0; step < 50; ++step) {
    system.assemble(s, VectorX(), A, b);
    Eigen::SimplicialLDLT<SparseMatrix> ldlt(A);
    ASSERT_EQ(ldlt.info(), Eigen::Success);
    dx = ldlt.solve(b);
    s.velocity = dx / p.time_step;
    apply_increment(s, dx);
    const double h = p.time_step;
    const double dx_ref = (-40.0 * x + 0.5 * v / h) / (0.5 / (h * h) + 40.0);
    x += dx_ref;
    v = dx_ref / h;
    ASSERT_NEAR(s.positions(1, 0) - 1.0, x, 1e-12) << "step " << step;
  }
  EXPECT_EQ(s.positions.row(0).norm(), 0.0);  // fixed node never moved
  EXPECT_LT(std::abs(x), 0.1);                 // backward Euler dissipates
}

TEST(ImplicitEuler, PrescribedIncrementsAreReproducedExactlyAndASymmetricPositiveDefinite) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-0.01, 0.01);
  const int n = 6;
  ObjectState s = chain_state(n);
  LinearSprings springs(s.positions, chain_springs(n), 10.0, 0.1);
  ImplicitEulerSystem system({&springs}, s.dof_count(), 3, ImplicitEulerParameters{});
  system.fix_node(0);
  system.fix_dof(3 * (n - 1) + 1);
  const double ux = u(rng), uy = u(rng);
  system.set_prescribed_increment(0, ux);
  system.set_prescribed_increment(3 * (n - 1) + 1, uy);
  SparseMatrix A;
  VectorX b;
  system.assemble(s, VectorX(), A, b);
  const MatrixX Ad(A);
  EXPECT_LT((Ad - Ad.transpose()).norm(), 1e-12 * Ad.norm());
  Eigen::LLT<MatrixX> llt(Ad);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const VectorX dx = llt.solve(b);
  EXPECT_NEAR(dx[0], ux, 1e-14);
  EXPECT_NEAR(dx[3 * (n - 1) + 1], uy, 1e-14);
  EXPECT_NEAR(dx[1], 0.0, 1e-14);
  // Free DOFs satisfy the unconstrained equations with the prescribed values substituted.
  system.assemble(s, VectorX(), A, b);
  SparseMatrix A_free;
  ImplicitEulerSystem unconstrained({&springs}, s.dof_count(), 3, ImplicitEulerParameters{});
  VectorX b_free;
  unconstrained.assemble(s, VectorX(), A_free, b_free);
  const VectorX residual = MatrixX(A_free) * dx - b_free;
  for (int i = 0; i < s.dof_count(); ++i)
    if (!system.is_fixed(i)) { EXPECT_NEAR(residual[i], 0.0, 1e-9) << "dof " << i; }
}

TEST(ImplicitEuler, PatternIsReusedBetweenSteps) {
  ObjectState s = chain_state(5);
  LinearSprings springs(s.positions, chain_springs(5), 10.0, 0.1);
  ImplicitEulerSystem system({&springs}, s.dof_count(), 3, ImplicitEulerParameters{});
  SparseMatrix A;
  VectorX b;
  system.assemble(s, VectorX(), A, b);
  const int* values_before = A.innerIndexPtr();
  const Index nnz = A.nonZeros();
  s.positions(3, 2) += 0.2;
  system.assemble(s, VectorX(), A, b);
  EXPECT_EQ(A.innerIndexPtr(), values_before);
  EXPECT_EQ(A.nonZeros(), nnz);
  EXPECT_TRUE(A.isCompressed());
}

TEST(ImplicitEuler, RejectsBadParametersAndMasslessNodes) {
  ObjectState s = chain_state(3);
  LinearSprings springs(s.positions, chain_springs(3), 10.0, 0.1);
  ImplicitEulerParameters p;
  p.time_step = -0.01;
  try {
    ImplicitEulerSystem bad({&springs}, 9, 3, p);
    FAIL() << "negative time step accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "time_step");
  }
  LinearSprings massless(s.positions, chain_springs(3), 10.0, 0.0);
  EXPECT_THROW(ImplicitEulerSystem({&massless}, 9, 3, ImplicitEulerParameters{}), InputError);
}

}  // namespace
}  // namespace isoneedle

namespace isoneedle {
namespace {

TEST(ImplicitEuler, FreeMotionRespondsLinearlyToPrescribedIncrements) {
  // dx_free(u) = dx_free(0) + A⁻¹ r u with r = prescribed_response(): what the inverse loop relies on
  // to perturb the needle base without refactorizing.
  const int n = 5;
  ObjectState s = chain_state(n);
  s.positions(3, 1) += 0.05;
  LinearSprings springs(s.positions, chain_springs(n), 30.0, 0.2);
  ImplicitEulerSystem system({&springs}, s.dof_count(), 3, ImplicitEulerParameters{});
  system.fix_node(0);
  SparseMatrix A;
  VectorX b0, b1, r(s.dof_count());
  system.assemble(s, VectorX(), A, b0);
  Eigen::SimplicialLDLT<SparseMatrix> ldlt(A);
  const VectorX dx0 = ldlt.solve(b0);
  for (int dof = 0; dof < 3; ++dof) {
    system.set_prescribed_increment(dof, 0.003);
    system.assemble(s, VectorX(), A, b1);
    const VectorX dx1 = ldlt.solve(b1);
    system.prescribed_response(dof, r);
    const VectorX predicted = dx0 + ldlt.solve(r) * 0.003;
    EXPECT_LT((dx1 - predicted).norm(), 1e-12 * dx1.norm()) << "dof " << dof;
    EXPECT_NEAR(dx1[dof], 0.003, 1e-15);
    system.set_prescribed_increment(dof, 0.0);
  }
}

}  // namespace
}  // namespace isoneedle
