// Inverse step (paper eq. (5), Algorithm 1 line 13): central-difference Jacobian accuracy, the damped
// weighted least-squares command against a dense normal-equation reference and its Gauss–Newton
// limit, the prioritized (null-space) variant against the level-0-only step and a dense hierarchical
// reference, saturation to the EE rate limits, parameter validation, and a closed loop on a rigid needle.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/inverse_step.hpp"
#include "isoneedle/core/objectives.hpp"
#include "support/random_dense.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

constexpr double nan = std::numeric_limits<double>::quiet_NaN();
constexpr double inf = std::numeric_limits<double>::infinity();

using test::random_matrix;

VectorX random_positive(Index n, std::mt19937& rng, double lo, double hi) {
  std::uniform_real_distribution<double> u(std::log(lo), std::log(hi));
  VectorX v(n);
  for (Index i = 0; i < n; ++i) v[i] = std::exp(u(rng));
  return v;
}

/// Dense reference: −(Jᵀ W_e² J + α W_x²)⁻¹ Jᵀ W_e² e through the normal equations.
Vec6 normal_equation_step(const MatrixX& J, const VectorX& e, const VectorX& we, const Vec6& wx, double alpha) {
  const MatrixX We2 = we.array().square().matrix().asDiagonal();
  const MatrixX N = J.transpose() * We2 * J + alpha * MatrixX(wx.array().square().matrix().asDiagonal());
  return -N.ldlt().solve(J.transpose() * We2 * e);
}

TEST(InverseStep, CentralDifferenceExactForLinear) {
  SEEDED_RNG(rng);
  const MatrixX M = random_matrix(8, 6, rng) * 1e3;
  const VectorX c = random_matrix(8, 1, rng);
  int calls = 0;
  const ObjectiveJacobian J = central_difference_jacobian(
      [&](const Vec6& dX) {
        ++calls;
        return VectorX(c + M * dX);
      },
      default_perturbation());
  EXPECT_EQ(calls, 12);
  ASSERT_EQ(J.rows(), 8);
  EXPECT_LT((J - M).norm(), 1e-9 * M.norm());
}

TEST(InverseStep, CentralDifferenceSecondOrderForSmooth) {
  SEEDED_RNG(rng);
  const MatrixX A = random_matrix(4, 6, rng);
  auto E = [&](const Vec6& dX) {
    const VectorX y = A * dX;
    VectorX out(4);
    for (int i = 0; i < 4; ++i) out[i] = std::sin(3.0 * y[i] + 0.4) + 0.5 * y[i] * y[i] * y[i];
    return out;
  };
  MatrixX exact(4, 6);  // ∂E/∂X at 0
  for (int i = 0; i < 4; ++i) exact.row(i) = 3.0 * std::cos(0.4) * A.row(i);
  const Vec6 p = Vec6::Constant(1e-2);
  const double err1 = (central_difference_jacobian(E, p) - exact).norm();
  const double err2 = (central_difference_jacobian(E, p / 2) - exact).norm();
  EXPECT_GT(err1, 1e-8);
  EXPECT_NEAR(err1 / err2, 4.0, 0.1);
  EXPECT_LT(err1, 10 * 1e-4 * exact.norm());
}

TEST(InverseStep, CentralDifferenceRejectsBadPerturbation) {
  auto E = [](const Vec6& dX) { return VectorX(dX); };
  Vec6 p = default_perturbation();
  p[4] = 0.0;
  EXPECT_THROW(central_difference_jacobian(E, p), InputError);
  p[4] = nan;
  EXPECT_THROW(central_difference_jacobian(E, p), InputError);
}

TEST(InverseStep, DampedStepMatchesNormalEquations) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 20; ++trial) {
    const Index m = 3 + trial % 8;  // rank-deficient (m < 6) and over-determined
    InverseParameters p;
    p.damping = std::exp(std::uniform_real_distribution<double>(std::log(1e-4), std::log(1.0))(rng));
    p.objective_weights = random_positive(m, rng, 10.0, 1e3);
    p.command_weights = random_positive(6, rng, 10.0, 1e3);
    const MatrixX J = random_matrix(m, 6, rng);
    const VectorX e = random_matrix(m, 1, rng) * 1e-3;
    const Vec6 dX = damped_least_squares_step(J, e, p);
    const Vec6 ref = normal_equation_step(J, e, p.objective_weights, p.command_weights, p.damping);
    EXPECT_LT((dX - ref).norm(), 1e-8 * ref.norm()) << "trial " << trial;
  }
}

TEST(InverseStep, TendsToGaussNewtonForFullRank) {
  SEEDED_RNG(rng);
  MatrixX J = random_matrix(8, 6, rng);
  J.topRows(6) += 2.0 * MatrixX::Identity(6, 6);  // full rank, well conditioned
  const VectorX e = random_matrix(8, 1, rng);
  InverseParameters p;
  p.objective_weights = random_positive(8, rng, 1.0, 10.0);
  p.command_weights = Vec6::Ones();  // so α is relative to Jᵀ W_e² J ~ O(10)
  const VectorX we = p.objective_weights;
  const Vec6 gn = -(we.asDiagonal() * J).colPivHouseholderQr().solve(we.asDiagonal() * e);
  double previous = inf;
  for (double alpha : {1e-2, 1e-4, 1e-6, 1e-8}) {
    p.damping = alpha;
    const double err = (damped_least_squares_step(J, e, p) - gn).norm();
    EXPECT_LT(err, previous);
    previous = err;
  }
  EXPECT_LT(previous, 1e-6 * gn.norm());
  p.damping = 0.0;
  EXPECT_LT((damped_least_squares_step(J, e, p) - gn).norm(), 1e-10 * gn.norm());
}

TEST(InverseStep, ZeroDampingRankDeficientGivesMinimumNorm) {
  SEEDED_RNG(rng);
  const MatrixX J = random_matrix(3, 6, rng);  // position objectives only: 3 DOFs of the EE are free
  const VectorX e = random_matrix(3, 1, rng);
  InverseParameters p;
  p.damping = 0.0;
  const Vec6 dX = damped_least_squares_step(J, e, p);
  EXPECT_LT((e + J * dX).norm(), 1e-12);  // consistent system: solved exactly
  // Minimum ‖W_x ΔX‖: z = W_x ΔX lies in the row space of J W_x⁻¹.
  const MatrixX B = J * p.command_weights.cwiseInverse().asDiagonal();
  const Vec6 z = p.command_weights.cwiseProduct(dX);
  const Eigen::FullPivLU<MatrixX> lu(B);
  const MatrixX null = lu.kernel();
  EXPECT_LT((null.transpose() * z).norm(), 1e-10 * z.norm());
}

TEST(InverseStep, StepReducesWeightedLinearizedError) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 20; ++trial) {
    const Index m = 3 + trial % 6;
    const MatrixX J = random_matrix(m, 6, rng) * 100.0;
    const VectorX e = random_matrix(m, 1, rng) * 1e-3;
    InverseParameters p;
    p.damping = 1e-3 * (trial + 1);
    p.objective_weights = random_positive(m, rng, 1e2, 1e3);
    const Vec6 dX = damped_least_squares_step(J, e, p);
    const VectorX& w = p.objective_weights;
    EXPECT_LT((w.asDiagonal() * (e + J * dX)).norm(), (w.asDiagonal() * e).norm()) << "trial " << trial;
  }
}

TEST(InverseStep, NonFiniteInputThrowsNumericalError) {
  MatrixX J = MatrixX::Identity(6, 6);
  VectorX e = VectorX::Ones(6);
  InverseParameters p;
  J(2, 3) = nan;
  EXPECT_THROW(damped_least_squares_step(J, e, p), NumericalError);
  J(2, 3) = 0.0;
  e[1] = inf;
  EXPECT_THROW(damped_least_squares_step(J, e, p), NumericalError);
  EXPECT_EQ(damped_least_squares_step(MatrixX(0, 6), VectorX(0), p), Vec6::Zero());
}

TEST(InverseStep, BadParametersNameTheField) {
  auto where = [](const InverseParameters& p, Index m) -> std::string {
    try {
      validate(p, m);
    } catch (const InputError& e) {
      return e.where();
    }
    return "";
  };
  InverseParameters p;
  EXPECT_EQ(where(p, 8), "");
  p.damping = -1.0;
  EXPECT_EQ(where(p, 8), "InverseParameters.damping");
  p = {};
  p.perturbation[3] = -1e-3;
  EXPECT_EQ(where(p, 8), "InverseParameters.perturbation");
  p = {};
  p.command_weights[0] = 0.0;
  EXPECT_EQ(where(p, 8), "InverseParameters.command_weights");
  p = {};
  p.objective_weights = VectorX::Ones(5);
  EXPECT_EQ(where(p, 8), "InverseParameters.objective_weights");
  p.objective_weights = VectorX::Ones(8);
  p.objective_weights[7] = nan;
  EXPECT_EQ(where(p, 8), "InverseParameters.objective_weights");
  // The step validates too.
  EXPECT_THROW(damped_least_squares_step(MatrixX::Identity(8, 6), VectorX::Ones(8), p), InputError);
}

TEST(InverseStep, DefaultObjectiveWeights) {
  ObjectiveSet set;
  const VectorX w = default_objective_weights(set);
  ASSERT_EQ(w.size(), 8);
  VectorX expected(8);
  expected << 1e3, 1e3, 1e3, 1e2, 1e2, 1e3, 1e3, 1e3;
  EXPECT_EQ(w, expected);
  set.signed_angles = true;
  set.position = false;
  EXPECT_EQ(default_objective_weights(set).size(), 7);
  EXPECT_EQ(default_objective_weights(set).head<4>(), Eigen::Vector4d::Constant(1e2));
}

// ---- objectives by priority ------------------------------------------------------------------------

/// The rows `rows` of M (a matrix or vector).
MatrixX take_rows(const MatrixX& M, const std::vector<Index>& rows) {
  MatrixX out(static_cast<Index>(rows.size()), M.cols());
  for (std::size_t i = 0; i < rows.size(); ++i) out.row(static_cast<Index>(i)) = M.row(rows[i]);
  return out;
}
std::vector<Index> rows_of_level(const std::vector<int>& level_of_row, int level) {
  std::vector<Index> rows;
  for (std::size_t i = 0; i < level_of_row.size(); ++i)
    if (level_of_row[i] == level) rows.push_back(static_cast<Index>(i));
  return rows;
}
/// W_e,k (e_k + J_k ΔX) on the rows `rows`.
VectorX weighted_residual(const MatrixX& J, const VectorX& e, const VectorX& we, const Vec6& dX,
                          const std::vector<Index>& rows) {
  return VectorX(take_rows(we, rows)).asDiagonal() * (VectorX(take_rows(e, rows)) + take_rows(J, rows) * dX);
}
/// The parameters restricted to the rows `rows` (objective weights taken along).
InverseParameters restricted(const InverseParameters& p, const std::vector<Index>& rows) {
  InverseParameters q = p;
  q.objective_weights = take_rows(p.objective_weights, rows);
  return q;
}

/// Dense reference of the hierarchy, written independently of the library: null spaces by a full SVD
/// of B_k N (σ ≤ 1e-9 σ_max is zero), each level by the normal equations (α > 0) or the truncated
/// SVD pseudo-inverse (α = 0) in the null-space coordinates y.
Vec6 hierarchical_reference(const MatrixX& J, const VectorX& e, const std::vector<int>& level_of_row,
                            const VectorX& we, const Vec6& wx, double alpha) {
  std::vector<int> levels = level_of_row;
  std::sort(levels.begin(), levels.end());
  levels.erase(std::unique(levels.begin(), levels.end()), levels.end());
  MatrixX N = MatrixX::Identity(6, 6);
  Vec6 z = Vec6::Zero();
  for (int level : levels) {
    if (N.cols() == 0) break;
    const std::vector<Index> rows = rows_of_level(level_of_row, level);
    const VectorX wk = take_rows(we, rows);
    const MatrixX B = wk.asDiagonal() * take_rows(J, rows) * wx.cwiseInverse().asDiagonal();
    const VectorX rhs = -(wk.asDiagonal() * VectorX(take_rows(e, rows)) + B * z);
    const MatrixX C = B * N;
    Eigen::JacobiSVD<MatrixX> svd(C, Eigen::ComputeFullU | Eigen::ComputeFullV);
    svd.setThreshold(1e-9);
    const VectorX y = alpha > 0 ? VectorX((C.transpose() * C + alpha * MatrixX::Identity(N.cols(), N.cols()))
                                              .ldlt()
                                              .solve(C.transpose() * rhs))
                                : VectorX(svd.solve(rhs));
    z += N * y;
    const Index rank = svd.rank();
    N = MatrixX(N * svd.matrixV().rightCols(N.cols() - rank));
  }
  return z.cwiseQuotient(wx);
}

/// A random priority problem: m rows, `m0` of them (at random positions) in level 0 with a block of
/// rank `rank0` ≤ m0, the others in level 1; random weights.
struct PriorityProblem {
  MatrixX J;
  VectorX e;
  std::vector<int> level_of_row;
  InverseParameters p;
};
PriorityProblem random_priority_problem(std::mt19937& rng, Index m, Index m0, Index rank0, double alpha) {
  PriorityProblem q;
  q.level_of_row.assign(static_cast<std::size_t>(m), 1);
  std::vector<Index> order(static_cast<std::size_t>(m));
  std::iota(order.begin(), order.end(), Index{0});
  std::shuffle(order.begin(), order.end(), rng);
  const MatrixX J0 = random_matrix(m0, rank0, rng) * random_matrix(rank0, 6, rng) * 100.0;
  const MatrixX J1 = random_matrix(m - m0, 6, rng) * 100.0;
  q.J.resize(m, 6);
  for (Index i = 0; i < m; ++i) {
    const Index row = order[static_cast<std::size_t>(i)];
    if (i < m0) q.level_of_row[static_cast<std::size_t>(row)] = 0, q.J.row(row) = J0.row(i);
    else q.J.row(row) = J1.row(i - m0);
  }
  q.e = random_matrix(m, 1, rng) * 1e-3;
  q.p.damping = alpha;
  q.p.objective_weights = random_positive(m, rng, 1e2, 1e3);
  q.p.command_weights = random_positive(6, rng, 10.0, 1e3);
  return q;
}

TEST(InverseStep, PriorityKeepsTheLevelZeroResidualAndImprovesLevelOne) {
  SEEDED_RNG(rng);
  InverseStepWorkspace ws;
  int level_one_improved = 0, undamped = 0, rank_deficient = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Index m = 4 + trial % 7;                                                    // 4…10 rows
    const Index m0 = 1 + (trial / 7) % std::min<Index>(5, m - 1);                     // 1…5 level-0 rows
    const Index rank0 = 1 + std::uniform_int_distribution<Index>(0, m0 - 1)(rng);     // ≤ m0: deficient too
    const double alpha = trial % 2 == 0 ? 0.0 : 1e-3;
    const PriorityProblem q = random_priority_problem(rng, m, m0, rank0, alpha);
    SCOPED_TRACE("trial " + std::to_string(trial) + ": m " + std::to_string(m) + ", level-0 rows " +
                 std::to_string(m0) + " of rank " + std::to_string(rank0) + ", alpha " + std::to_string(alpha));
    rank_deficient += rank0 < m0;
    const std::vector<Index> rows0 = rows_of_level(q.level_of_row, 0), rows1 = rows_of_level(q.level_of_row, 1);
    ASSERT_EQ(static_cast<Index>(rows0.size()), m0);
    const Vec6 dX = prioritized_least_squares_step(q.J, q.e, q.level_of_row, q.p, ws);
    const Vec6 dX0 = damped_least_squares_step(take_rows(q.J, rows0), take_rows(q.e, rows0), restricted(q.p, rows0));
    const VectorX& we = q.p.objective_weights;
    // Level 0: the same residual vector as the level-0-only step (the level-1 move lies in the exact
    // null space of the weighted level-0 Jacobian), to rounding relative to the sizes involved.
    const VectorX res0 = weighted_residual(q.J, q.e, we, dX, rows0);
    const VectorX ref0 = weighted_residual(q.J, q.e, we, dX0, rows0);
    const MatrixX B0 = VectorX(take_rows(we, rows0)).asDiagonal() * take_rows(q.J, rows0) *
                       q.p.command_weights.cwiseInverse().asDiagonal();
    const double scale0 = VectorX(take_rows(we, rows0)).cwiseProduct(VectorX(take_rows(q.e, rows0))).norm() +
                          B0.norm() * q.p.command_weights.cwiseProduct(dX).norm();
    EXPECT_LE((res0 - ref0).norm(), 1e-12 * scale0);
    EXPECT_LE(res0.norm(), ref0.norm() + 1e-12 * scale0);
    // Level 1 (α = 0): the null-space move minimizes the level-1 residual from the level-0 step, so it
    // can only help.
    if (alpha == 0.0) {
      ++undamped;
      const double res1 = weighted_residual(q.J, q.e, we, dX, rows1).norm();
      const double ref1 = weighted_residual(q.J, q.e, we, dX0, rows1).norm();
      EXPECT_LE(res1, ref1 * (1 + 1e-12) + 1e-12 * scale0);
      level_one_improved += res1 < 0.99 * ref1;
    }
  }
  EXPECT_GT(rank_deficient, 30);
  EXPECT_GT(level_one_improved, undamped / 2);  // the comparison is not vacuous: level 1 does move
}

TEST(InverseStep, PriorityMatchesDenseHierarchicalReference) {
  SEEDED_RNG(rng);
  InverseStepWorkspace ws;
  for (int trial = 0; trial < 60; ++trial) {
    // Three levels (numbered 0, 2, 5: gaps allowed), 1…4 rows each at random positions, level 0 of
    // rank ≤ its rows.
    const std::vector<int> numbers = {0, 2, 5};
    std::vector<int> level_of_row;
    for (int level : numbers)
      level_of_row.insert(level_of_row.end(), 1 + trial % 4 + (level == 5 ? trial % 2 : 0), level);
    std::shuffle(level_of_row.begin(), level_of_row.end(), rng);
    const Index m = static_cast<Index>(level_of_row.size());
    MatrixX J = random_matrix(m, 6, rng) * 100.0;
    if (trial % 3 == 0) {  // rank-1 level 0
      const std::vector<Index> rows0 = rows_of_level(level_of_row, 0);
      const MatrixX row = random_matrix(1, 6, rng) * 100.0;
      for (Index r : rows0) J.row(r) = std::uniform_real_distribution<double>(-1, 1)(rng) * row;
    }
    const VectorX e = random_matrix(m, 1, rng) * 1e-3;
    InverseParameters p;
    p.damping = trial % 2 == 0 ? 0.0 : 1e-3;
    p.objective_weights = random_positive(m, rng, 1e2, 1e3);
    p.command_weights = random_positive(6, rng, 10.0, 1e3);
    const Vec6 dX = prioritized_least_squares_step(J, e, level_of_row, p, ws);
    const Vec6 ref = hierarchical_reference(J, e, level_of_row, p.objective_weights, p.command_weights, p.damping);
    const Vec6 wx = p.command_weights;
    EXPECT_LT(wx.cwiseProduct(dX - ref).norm(), 1e-8 * wx.cwiseProduct(ref).norm()) << "trial " << trial;
    // Renumbering the levels (order kept) changes nothing.
    std::vector<int> renumbered = level_of_row;
    for (int& l : renumbered) l = l == 0 ? 0 : (l == 2 ? 1 : 2);
    EXPECT_EQ(prioritized_least_squares_step(J, e, renumbered, p), dX) << "trial " << trial;
  }
}

TEST(InverseStep, PriorityLevelsBelowAFullRankHierarchyDoNothing) {
  SEEDED_RNG(rng);
  // Levels 0 and 1 (3 + 3 rows of full rank) take all 6 DOFs: level 2 has no freedom left.
  std::vector<int> level_of_row = {0, 1, 0, 1, 0, 1, 2, 2};
  const MatrixX J = random_matrix(8, 6, rng) * 100.0;
  const VectorX e = random_matrix(8, 1, rng) * 1e-3;
  InverseParameters p;
  p.damping = 0.0;
  p.objective_weights = random_positive(8, rng, 1e2, 1e3);
  const Vec6 dX = prioritized_least_squares_step(J, e, level_of_row, p);
  const std::vector<int> two = {0, 1, 0, 1, 0, 1};
  const std::vector<Index> first6 = {0, 1, 2, 3, 4, 5};
  const Vec6 dX2 =
      prioritized_least_squares_step(take_rows(J, first6), take_rows(e, first6), two, restricted(p, first6));
  EXPECT_LT((dX - dX2).norm(), 1e-14 * dX2.norm());
  // …and the 6 rows of the two levels are then solved exactly (square, full rank).
  EXPECT_LT((take_rows(e, first6) + take_rows(J, first6) * dX).norm(), 1e-10 * take_rows(e, first6).norm());
  // With level 2 promoted to level 1's rank, the result changes (the test above can fail).
  level_of_row = {0, 1, 0, 1, 0, 1, 1, 1};
  EXPECT_GT((prioritized_least_squares_step(J, e, level_of_row, p) - dX).norm(), 1e-3 * dX.norm());
}

TEST(InverseStep, PriorityWithOneLevelIsTheDampedStep) {
  SEEDED_RNG(rng);
  InverseStepWorkspace ws;
  for (int trial = 0; trial < 20; ++trial) {
    const Index m = 2 + trial % 9;
    const MatrixX J = random_matrix(m, 6, rng) * 100.0;
    const VectorX e = random_matrix(m, 1, rng) * 1e-3;
    InverseParameters p;
    p.damping = trial % 2 == 0 ? 0.0 : 1e-3;
    p.objective_weights = random_positive(m, rng, 1e2, 1e3);
    const Vec6 ref = damped_least_squares_step(J, e, p);
    for (const std::vector<int>& levels :
         {std::vector<int>{}, std::vector<int>(static_cast<std::size_t>(m), 0), std::vector<int>(static_cast<std::size_t>(m), 4)}) {
      EXPECT_LE((prioritized_least_squares_step(J, e, levels, p, ws) - ref).norm(), 1e-14 * ref.norm())
          << "trial " << trial << ", " << levels.size() << " levels given";
      EXPECT_LE((prioritized_least_squares_step(J, e, levels, p) - ref).norm(), 1e-14 * ref.norm());
    }
  }
  EXPECT_EQ(prioritized_least_squares_step(MatrixX(0, 6), VectorX(0), {}, InverseParameters{}), Vec6::Zero());
}

TEST(InverseStep, PriorityTranslationFollowsLevelZeroRotationLevelOne) {
  // Level 0 sets the EE translation (rows 0, 2, 5); level 1 asks for a rotation (rows 1, 4, 6) and a
  // translation x that contradicts level 0 (row 3).
  MatrixX J = MatrixX::Zero(7, 6);
  J(0, 0) = J(2, 1) = J(5, 2) = 1.0;  // translation x, y, z
  J(1, 3) = J(4, 4) = J(6, 5) = 1.0;  // rotation x, y, z
  J(3, 0) = 1.0;                      // translation x again
  VectorX e(7);
  e << 1e-3, 0.01, -2e-3, 5e-3, -0.02, 0.5e-3, 0.03;
  const std::vector<int> level_of_row = {0, 1, 0, 1, 1, 0, 1};
  InverseParameters p;
  p.objective_weights = (VectorX(7) << 1e3, 1e2, 1e3, 1e3, 1e2, 1e3, 1e2).finished();
  p.damping = 0.0;
  Vec6 expected;
  expected << -1e-3, 2e-3, -0.5e-3, -0.01, 0.02, -0.03;
  const Vec6 dX = prioritized_least_squares_step(J, e, level_of_row, p);
  EXPECT_LT((dX - expected).norm(), 1e-15);
  // Without priorities, the two translation-x rows are averaged: the level-0 row is not met.
  const Vec6 plain = damped_least_squares_step(J, e, p);
  EXPECT_NEAR(plain[0], -3e-3, 1e-15);
  // Damped: level 0 is the damped level-0-only step; the rotation (in level 1's free DOFs, B = I in
  // weighted units) is −e/(1 + α); the conflicting row still does not move the translation.
  p.damping = 1e-3;
  const Vec6 damped = prioritized_least_squares_step(J, e, level_of_row, p);
  const std::vector<Index> rows0 = {0, 2, 5};
  const Vec6 dX0 = damped_least_squares_step(take_rows(J, rows0), take_rows(e, rows0), restricted(p, rows0));
  EXPECT_LT((damped.head<3>() - dX0.head<3>()).norm(), 1e-15);
  EXPECT_NEAR(damped[0], -1e-3 / (1 + 1e-3), 1e-15);
  EXPECT_LT((damped.tail<3>() - expected.tail<3>() / (1 + 1e-3)).norm(), 1e-15);
}

TEST(InverseStep, PriorityWorkspaceReuseAcrossShapes) {
  SEEDED_RNG(rng);
  InverseStepWorkspace ws;
  std::vector<PriorityProblem> problems;
  for (int i = 0; i < 6; ++i) problems.push_back(random_priority_problem(rng, 4 + 2 * i % 7, 1 + i % 3, 1 + i % 3, i % 2 ? 1e-3 : 0.0));
  for (int pass = 0; pass < 2; ++pass)
    for (const PriorityProblem& q : problems)
      EXPECT_EQ(prioritized_least_squares_step(q.J, q.e, q.level_of_row, q.p, ws),
                prioritized_least_squares_step(q.J, q.e, q.level_of_row, q.p));
}

TEST(InverseStep, PriorityBadInput) {
  MatrixX J = MatrixX::Identity(6, 6);
  VectorX e = VectorX::Ones(6);
  const std::vector<int> levels = {0, 0, 0, 1, 1, 1};
  InverseParameters p;
  EXPECT_NO_THROW(prioritized_least_squares_step(J, e, levels, p));
  J(2, 3) = nan;
  EXPECT_THROW(prioritized_least_squares_step(J, e, levels, p), NumericalError);
  J(2, 3) = 0.0;
  e[4] = inf;
  EXPECT_THROW(prioritized_least_squares_step(J, e, levels, p), NumericalError);
  e[4] = 1.0;
  EXPECT_THROW(prioritized_least_squares_step(J, e, {0, 0, 1, 1, 1}, p), ContractViolation);        // 5 levels, 6 rows
  EXPECT_THROW(prioritized_least_squares_step(J, e, {0, 0, 1, 1, 1, 1, 1}, p), ContractViolation);  // 7
  EXPECT_THROW(prioritized_least_squares_step(J, e, {0, 0, -1, 1, 1, 1}, p), ContractViolation);    // negative
  EXPECT_THROW(prioritized_least_squares_step(J, VectorX::Ones(5), levels, p), ContractViolation);
  EXPECT_THROW(prioritized_least_squares_step(MatrixX::Identity(6, 5), e, levels, p), ContractViolation);
  p.damping = -1.0;
  EXPECT_THROW(prioritized_least_squares_step(J, e, levels, p), InputError);
  p = {};
  p.objective_weights = VectorX::Ones(4);
  EXPECT_THROW(prioritized_least_squares_step(J, e, levels, p), InputError);
}

TEST(InverseStep, SaturationRespectsLimitsAndKeepsDirection) {
  SEEDED_RNG(rng);
  const RateLimits limits;  // 50 mm/s, 0.2 rad/s
  const double h = 0.02;
  int saturated_count = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const Vec6 dX = Vec6(random_matrix(6, 1, rng)).cwiseProduct((Vec6() << 8e-4, 8e-4, 8e-4, 3e-3, 3e-3, 3e-3).finished());
    bool saturated = false;
    const Vec6 s = saturate(dX, limits, h, &saturated);
    EXPECT_LE(s.head<3>().norm(), limits.linear * h * (1 + 1e-12));
    EXPECT_LE(s.tail<3>().norm(), limits.angular * h * (1 + 1e-12));
    const double c = s.dot(dX) / dX.squaredNorm();
    EXPECT_LT((s - c * dX).norm(), 1e-15);  // same 6-D direction
    EXPECT_GT(c, 0.0);
    EXPECT_LE(c, 1.0);
    EXPECT_EQ(saturated, c < 1.0);
    if (saturated) {
      ++saturated_count;
      const bool at_linear = std::abs(s.head<3>().norm() - limits.linear * h) < 1e-15;
      const bool at_angular = std::abs(s.tail<3>().norm() - limits.angular * h) < 1e-15;
      EXPECT_TRUE(at_linear || at_angular);  // the binding limit is reached, not undershot
    } else {
      EXPECT_EQ(s, dX);
    }
  }
  EXPECT_GT(saturated_count, 0);  // both branches are exercised
  EXPECT_LT(saturated_count, 50);
  EXPECT_EQ(saturate(Vec6::Constant(1.0), RateLimits{inf, inf}, h), Vec6::Constant(1.0));
}

TEST(InverseStep, SaturationRejectsBadInput) {
  EXPECT_THROW(saturate(Vec6::Zero(), RateLimits{0.0, 0.2}, 0.02), InputError);
  EXPECT_THROW(saturate(Vec6::Zero(), RateLimits{0.05, nan}, 0.02), InputError);
  EXPECT_THROW(saturate(Vec6::Zero(), RateLimits{}, 0.0), InputError);
  EXPECT_THROW(saturate(Vec6::Constant(nan), RateLimits{}, 0.02), InputError);
}

TEST(InverseStep, SaturationByPriorityCutsTheLowestLevelFirst) {
  const RateLimits limits{0.05, 0.2};
  const double h = 0.02, lin = 1e-3, ang = 4e-3;  // per step
  // Everything fits: the full step.
  Vec6 a, b;
  a << 2e-4, 0, 0, 0, 0, 0;
  b << 2e-4, 1e-4, 0, 1e-3, 0, 0;
  bool saturated = true;
  EXPECT_EQ(saturate_by_priority({a, b}, limits, h, &saturated), b);
  EXPECT_FALSE(saturated);
  // Level 1 asks for a rotation 3x the limit: level 0's translation is kept whole, level 1's
  // increment is cut so that the rotation sits exactly at its limit.
  b << 2e-4, 0, 0, 0, 3 * ang, 0;
  Vec6 out = saturate_by_priority({a, b}, limits, h, &saturated);
  EXPECT_TRUE(saturated);
  EXPECT_NEAR(out[0], 2e-4, 1e-18);
  EXPECT_NEAR(out.tail<3>().norm(), ang, 1e-15);
  // Whole-vector scaling (saturate) would have shrunk the translation by 3 too.
  EXPECT_NEAR(saturate(b, limits, h)[0], 2e-4 / 3, 1e-15);
  // A level-1 increment that also translates: both limits hold, one of them exactly, c in (0, 1).
  a << 6e-4, 0, 0, 1e-3, 0, 0;
  b << 6e-4, 1.5e-3, 0, 1e-3, 5e-3, 0;
  out = saturate_by_priority({a, b}, limits, h, &saturated);
  EXPECT_LE(out.head<3>().norm(), lin * (1 + 1e-12));
  EXPECT_LE(out.tail<3>().norm(), ang * (1 + 1e-12));
  const double c = out[1] / 1.5e-3;
  EXPECT_GT(c, 0.0);
  EXPECT_LT(c, 1.0);
  EXPECT_LT((out - (a + c * (b - a))).norm(), 1e-18);
  EXPECT_NEAR(std::max(out.head<3>().norm() / lin, out.tail<3>().norm() / ang), 1.0, 1e-12);
  // Three levels: level 1 fits, level 2 is cut.
  Vec6 m;
  m << 6e-4, 1e-4, 0, 1e-3, 0, 0;
  out = saturate_by_priority({a, m, b}, limits, h, &saturated);
  EXPECT_TRUE(saturated);
  EXPECT_LT((out.head<2>() - Eigen::Vector2d(6e-4, out[1])).norm(), 1e-18);
  EXPECT_GT(out[1], 1e-4);
  // Level 0 alone beyond a limit: it is scaled as a whole, the lower levels dropped.
  a << 3e-3, 0, 0, 0, 0, 0;
  out = saturate_by_priority({a, b}, limits, h, &saturated);
  EXPECT_TRUE(saturated);
  EXPECT_LT((out - saturate(a, limits, h)).norm(), 1e-18);
  EXPECT_THROW(saturate_by_priority({}, limits, h), ContractViolation);
  EXPECT_THROW(saturate_by_priority({Vec6::Zero(), Vec6::Constant(nan)}, limits, h), InputError);
}

/// A rigid straight needle held at its base by the EE: base = X_t, direction = exp(X_r)·z.
ObjectiveInputs rigid_needle(const Vec3& base, const Vec3& rotation, const Vec3& target, const Vec3& tangent,
                             const Vec3& entry) {
  const double angle = rotation.norm();
  const Mat3 R = angle > 0 ? Eigen::AngleAxisd(angle, rotation / angle).toRotationMatrix() : Mat3::Identity();
  const Vec3 d = R * Vec3::UnitZ();
  const int segments = 10;
  const double length = 0.15;
  ObjectiveInputs in;
  in.needle_nodes.resize(segments + 1, 3);
  for (int k = 0; k <= segments; ++k) in.needle_nodes.row(k) = (base + d * length * k / segments).transpose();
  in.base = base, in.base_next = in.needle_nodes.row(1).transpose();
  in.tip = in.needle_nodes.row(segments).transpose();
  in.tip_previous = in.needle_nodes.row(segments - 1).transpose();
  in.target = target, in.target_tangent = tangent, in.entry_point = entry;
  return in;
}

TEST(InverseStep, ClosedLoopOnRigidNeedleReachesTarget) {
  // Needle initially along z from the origin; the target lies on a line through the fixed entry
  // point at 0.1 rad from z: position + RCM objectives must pivot the needle about the entry point.
  const Vec3 entry(0.0, 0.0, 0.05);
  const Vec3 dir = Vec3(std::sin(0.1), 0.0, std::cos(0.1));
  const Vec3 target = entry + 0.09 * dir;
  ObjectiveSet set{true, true, false, true};
  InverseParameters p;
  p.objective_weights = default_objective_weights(set);
  const RateLimits limits;
  const double h = 0.02;
  Vec3 xt = Vec3::Zero(), xr = Vec3::Zero();
  double first_error = 0.0, error = 0.0;
  for (int step = 0; step < 200; ++step) {
    auto E = [&](const Vec6& dX) {
      return evaluate_objectives(rigid_needle(xt + dX.head<3>(), xr + dX.tail<3>(), target, dir, entry), set);
    };
    const VectorX e = E(Vec6::Zero());
    error = e.head<3>().norm();
    if (step == 0) first_error = error;
    const ObjectiveJacobian J = central_difference_jacobian(E, p.perturbation);
    bool saturated = false;
    const Vec6 dX = saturate(damped_least_squares_step(J, e, p), limits, h, &saturated);
    ASSERT_TRUE(dX.allFinite());
    EXPECT_LE(dX.head<3>().norm(), limits.linear * h * (1 + 1e-12));
    EXPECT_LE(dX.tail<3>().norm(), limits.angular * h * (1 + 1e-12));
    xt += dX.head<3>();
    xr += dX.tail<3>();  // small rotations about a near-fixed axis: additive rotation vector is enough here
  }
  EXPECT_GT(first_error, 5e-3);
  EXPECT_LT(error, 0.5e-3);
  const VectorX final = evaluate_objectives(rigid_needle(xt, xr, target, dir, entry), set);
  EXPECT_LT(final.tail<3>().norm(), 0.5e-3);  // needle still passes through the entry point
  EXPECT_LT(final[3], 0.01);                  // and is aligned with the trajectory
}

}  // namespace
}  // namespace isoneedle
