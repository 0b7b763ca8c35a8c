#include "isoneedle/core/inverse_step.hpp"

#include <Eigen/QR>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {

using Decomposition = InverseStepWorkspace::Decomposition;

/// z = argmin ‖A z − rhs‖ (minimum norm if A is rank deficient) for the stacked `A` ((m + 6) by 6)
/// of damped_least_squares_step and prioritized_least_squares_step, without heap allocation once
/// the shape has been seen: `c` and `cod` are scratch.
Vec6 solve_stacked(const MatrixX& A, const VectorX& rhs, VectorX& c, Decomposition& cod) {
  cod.compute(A);
  // Eigen's CompleteOrthogonalDecomposition::solve, step by step, with c kept in the workspace
  // (Eigen copies the right-hand side into a new vector) and the final permutation written out.
  // The result equals cod.solve(rhs) up to rounding.
  Vec6 y = Vec6::Zero();
  const Index rank = cod.rank();
  if (rank > 0) {
    // c = Q* rhs = H_{rank−1} ⋯ H_0 rhs, one reflector at a time on a one-column block: Eigen's
    // HouseholderSequence applies them through dynamic-width blocks, whose products allocate.
    c = rhs;
    const Index rows = c.size();
    const auto& qr = cod.matrixT();  // the reflectors' essential parts lie below the diagonal
    const auto& tau = cod.hCoeffs();
    double scratch = 0;
    for (Index k = 0; k < rank; ++k)
      c.tail(rows - k).applyHouseholderOnTheLeft(qr.col(k).tail(rows - k - 1), tau.coeff(k), &scratch);
    y.topRows(rank) = cod.matrixT().topLeftCorner(rank, rank).triangularView<Eigen::Upper>().solve(c.topRows(rank));
    if (rank < 6) {
      // y = Z* y: CompleteOrthogonalDecomposition::applyZAdjointOnTheLeftInPlace written out, which
      // allocates its scratch vector on every call.
      y.bottomRows(6 - rank).setZero();
      for (Index k = 0; k < rank; ++k) {
        if (k != rank - 1) std::swap(y[k], y[rank - 1]);
        y.segment(rank - 1, 6 - rank + 1)
            .applyHouseholderOnTheLeft(cod.matrixQTZ().row(k).tail(6 - rank).adjoint(), cod.zCoeffs().coeff(k),
                                       &scratch);
        if (k != rank - 1) std::swap(y[k], y[rank - 1]);
      }
    }
  }
  Vec6 z;
  const auto& perm = cod.colsPermutation().indices();
  for (int i = 0; i < 6; ++i) z[perm[i]] = y[i];  // z = P y
  return z;
}

}  // namespace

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
  const Vec6 z = solve_stacked(A, ws.rhs, ws.c, ws.decomposition);
  const Vec6 dX = z.cwiseQuotient(wx);
  if (!dX.allFinite()) throw NumericalError("damped_least_squares_step: non-finite command");
  return dX;
}

// Objectives by priority: the task-priority (null-space projection) scheme of Siciliano & Slotine,
// "A general framework for managing multiple tasks in highly redundant robotic systems", ICAR 1991,
// solved as a hierarchy of least-squares problems (Kanoun, Lamiraux & Wieber, "Kinematic control of
// redundant manipulators: generalizing the task-priority framework to inequality tasks", IEEE T-RO
// 27(4), 2011, equality tasks only): each level is a damped least-squares problem in the exact null
// space of all the levels above, so it uses only the freedom they leave.
Vec6 prioritized_least_squares_step(const MatrixX& J, const VectorX& e, const std::vector<int>& level_of_row,
                                    const InverseParameters& parameters) {
  InverseStepWorkspace ws;
  return prioritized_least_squares_step(J, e, level_of_row, parameters, ws);
}

Vec6 prioritized_least_squares_step(const MatrixX& J, const VectorX& e, const std::vector<int>& level_of_row,
                                    const InverseParameters& parameters, InverseStepWorkspace& ws) {
  ISONEEDLE_ASSERT(J.cols() == 6, "J must have 6 columns (EE pose DOFs)");
  ISONEEDLE_ASSERT(J.rows() == e.size(), "J and e must have the same number of rows");
  ISONEEDLE_ASSERT(level_of_row.empty() || static_cast<Index>(level_of_row.size()) == e.size(),
                   "level_of_row must be empty or give one level per objective row");
  ISONEEDLE_ASSERT(std::all_of(level_of_row.begin(), level_of_row.end(), [](int l) { return l >= 0; }),
                   "priority levels must be ≥ 0");
  // The levels present, in ascending order (one pass per level: a handful of rows and levels).
  constexpr int none = std::numeric_limits<int>::max();
  auto next_level = [&](long above) {
    int next = none;
    for (int l : level_of_row)
      if (l > above && l < next) next = l;
    return next;
  };
  const int first = next_level(-1);
  if (first == none || next_level(first) == none)  // zero or one level: the plain step
    return damped_least_squares_step(J, e, parameters, ws);
  validate(parameters, e.size());
  if (!J.allFinite()) throw NumericalError("prioritized_least_squares_step: non-finite objective Jacobian");
  if (!e.allFinite()) throw NumericalError("prioritized_least_squares_step: non-finite objective error");
  const Index m = e.size();
  if (parameters.objective_weights.size() == 0) ws.weights.setOnes(m); else ws.weights = parameters.objective_weights;
  const VectorX& we = ws.weights;
  const Vec6& wx = parameters.command_weights;
  const Vec6 wx_inverse = wx.cwiseInverse();
  const double sqrt_alpha = std::sqrt(parameters.damping);

  Index level_count = 0;
  for (int l = first; l != none; l = next_level(l)) ++level_count;
  if (static_cast<Index>(ws.levels.size()) != level_count) ws.levels.resize(level_count);

  // Fixed maximum sizes (≤ 6 by 6): the null-space bases and their SVD live on the stack.
  using Basis = Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 6>;
  using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 6, 6>;
  Basis N = Basis::Identity(6, 6);  // orthonormal basis of the null space of the levels above (z space)
  Vec6 z = Vec6::Zero();            // z = W_x ΔX so far
  Index k = 0;
  for (int l = first; l != none; l = next_level(l), ++k) {
    const Index n = N.cols();
    if (n == 0) break;  // the levels above use every DOF: nothing is left for this one and the next
    InverseStepWorkspace::Level& level = ws.levels[k];
    level.rows.clear();
    for (Index i = 0; i < m; ++i)
      if (level_of_row[i] == l) level.rows.push_back(i);
    const Index mk = static_cast<Index>(level.rows.size());
    // B_k = W_e,k J_k W_x⁻¹ and the right-hand side −W_e,k (e_k + J_k ΔX_{k−1}) = −(r_k + B_k z).
    level.scaled.resize(mk, 6);
    level.rhs.setZero(mk + 6);
    for (Index i = 0; i < mk; ++i) {
      const Index row = level.rows[i];
      for (int j = 0; j < 6; ++j) level.scaled(i, j) = we[row] * J(row, j) * wx_inverse[j];
      level.rhs[i] = -(we[row] * e[row]);
    }
    level.rhs.head(mk).noalias() -= level.scaled * z;
    // [B_k N, 0; √α I] y = [rhs; 0]: the level-k least squares in the null space (y ∈ ℝⁿ; the zero
    // columns n…5 get y = 0 and are dropped). At level 0, N = I: the system of damped_least_squares_step.
    MatrixX& A = level.stacked;
    A.setZero(mk + 6, 6);
    if (k == 0) A.topRows(mk) = level.scaled;
    else A.topLeftCorner(mk, n).noalias() = level.scaled * N;
    A.bottomRows(6).diagonal().setConstant(sqrt_alpha);
    const Vec6 y = solve_stacked(A, level.rhs, level.c, level.decomposition);
    z.noalias() += N * y.head(n);
    if (k + 1 == level_count) break;
    // N_k = N_{k−1} V_k: the exact (undamped) null space of C = B_k N_{k−1}, from the SVD of the R factor
    // of C = Q R (same singular values and right singular vectors; R is at most 6 by 6). Unblocked
    // Householder triangularization in place (Eigen's HouseholderQR is blocked and allocates).
    MatrixX& H = level.reduced;
    H = A.topRows(mk);
    const Index r = std::min<Index>(mk, n);
    double tau = 0, beta = 0, work[6];
    for (Index j = 0; j < r; ++j) {
      H.col(j).tail(mk - j).makeHouseholderInPlace(tau, beta);
      H(j, j) = beta;
      if (j + 1 < n)
        H.block(j, j + 1, mk - j, n - j - 1).applyHouseholderOnTheLeft(H.col(j).tail(mk - j - 1), tau, work);
    }
    Small R = Small::Zero(r, n);
    for (Index i = 0; i < r; ++i) R.row(i).tail(n - i) = H.row(i).segment(i, n - i);
    const Eigen::JacobiSVD<Small> svd(R, Eigen::ComputeFullV);
    const auto& sigma = svd.singularValues();
    Index rank = 0;
    if (sigma.size() > 0 && sigma[0] > 0.0)
      while (rank < sigma.size() && sigma[rank] > priority_rank_tolerance * sigma[0]) ++rank;
    if (rank > 0) {
      const Basis next = N * svd.matrixV().rightCols(n - rank);
      N = next;
    }
  }
  const Vec6 dX = z.cwiseQuotient(wx);
  if (!dX.allFinite()) throw NumericalError("prioritized_least_squares_step: non-finite command");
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

namespace {
/// The largest c ∈ [0, 1] with ‖a + c d‖ ≤ limit, given ‖a‖ ≤ limit (the positive root of
/// ‖d‖² c² + 2 (a·d) c + ‖a‖² − limit² = 0, or 1 when a + d itself fits).
double feasible_fraction(const Vec3& a, const Vec3& d, double limit) {
  if ((a + d).norm() <= limit) return 1.0;
  const double dd = d.squaredNorm(), ad = a.dot(d), slack = std::max(0.0, limit * limit - a.squaredNorm());
  // c = slack / (ad + √(ad² + dd·slack)): the positive root, without cancellation.
  const double denominator = ad + std::sqrt(ad * ad + dd * slack);
  return denominator > 0.0 ? std::clamp(slack / denominator, 0.0, 1.0) : 0.0;
}
}  // namespace

Vec6 saturate_by_priority(const std::vector<Vec6>& cumulative, const RateLimits& limits, double h, bool* saturated) {
  ISONEEDLE_ASSERT(!cumulative.empty(), "saturate_by_priority: at least one level");
  bool scaled = false;
  Vec6 fits = saturate(cumulative.front(), limits, h, &scaled);  // validates the limits, h and the level-0 step
  if (scaled) {
    if (saturated) *saturated = true;
    return fits;
  }
  const double lin = limits.linear * h, ang = limits.angular * h;
  for (std::size_t k = 1; k < cumulative.size(); ++k) {
    if (!cumulative[k].allFinite()) throw InputError("dX", "command must be finite");
    const Vec6 d = cumulative[k] - fits;
    const double c = std::min(feasible_fraction(fits.head<3>(), d.head<3>(), lin),
                              feasible_fraction(fits.tail<3>(), d.tail<3>(), ang));
    fits += c * d;
    if (c < 1.0) {
      if (saturated) *saturated = true;
      return fits;
    }
  }
  if (saturated) *saturated = false;
  return fits;
}

}  // namespace isoneedle
