// Constraint solver: direct bilateral solves against a dense reference, projected Gauss–Seidel against
// KKT conditions and a brute-force enumeration of active sets, friction cones, caps and bad input.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <random>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/constraint_solver.hpp"
#include "support/random_dense.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

constexpr double inf = std::numeric_limits<double>::infinity();
constexpr double nan = std::numeric_limits<double>::quiet_NaN();

using test::random_matrix;
using test::random_spd;

ConstraintSolverOptions untimed(int max_iterations = 100000, double tolerance = 1e-12) {
  ConstraintSolverOptions o;
  o.max_iterations = max_iterations;
  o.tolerance = tolerance;
  o.time_limit_ms = inf;  // tests never depend on wall time
  return o;
}

std::vector<int> no_normals(Index m) { return std::vector<int>(static_cast<std::size_t>(m), -1); }
std::vector<double> no_friction(Index m) { return std::vector<double>(static_cast<std::size_t>(m), 0.0); }

/// The unique solution of the mixed LCP (bilateral rows equalities, unilateral rows complementarity)
/// for SPD W, by enumerating the active subsets of the unilateral rows.
VectorX enumerate_active_sets(const MatrixX& W, const VectorX& delta, const std::vector<RowKind>& kinds) {
  const Index m = delta.size();
  std::vector<Index> unilateral;
  for (Index i = 0; i < m; ++i)
    if (kinds[static_cast<std::size_t>(i)] == RowKind::unilateral) unilateral.push_back(i);
  for (unsigned mask = 0; mask < (1u << unilateral.size()); ++mask) {
    std::vector<Index> active;
    for (Index i = 0; i < m; ++i) {
      if (kinds[static_cast<std::size_t>(i)] == RowKind::bilateral) active.push_back(i);
    }
    for (std::size_t k = 0; k < unilateral.size(); ++k)
      if (mask & (1u << k)) active.push_back(unilateral[k]);
    const Index a = static_cast<Index>(active.size());
    MatrixX Waa(a, a);
    VectorX da(a);
    for (Index r = 0; r < a; ++r) {
      da[r] = delta[active[static_cast<std::size_t>(r)]];
      for (Index c = 0; c < a; ++c) Waa(r, c) = W(active[static_cast<std::size_t>(r)], active[static_cast<std::size_t>(c)]);
    }
    VectorX lambda = VectorX::Zero(m);
    if (a > 0) {
      const VectorX la = Waa.llt().solve(da);
      for (Index r = 0; r < a; ++r) lambda[active[static_cast<std::size_t>(r)]] = la[r];
    }
    const VectorX w = W * lambda - delta;
    bool ok = true;
    for (std::size_t k = 0; k < unilateral.size(); ++k) {
      const Index i = unilateral[k];
      if (mask & (1u << k)) ok = ok && lambda[i] >= -1e-13;
      else ok = ok && w[i] >= -1e-13;
    }
    if (ok) return lambda;
  }
  ADD_FAILURE() << "no active set satisfies the LCP";
  return VectorX::Zero(m);
}

TEST(ConstraintSolver, StatusNames) {
  EXPECT_EQ(to_string(SolveStatus::converged), "converged");
  EXPECT_EQ(to_string(SolveStatus::iteration_limit), "iteration_limit");
  EXPECT_EQ(to_string(SolveStatus::time_limit), "time_limit");
  EXPECT_EQ(to_string(SolveStatus::failed), "failed");
}

TEST(ConstraintSolver, BilateralOnlyMatchesDenseSolve) {
  SEEDED_RNG(rng);
  for (Index m : {1, 3, 12, 40}) {
    const MatrixX W = random_spd(m, rng, 1e-4, 1.0);
    const VectorX delta = random_matrix(m, 1, rng);
    const std::vector<RowKind> kinds(static_cast<std::size_t>(m), RowKind::bilateral);
    const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed());
    const VectorX reference = W.fullPivLu().solve(delta);
    EXPECT_EQ(s.status, SolveStatus::converged);
    EXPECT_FALSE(s.degraded());
    EXPECT_FALSE(s.regularized);
    EXPECT_GE(s.iterations, 1);
    EXPECT_LT((s.lambda - reference).norm(), 1e-9 * reference.norm()) << "m = " << m;
    EXPECT_LT((W * s.lambda - delta).norm(), 1e-12 * delta.norm());
    EXPECT_NEAR(s.residual, (W * s.lambda - delta).norm() / delta.norm(), 1e-15);
  }
}

TEST(ConstraintSolver, UnilateralRowsSatisfyKktAndMatchEnumeration) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  int active_contacts = 0, inactive_contacts = 0;
  for (int trial = 0; trial < 60; ++trial) {
    const Index m = 1 + static_cast<Index>(rng() % 6);
    std::vector<RowKind> kinds(static_cast<std::size_t>(m));
    bool any_unilateral = false;
    for (auto& k : kinds) {
      k = unit(rng) < 0.7 ? RowKind::unilateral : RowKind::bilateral;
      any_unilateral = any_unilateral || k == RowKind::unilateral;
    }
    if (!any_unilateral) kinds[0] = RowKind::unilateral;
    const MatrixX W = random_spd(m, rng, 0.2, 1.0);
    const VectorX delta = random_matrix(m, 1, rng);
    const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed());
    ASSERT_EQ(s.status, SolveStatus::converged) << "trial " << trial << " residual " << s.residual;
    EXPECT_LE(s.residual, 1e-12);
    const VectorX w = W * s.lambda - delta;
    const double tol = 1e-10 * delta.norm();
    for (Index i = 0; i < m; ++i) {
      if (kinds[static_cast<std::size_t>(i)] == RowKind::bilateral) {
        EXPECT_NEAR(w[i], 0.0, tol);
      } else {
        EXPECT_GE(s.lambda[i], 0.0);
        EXPECT_GE(w[i], -tol);
        EXPECT_NEAR(s.lambda[i] * w[i], 0.0, tol * (1.0 + s.lambda.norm()));
        (s.lambda[i] > 0 ? active_contacts : inactive_contacts)++;
      }
    }
    const VectorX expected = enumerate_active_sets(W, delta, kinds);
    EXPECT_LT((s.lambda - expected).norm(), 1e-8 * (1.0 + expected.norm())) << "trial " << trial;
  }
  // Both branches of the complementarity were exercised.
  EXPECT_GT(active_contacts, 10);
  EXPECT_GT(inactive_contacts, 10);
}

TEST(ConstraintSolver, SeparatingContactsGiveZeroForce) {
  const MatrixX W = MatrixX::Identity(3, 3) + MatrixX::Constant(3, 3, 0.1);
  const VectorX delta = -VectorX::Ones(3);  // g(x_free) > 0: no penetration
  const std::vector<RowKind> kinds(3, RowKind::unilateral);
  const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(3), no_friction(3), untimed());
  EXPECT_EQ(s.status, SolveStatus::converged);
  EXPECT_EQ(s.iterations, 1);
  EXPECT_EQ(s.lambda, VectorX::Zero(3));
}

// Two rows: a unilateral normal row 0 and a friction row 1 bounded by μ λ_0.
const MatrixX friction_W = (MatrixX(2, 2) << 2.0, 0.5, 0.5, 1.0).finished();
const VectorX friction_delta = (VectorX(2) << 3.0, 1.0).finished();

TEST(ConstraintSolver, FrictionInsideConeGivesBilateralAnswer) {
  const VectorX bilateral = friction_W.llt().solve(friction_delta);
  ASSERT_GT(bilateral[0], 0.0);
  const double mu = 10.0;
  ASSERT_LT(std::abs(bilateral[1]), mu * bilateral[0]);  // inside the cone
  const ConstraintSolution s = solve_constraints(friction_W, friction_delta, {RowKind::unilateral, RowKind::friction},
                                                 {-1, 0}, {0.0, mu}, untimed());
  ASSERT_EQ(s.status, SolveStatus::converged);
  EXPECT_LT((s.lambda - bilateral).norm(), 1e-10);
}

TEST(ConstraintSolver, FrictionOutsideConeClampsAtCoulombBound) {
  const double mu = 0.1;
  const ConstraintSolution s = solve_constraints(friction_W, friction_delta, {RowKind::unilateral, RowKind::friction},
                                                 {-1, 0}, {0.0, mu}, untimed());
  ASSERT_EQ(s.status, SolveStatus::converged);
  // Sliding in the direction the bilateral force pushes (+): λ_f = μ λ_n, normal row still satisfied:
  // W_nn λ_n + W_nf μ λ_n = δ_n.
  const double lambda_n = friction_delta[0] / (friction_W(0, 0) + mu * friction_W(0, 1));
  EXPECT_NEAR(s.lambda[0], lambda_n, 1e-10);
  EXPECT_NEAR(s.lambda[1], mu * lambda_n, 1e-10);
  const VectorX w = friction_W * s.lambda - friction_delta;
  EXPECT_NEAR(w[0], 0.0, 1e-10);
  EXPECT_LT(w[1], -1e-3);              // it slides ...
  EXPECT_LT(s.lambda[1] * w[1], 0.0);  // ... against the friction force (maximal dissipation)

  // The opposite tangential violation clamps at −μ λ_n.
  const VectorX flipped = (VectorX(2) << 3.0, -10.0).finished();
  const ConstraintSolution t = solve_constraints(friction_W, flipped, {RowKind::unilateral, RowKind::friction},
                                                 {-1, 0}, {0.0, mu}, untimed());
  ASSERT_EQ(t.status, SolveStatus::converged);
  const double lambda_n2 = flipped[0] / (friction_W(0, 0) - mu * friction_W(0, 1));
  EXPECT_NEAR(t.lambda[0], lambda_n2, 1e-10);
  EXPECT_NEAR(t.lambda[1], -mu * lambda_n2, 1e-10);
}

TEST(ConstraintSolver, FrictionWithoutNormalRowUsesConstantBound) {
  // Tresca friction (normal_row = −1): |λ_f| ≤ μ in N, next to a bilateral row.
  const double bound = 0.05;
  const ConstraintSolution s = solve_constraints(friction_W, friction_delta, {RowKind::bilateral, RowKind::friction},
                                                 {-1, -1}, {0.0, bound}, untimed());
  ASSERT_EQ(s.status, SolveStatus::converged);
  EXPECT_NEAR(s.lambda[1], bound, 1e-12);
  EXPECT_NEAR(s.lambda[0], (friction_delta[0] - friction_W(0, 1) * bound) / friction_W(0, 0), 1e-10);
}

TEST(ConstraintSolver, FrictionWithSeparatingNormalCarriesNoForce) {
  const VectorX delta = (VectorX(2) << -1.0, 1.0).finished();  // contact opens
  const ConstraintSolution s =
      solve_constraints(friction_W, delta, {RowKind::unilateral, RowKind::friction}, {-1, 0}, {0.0, 0.5}, untimed());
  ASSERT_EQ(s.status, SolveStatus::converged);
  EXPECT_EQ(s.lambda, VectorX::Zero(2));
}

/// A hard problem for Gauss–Seidel: W = Hilbert(8) (condition ~1e10), an active contact (row 0) and
/// 7 bilateral rows, δ = W λ* with alternating λ* = (1, −1, 1, ...), so λ* is the solution.
struct HardProblem {
  static constexpr Index m = 8;
  MatrixX W = MatrixX(m, m);
  VectorX lambda_star = VectorX(m);
  VectorX delta;
  std::vector<RowKind> kinds = std::vector<RowKind>(m, RowKind::bilateral);
  HardProblem() {
    for (Index i = 0; i < m; ++i) {
      lambda_star[i] = i % 2 == 0 ? 1.0 : -1.0;
      for (Index j = 0; j < m; ++j) W(i, j) = 1.0 / static_cast<double>(i + j + 1);
    }
    delta = W * lambda_star;
    kinds[0] = RowKind::unilateral;
  }
};

TEST(ConstraintSolver, IterationCapIsReportedNotConverged) {
  const HardProblem p;
  const Index m = p.m;
  const MatrixX& W = p.W;
  const VectorX& delta = p.delta;
  const std::vector<RowKind>& kinds = p.kinds;
  const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed(2));
  EXPECT_EQ(s.status, SolveStatus::iteration_limit);
  EXPECT_TRUE(s.degraded());
  EXPECT_EQ(s.iterations, 2);
  EXPECT_GT(s.residual, 1e-12);
  EXPECT_GE(s.lambda[0], 0.0);  // the capped iterate is still feasible (row 0 is the contact)
  EXPECT_NEAR(s.residual, constraint_residual(W, delta, kinds, no_normals(m), no_friction(m), s.lambda) /
                              delta.norm(), 1e-14);
}

TEST(ConstraintSolver, FakeClockForcesTimeLimit) {
  const HardProblem p;
  const Index m = p.m;
  const MatrixX& W = p.W;
  const VectorX& delta = p.delta;
  const std::vector<RowKind>& kinds = p.kinds;
  ConstraintSolverOptions options = untimed(1000);
  options.time_limit_ms = 5.0;
  double now = 0.0;
  int reads = 0;
  options.clock_ms = [&] {
    ++reads;
    return now += 10.0;  // every read is 10 ms later
  };
  const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), options);
  EXPECT_EQ(s.status, SolveStatus::time_limit);
  EXPECT_TRUE(s.degraded());
  EXPECT_EQ(s.iterations, 1);
  EXPECT_EQ(reads, 2);
  // A clock that stands still lets the same problem run into the iteration cap instead.
  options.clock_ms = [] { return 0.0; };
  options.max_iterations = 3;
  EXPECT_EQ(solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), options).status,
            SolveStatus::iteration_limit);
}

TEST(ConstraintSolver, NonFiniteInputFailsWithoutThrowing) {
  const MatrixX W = MatrixX::Identity(2, 2);
  const VectorX delta = VectorX::Ones(2);
  for (const RowKind kind : {RowKind::bilateral, RowKind::unilateral}) {
    const std::vector<RowKind> kinds{kind, kind};
    MatrixX bad_W = W;
    bad_W(0, 1) = nan;
    VectorX bad_delta = delta;
    bad_delta[1] = inf;
    for (const auto& s : {solve_constraints(bad_W, delta, kinds, {-1, -1}, {0, 0}, untimed()),
                          solve_constraints(W, bad_delta, kinds, {-1, -1}, {0, 0}, untimed())}) {
      EXPECT_EQ(s.status, SolveStatus::failed);
      EXPECT_TRUE(s.degraded());
      EXPECT_TRUE(std::isnan(s.residual));
      EXPECT_EQ(s.lambda, VectorX::Zero(2));
    }
  }
  const VectorX bad_start = (VectorX(2) << nan, 0.0).finished();
  EXPECT_EQ(solve_constraints(W, delta, {RowKind::unilateral, RowKind::unilateral}, {-1, -1}, {0, 0}, untimed(),
                              &bad_start)
                .status,
            SolveStatus::failed);
  EXPECT_EQ(solve_constraints(W, delta, {RowKind::unilateral, RowKind::friction}, {-1, 0}, {0, nan}, untimed()).status,
            SolveStatus::failed);
  EXPECT_EQ(solve_constraints(W, delta, {RowKind::unilateral, RowKind::friction}, {-1, 0}, {0, -1}, untimed()).status,
            SolveStatus::failed);
}

TEST(ConstraintSolver, NotPositiveSemidefiniteFails) {
  const VectorX delta = VectorX::Ones(2);
  const std::vector<RowKind> kinds(2, RowKind::bilateral);
  EXPECT_EQ(solve_constraints(-MatrixX::Identity(2, 2), delta, kinds, {-1, -1}, {0, 0}, untimed()).status,
            SolveStatus::failed);
  const MatrixX indefinite = (MatrixX(2, 2) << 1.0, 2.0, 2.0, 1.0).finished();
  EXPECT_EQ(solve_constraints(indefinite, delta, kinds, {-1, -1}, {0, 0}, untimed()).status, SolveStatus::failed);
}

TEST(ConstraintSolver, RedundantBilateralRowsAreRegularized) {
  SEEDED_RNG(rng);
  const Index n = 10;
  const MatrixX B = random_matrix(n, n, rng);
  const MatrixX A = B * B.transpose() + MatrixX::Identity(n, n);
  MatrixX H = random_matrix(4, n, rng);
  H.row(2) = H.row(0);             // the same constraint twice
  H.row(3) = H.row(0) + H.row(1);  // a linear combination
  const MatrixX W = H * A.llt().solve(H.transpose());
  const std::vector<RowKind> kinds(4, RowKind::bilateral);
  VectorX delta = random_matrix(4, 1, rng);
  delta[2] = delta[0];
  delta[3] = delta[0] + delta[1];  // consistent: δ in the range of W
  const ConstraintSolution s = solve_constraints(W, delta, kinds, no_normals(4), no_friction(4), untimed(100, 1e-10));
  EXPECT_TRUE(s.regularized);
  ASSERT_EQ(s.status, SolveStatus::converged) << "residual " << s.residual;
  EXPECT_LT((W * s.lambda - delta).norm(), 1e-10 * delta.norm());
  // Iterated Tikhonov tends to the minimum-norm λ: λ ⟂ null(W) = null(Hᵀ), spanned by the two
  // combinations of rows that vanish (row 2 − row 0, row 3 − row 0 − row 1).
  const VectorX null_a = (VectorX(4) << 1.0, 0.0, -1.0, 0.0).finished();
  const VectorX null_b = (VectorX(4) << 1.0, 1.0, 0.0, -1.0).finished();
  EXPECT_LT(std::abs(null_a.dot(s.lambda)), 1e-4 * s.lambda.norm());
  EXPECT_LT(std::abs(null_b.dot(s.lambda)), 1e-4 * s.lambda.norm());

  // Contradicting duplicates (same row, different target) cannot be met: failed, not converged.
  VectorX inconsistent = delta;
  inconsistent[2] += 1.0;
  const ConstraintSolution f =
      solve_constraints(W, inconsistent, kinds, no_normals(4), no_friction(4), untimed(100, 1e-10));
  EXPECT_TRUE(f.regularized);
  EXPECT_EQ(f.status, SolveStatus::failed);
}

TEST(ConstraintSolver, WarmStartAtTheSolutionConvergesInOneSweep) {
  SEEDED_RNG(rng);
  const Index m = 6;
  const MatrixX W = random_spd(m, rng, 0.01, 1.0);
  const VectorX delta = VectorX::Ones(m) + 0.5 * VectorX(random_matrix(m, 1, rng));  // mostly in contact
  const std::vector<RowKind> kinds(static_cast<std::size_t>(m), RowKind::unilateral);
  const ConstraintSolution cold = solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed());
  ASSERT_EQ(cold.status, SolveStatus::converged);
  ASSERT_GT(cold.iterations, 1);
  const ConstraintSolution warm =
      solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed(), &cold.lambda);
  EXPECT_EQ(warm.status, SolveStatus::converged);
  EXPECT_EQ(warm.iterations, 1);
  EXPECT_LT((warm.lambda - cold.lambda).norm(), 1e-10);
  // An infeasible warm start is projected first: still converges to the same λ.
  const VectorX negative = -VectorX::Ones(m);
  const ConstraintSolution projected =
      solve_constraints(W, delta, kinds, no_normals(m), no_friction(m), untimed(), &negative);
  EXPECT_EQ(projected.status, SolveStatus::converged);
  EXPECT_LT((projected.lambda - cold.lambda).norm(), 1e-9);
}

TEST(ConstraintSolver, ZeroViolationAndEmptyProblems) {
  const ConstraintSolution zero = solve_constraints(MatrixX::Identity(3, 3), VectorX::Zero(3),
                                                    std::vector<RowKind>(3, RowKind::unilateral), no_normals(3),
                                                    no_friction(3), untimed());
  EXPECT_EQ(zero.status, SolveStatus::converged);
  EXPECT_EQ(zero.iterations, 0);
  EXPECT_EQ(zero.lambda, VectorX::Zero(3));
  const ConstraintSolution empty = solve_constraints(MatrixX(0, 0), VectorX(0), {}, {}, {}, untimed());
  EXPECT_EQ(empty.status, SolveStatus::converged);
  EXPECT_EQ(empty.lambda.size(), 0);
}

TEST(ConstraintSolver, RowsOverloadAndReusableSolverAgree) {
  SEEDED_RNG(rng);
  ConstraintRows rows({6});
  rows.add_row(RowKind::bilateral, 0.3);
  rows.add_row(RowKind::unilateral, 0.7);
  rows.add_row(RowKind::friction, -0.2, 1, 0.4);
  for (int r = 0; r < 3; ++r) rows.add_dof_term(r, 0, r, 1.0);
  const MatrixX W = random_spd(3, rng, 0.3, 1.0);
  const ConstraintSolution a = solve_constraints(W, rows, untimed());
  ConstraintSolver solver;
  ConstraintSolution b;
  for (int repeat = 0; repeat < 2; ++repeat) {
    solver.solve(W, rows.violations(), rows.kinds(), rows.normal_rows(), rows.friction_coefficients(), untimed(),
                 nullptr, b);
    EXPECT_EQ(b.status, a.status);
    EXPECT_EQ(b.lambda, a.lambda);  // bit-identical, run to run
    EXPECT_EQ(b.iterations, a.iterations);
  }
  EXPECT_EQ(a.status, SolveStatus::converged);
  EXPECT_LE(std::abs(a.lambda[2]), 0.4 * a.lambda[1] + 1e-15);
}

TEST(ConstraintSolver, SizeMismatchIsAContractViolation) {
  EXPECT_THROW(solve_constraints(MatrixX::Identity(2, 2), VectorX::Ones(3), std::vector<RowKind>(3), no_normals(3),
                                 no_friction(3), untimed()),
               ContractViolation);
  EXPECT_THROW(solve_constraints(MatrixX::Identity(2, 2), VectorX::Ones(2), {RowKind::unilateral, RowKind::friction},
                                 {-1, 5}, {0, 0.3}, untimed()),
               ContractViolation);
}

}  // namespace
}  // namespace isoneedle
