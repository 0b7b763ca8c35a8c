#include "isoneedle/core/constraint_solver.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {

namespace {

/// A row whose Cholesky pivot is below this fraction of its diagonal lies within ~1e-6 rad (in the
/// W metric) of the span of the earlier rows: it is treated as redundant (regularised path).
constexpr double redundant_pivot_ratio = 1e-12;
/// ε = regularization_scale · max_i W_ii for the regularised (redundant rows) factorisation.
constexpr double regularization_scale = 1e-10;
constexpr int direct_refinements = 2;
constexpr int regularized_refinements = 4;
/// Sweeps between exact recomputations of w = Wλ − δ (the incremental update drifts by rounding).
constexpr int recompute_period = 64;

double friction_bound(Index i, const std::vector<int>& normal_row, const std::vector<double>& friction,
                      const Eigen::Ref<const VectorX>& lambda) {
  const int k = normal_row[static_cast<std::size_t>(i)];
  const double mu = friction[static_cast<std::size_t>(i)];
  return k < 0 ? mu : mu * std::abs(lambda[k]);
}

/// Projection of a candidate λ_i onto row i's admissible set (given the other λ).
double project(Index i, double candidate, const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
               const std::vector<double>& friction, const Eigen::Ref<const VectorX>& lambda) {
  switch (kinds[static_cast<std::size_t>(i)]) {
    case RowKind::bilateral:
      return candidate;
    case RowKind::unilateral:
      return std::max(candidate, 0.0);
    case RowKind::friction: {
      const double c = friction_bound(i, normal_row, friction, lambda);
      return std::clamp(candidate, -c, c);
    }
  }
  return candidate;
}

/// ‖r‖₂ of the scaled natural residual, given w = Wλ − δ (docs/constraints.md "Residual").
double natural_residual_norm(const Eigen::Ref<const MatrixX>& W, const std::vector<RowKind>& kinds,
                             const std::vector<int>& normal_row, const std::vector<double>& friction,
                             const Eigen::Ref<const VectorX>& lambda, const Eigen::Ref<const VectorX>& w) {
  double sum = 0.0;
  for (Index i = 0; i < w.size(); ++i) {
    const double d = W(i, i);
    const double a = d * lambda[i];
    double r = 0.0;
    switch (kinds[static_cast<std::size_t>(i)]) {
      case RowKind::bilateral:
        r = w[i];
        break;
      case RowKind::unilateral:
        r = std::min(a, w[i]);
        break;
      case RowKind::friction: {
        const double c = d * friction_bound(i, normal_row, friction, lambda);
        r = a - std::clamp(a - w[i], -c, c);
        break;
      }
    }
    sum += r * r;
  }
  return std::sqrt(sum);
}

void check_sizes(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                 const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                 const std::vector<double>& friction) {
  const Index m = delta.size();
  ISONEEDLE_ASSERT(W.rows() == m && W.cols() == m, "W must be m by m with m = delta.size()");
  ISONEEDLE_ASSERT(static_cast<Index>(kinds.size()) == m, "kinds must have one entry per row");
  ISONEEDLE_ASSERT(static_cast<Index>(normal_row.size()) == m, "normal_row must have one entry per row");
  ISONEEDLE_ASSERT(static_cast<Index>(friction.size()) == m, "friction must have one entry per row");
  for (Index i = 0; i < m; ++i) {
    if (kinds[static_cast<std::size_t>(i)] != RowKind::friction) continue;
    const int k = normal_row[static_cast<std::size_t>(i)];
    ISONEEDLE_ASSERT(k == -1 || (k >= 0 && k < m), "friction row's normal row out of range");
    ISONEEDLE_ASSERT(k == -1 || kinds[static_cast<std::size_t>(k)] != RowKind::friction,
                     "friction row's normal row must not be a friction row");
  }
}

}  // namespace

std::string_view to_string(SolveStatus status) {
  switch (status) {
    case SolveStatus::converged:
      return "converged";
    case SolveStatus::iteration_limit:
      return "iteration_limit";
    case SolveStatus::time_limit:
      return "time_limit";
    case SolveStatus::failed:
      return "failed";
  }
  return "unknown";
}

double constraint_residual(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                           const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                           const std::vector<double>& friction, const Eigen::Ref<const VectorX>& lambda) {
  check_sizes(W, delta, kinds, normal_row, friction);
  ISONEEDLE_ASSERT(lambda.size() == delta.size(), "lambda must have one entry per row");
  const VectorX w = W * lambda - delta;
  return natural_residual_norm(W, kinds, normal_row, friction, lambda, w);
}

void ConstraintSolver::solve(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                             const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                             const std::vector<double>& friction, const ConstraintSolverOptions& options,
                             const VectorX* warm_start, ConstraintSolution& solution) {
  check_sizes(W, delta, kinds, normal_row, friction);
  const Index m = delta.size();
  ISONEEDLE_ASSERT(warm_start == nullptr || warm_start->size() == m, "warm start must have one entry per row");
  ISONEEDLE_ASSERT(options.max_iterations >= 1, "max_iterations must be >= 1");
  ISONEEDLE_ASSERT(options.tolerance >= 0.0, "tolerance must be >= 0");
  ISONEEDLE_ASSERT(options.time_limit_ms > 0.0, "time_limit_ms must be > 0");

  solution.regularized = false;
  solution.iterations = 0;
  solution.residual = 0.0;
  solution.lambda.setZero(m);

  bool finite = W.allFinite() && delta.allFinite() && (warm_start == nullptr || warm_start->allFinite());
  bool only_bilateral = true;
  for (Index i = 0; i < m && finite; ++i) {
    if (!(W(i, i) >= 0.0)) finite = false;
    if (kinds[static_cast<std::size_t>(i)] != RowKind::bilateral) only_bilateral = false;
    if (kinds[static_cast<std::size_t>(i)] == RowKind::friction) {
      const double mu = friction[static_cast<std::size_t>(i)];
      if (!(std::isfinite(mu) && mu >= 0.0)) finite = false;
    }
  }
  if (!finite) {
    solution.status = SolveStatus::failed;
    solution.residual = std::numeric_limits<double>::quiet_NaN();
    return;
  }
  // Nothing violated (or no rows): λ = 0 satisfies every law exactly.
  if (m == 0 || delta.squaredNorm() == 0.0) {
    solution.status = SolveStatus::converged;
    return;
  }
  if (only_bilateral)
    solve_direct(W, delta, options, solution);
  else
    solve_projected_gauss_seidel(W, delta, kinds, normal_row, friction, options, warm_start, solution);
}

void ConstraintSolver::solve_direct(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                                    const ConstraintSolverOptions& options, ConstraintSolution& solution) {
  const double delta_norm = delta.norm();
  VectorX& lambda = solution.lambda;
  auto relative_residual = [&] {
    m_w.noalias() = W * lambda;
    m_w -= delta;
    return m_w.norm() / delta_norm;
  };

  m_llt.compute(W);
  bool redundant = m_llt.info() != Eigen::Success;
  if (!redundant) {
    const auto L = m_llt.matrixLLT().diagonal();
    for (Index i = 0; i < W.rows() && !redundant; ++i)
      if (!(L[i] * L[i] > redundant_pivot_ratio * W(i, i))) redundant = true;
  }
  if (!redundant) {
    lambda = m_llt.solve(delta);
    solution.iterations = 1;
    solution.residual = relative_residual();
    for (int r = 0; r < direct_refinements && solution.residual > options.tolerance; ++r) {
      m_correction = m_llt.solve(m_w);  // m_w = Wλ − δ
      lambda -= m_correction;
      ++solution.iterations;
      solution.residual = relative_residual();
    }
    solution.status = SolveStatus::converged;
    return;
  }

  // Redundant (or numerically singular) rows: factor W + εI and refine against W (iterated Tikhonov).
  solution.regularized = true;
  const double max_diagonal = W.diagonal().maxCoeff();
  if (!(max_diagonal > 0.0)) {  // all rows empty but δ ≠ 0: nothing can fix the violation
    solution.status = SolveStatus::failed;
    solution.residual = 1.0;
    return;
  }
  m_regularized = W;
  m_regularized.diagonal().array() += regularization_scale * max_diagonal;
  m_ldlt.compute(m_regularized);
  if (m_ldlt.info() != Eigen::Success || !(m_ldlt.vectorD().minCoeff() > 0.0)) {  // W not PSD
    solution.status = SolveStatus::failed;
    solution.residual = relative_residual();
    return;
  }
  lambda = m_ldlt.solve(delta);
  solution.iterations = 1;
  solution.residual = relative_residual();
  for (int r = 0; r < regularized_refinements && solution.residual > options.tolerance; ++r) {
    m_correction = m_ldlt.solve(m_w);
    lambda -= m_correction;
    ++solution.iterations;
    solution.residual = relative_residual();
  }
  solution.status = solution.residual <= options.tolerance ? SolveStatus::converged : SolveStatus::failed;
}

void ConstraintSolver::solve_projected_gauss_seidel(const Eigen::Ref<const MatrixX>& W,
                                                    const Eigen::Ref<const VectorX>& delta,
                                                    const std::vector<RowKind>& kinds,
                                                    const std::vector<int>& normal_row,
                                                    const std::vector<double>& friction,
                                                    const ConstraintSolverOptions& options,
                                                    const VectorX* warm_start, ConstraintSolution& solution) {
  const Index m = delta.size();
  const double delta_norm = delta.norm();
  VectorX& lambda = solution.lambda;
  // Warm start, projected in row order so that friction bounds see projected normal forces.
  if (warm_start != nullptr) {
    lambda = *warm_start;
    for (Index i = 0; i < m; ++i) lambda[i] = project(i, lambda[i], kinds, normal_row, friction, lambda);
  }
  auto exact_w = [&] {
    m_w.noalias() = W * lambda;
    m_w -= delta;
  };
  auto residual = [&] { return natural_residual_norm(W, kinds, normal_row, friction, lambda, m_w) / delta_norm; };
  const auto now_ms = [&options]() -> double {
    if (options.clock_ms) return options.clock_ms();
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now().time_since_epoch()).count();
  };

  exact_w();
  const double start = now_ms();
  for (int it = 1;; ++it) {
    for (Index i = 0; i < m; ++i) {
      const double d = W(i, i);
      if (d == 0.0) continue;  // an empty row cannot move; its residual stays in r(λ)
      const double old = lambda[i];
      const double updated = project(i, old - m_w[i] / d, kinds, normal_row, friction, lambda);
      const double step = updated - old;
      if (step != 0.0) {
        lambda[i] = updated;
        m_w.noalias() += step * W.col(i);  // keeps w = Wλ − δ without a full product
      }
    }
    solution.iterations = it;
    if (it % recompute_period == 0) exact_w();
    solution.residual = residual();
    if (solution.residual <= options.tolerance) {
      exact_w();  // confirm on the exact w (the incremental one carries rounding drift)
      solution.residual = residual();
      if (solution.residual <= options.tolerance) {
        solution.status = SolveStatus::converged;
        return;
      }
    }
    const bool out_of_time = now_ms() - start >= options.time_limit_ms;
    if (out_of_time || it >= options.max_iterations) {
      exact_w();
      solution.residual = residual();
      solution.status = out_of_time ? SolveStatus::time_limit : SolveStatus::iteration_limit;
      return;
    }
  }
}

ConstraintSolution solve_constraints(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                                     const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                                     const std::vector<double>& friction, const ConstraintSolverOptions& options,
                                     const VectorX* warm_start) {
  ConstraintSolver solver;
  ConstraintSolution solution;
  solver.solve(W, delta, kinds, normal_row, friction, options, warm_start, solution);
  return solution;
}

ConstraintSolution solve_constraints(const Eigen::Ref<const MatrixX>& W, const ConstraintRows& rows,
                                     const ConstraintSolverOptions& options, const VectorX* warm_start) {
  return solve_constraints(W, rows.violations(), rows.kinds(), rows.normal_rows(), rows.friction_coefficients(),
                           options, warm_start);
}

}  // namespace isoneedle
