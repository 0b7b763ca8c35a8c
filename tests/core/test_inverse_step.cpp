// Inverse step (paper eq. (5), Algorithm 1 line 13): central-difference Jacobian accuracy, the damped
// weighted least-squares command against a dense normal-equation reference and its Gauss–Newton
// limit, saturation to the EE rate limits, parameter validation, and a closed loop on a rigid needle.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <random>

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
