#include "isoneedle/core/inverse_step.hpp"

#include <Eigen/QR>
#include <algorithm>
#include <cmath>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

Vec6 default_perturbation() {
  Vec6 p;
  p << 1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3;
  return p;
}

Vec6 default_command_weights() {
  Vec6 w;
  w << 1e3, 1e3, 1e3, 1e2, 1e2, 1e2;
  return w;
}

VectorX default_objective_weights(const ObjectiveSet& set) {
  VectorX w(objective_count(set));
  Index row = 0;
  const Index angle = set.signed_angles ? 2 : 1;
  if (set.position) w.segment(row, 3).setConstant(1e3), row += 3;
  if (set.tip_angle) w.segment(row, angle).setConstant(1e2), row += angle;
  if (set.base_angle) w.segment(row, angle).setConstant(1e2), row += angle;
  if (set.rcm) w.segment(row, 3).setConstant(1e3), row += 3;
  ISONEEDLE_ASSERT(row == w.size(), "objective row count");
  return w;
}

void validate(const InverseParameters& p, Index objective_count) {
  if (!(std::isfinite(p.damping) && p.damping >= 0.0))
    throw InputError("InverseParameters.damping", "must be finite and ≥ 0, got " + std::to_string(p.damping));
  if (!(p.perturbation.allFinite() && (p.perturbation.array() > 0.0).all()))
    throw InputError("InverseParameters.perturbation", "every entry must be finite and > 0");
  if (!(p.command_weights.allFinite() && (p.command_weights.array() > 0.0).all()))
    throw InputError("InverseParameters.command_weights", "every entry must be finite and > 0");
  if (p.objective_weights.size() != 0 && p.objective_weights.size() != objective_count)
    throw InputError("InverseParameters.objective_weights",
                     "expected " + std::to_string(objective_count) + " weights (one per active objective) or none, got " +
                         std::to_string(p.objective_weights.size()));
  if (!(p.objective_weights.allFinite() && (p.objective_weights.array() >= 0.0).all()))
    throw InputError("InverseParameters.objective_weights", "every entry must be finite and ≥ 0");
}

void check_perturbation(const Vec6& perturbation) {
  if (!(perturbation.allFinite() && (perturbation.array() > 0.0).all()))
    throw InputError("perturbation", "every ΔX_j must be finite and > 0");
}

ObjectiveJacobian central_difference_jacobian(const std::function<VectorX(const Vec6& dX)>& objectives_at,
                                              const Vec6& perturbation) {
  InverseStepWorkspace ws;
  MatrixX J;
  central_difference_jacobian([&](const Vec6& dX, VectorX& out) { out = objectives_at(dX); }, perturbation, J, ws);
  return J;
}

Vec6 damped_least_squares_step(const MatrixX& J, const VectorX& e, const InverseParameters& parameters) {
  InverseStepWorkspace ws;
  return damped_least_squares_step(J, e, parameters, ws);
}

Vec6 damped_least_squares_step(const MatrixX& J, const VectorX& e, const InverseParameters& parameters,
                               InverseStepWorkspace& ws) {
  ISONEEDLE_ASSERT(J.cols() == 6, "J must have 6 columns (EE pose DOFs)");
  ISONEEDLE_ASSERT(J.rows() == e.size(), "J and e must have the same number of rows");
  validate(parameters, e.size());
  if (!J.allFinite()) throw NumericalError("damped_least_squares_step: non-finite objective Jacobian");
  if (!e.allFinite()) throw NumericalError("damped_least_squares_step: non-finite objective error");
  const Index m = e.size();
  if (m == 0) return Vec6::Zero();
  if (parameters.objective_weights.size() == 0) ws.weights.setOnes(m); else ws.weights = parameters.objective_weights;
  const VectorX& we = ws.weights;
  const Vec6& wx = parameters.command_weights;
  // The same stacked system and decomposition as the overload above.
  MatrixX& A = ws.stacked;
  A.setZero(m + 6, 6);
  A.topRows(m) = we.asDiagonal() * J * wx.cwiseInverse().asDiagonal();
  A.bottomRows(6).diagonal().setConstant(std::sqrt(parameters.damping));
  ws.rhs.setZero(m + 6);
  ws.rhs.head(m) = -(we.asDiagonal() * e);
  auto& cod = ws.decomposition;
  cod.compute(A);
  // Eigen's CompleteOrthogonalDecomposition::solve, step by step, with c kept in the workspace
  // (Eigen copies the right-hand side into a new vector) and the final permutation written out.
  // The result equals the other overload's up to rounding.
  Vec6 y = Vec6::Zero();
  const Index rank = cod.rank();
  if (rank > 0) {
    // c = Q* rhs = H_{rank−1} ⋯ H_0 rhs, one reflector at a time on a one-column block: Eigen's
    // HouseholderSequence applies them through dynamic-width blocks, whose products allocate.
    ws.c = ws.rhs;
    const Index rows = ws.c.size();
    const auto& qr = cod.matrixT();  // the reflectors' essential parts lie below the diagonal
    const auto& tau = cod.hCoeffs();
    double scratch = 0;
    for (Index k = 0; k < rank; ++k)
      ws.c.tail(rows - k).applyHouseholderOnTheLeft(qr.col(k).tail(rows - k - 1), tau.coeff(k), &scratch);
    y.topRows(rank) = cod.matrixT().topLeftCorner(rank, rank).triangularView<Eigen::Upper>().solve(ws.c.topRows(rank));
    if (rank < 6) {
      y.bottomRows(6 - rank).setZero();
      cod.applyZAdjointOnTheLeftInPlace(y);
    }
  }
  Vec6 z;
  const auto& perm = cod.colsPermutation().indices();
  for (int i = 0; i < 6; ++i) z[perm[i]] = y[i];  // z = P y
  const Vec6 dX = z.cwiseQuotient(wx);
  if (!dX.allFinite()) throw NumericalError("damped_least_squares_step: non-finite command");
  return dX;
}

Vec6 saturate(const Vec6& dX, const RateLimits& limits, double h, bool* saturated) {
  if (!(limits.linear > 0.0) || std::isnan(limits.linear))
    throw InputError("RateLimits.linear", "must be > 0 (m/s; +inf for no limit)");
  if (!(limits.angular > 0.0) || std::isnan(limits.angular))
    throw InputError("RateLimits.angular", "must be > 0 (rad/s; +inf for no limit)");
  if (!(std::isfinite(h) && h > 0.0)) throw InputError("h", "time step must be finite and > 0");
  if (!dX.allFinite()) throw InputError("dX", "command must be finite");
  const double t = dX.head<3>().norm(), r = dX.tail<3>().norm();
  double c = 1.0;
  if (t > limits.linear * h) c = std::min(c, limits.linear * h / t);
  if (r > limits.angular * h) c = std::min(c, limits.angular * h / r);
  if (saturated) *saturated = c < 1.0;
  return c * dX;
}

}  // namespace isoneedle
