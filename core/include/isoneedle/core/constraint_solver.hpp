#pragma once
/// Step (4) of the four-step method: the constraint forces λ of W λ = δ (paper eq. (1)–(2);
/// docs/design.md §4.3; docs/constraints.md "Solver").
#include <Eigen/Cholesky>
#include <functional>
#include <string_view>
#include <vector>

#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Caps and tolerance of the constraint solve.
struct ConstraintSolverOptions {
  int max_iterations = 200;     ///< Gauss–Seidel sweeps (≥ 1)
  double tolerance = 1e-10;     ///< relative residual r(λ)/‖δ‖ at which the solve has converged (≥ 0)
  double time_limit_ms = 5.0;   ///< wall time of the Gauss–Seidel loop, ms (> 0; +∞ disables the cap)
  /// Clock in ms (any origin). Empty: std::chrono::steady_clock. Tests inject a fake clock here.
  std::function<double()> clock_ms;
};

/// Outcome of a constraint solve. Only `converged` means r(λ) ≤ tolerance·‖δ‖ (or an exact direct
/// solve, see below); every other status is degraded and must be reported as such by the caller.
enum class SolveStatus {
  converged,        ///< bilateral set solved directly, or Gauss–Seidel residual below tolerance
  iteration_limit,  ///< Gauss–Seidel stopped at max_iterations; λ is the last (feasible) iterate
  time_limit,       ///< Gauss–Seidel stopped at time_limit_ms; λ is the last (feasible) iterate
  failed            ///< non-finite input, W not positive semidefinite, or redundant rows with inconsistent δ
};

/// "converged", "iteration_limit", "time_limit", "failed".
std::string_view to_string(SolveStatus status);

struct ConstraintSolution {
  VectorX lambda;                         ///< `m`, N (N·m for angular rows); zeros when failed on input
  SolveStatus status = SolveStatus::failed;
  int iterations = 0;                     ///< sweeps (Gauss–Seidel) or factor solves (direct)
  double residual = 0.0;                  ///< r(λ)/‖δ‖ (docs/constraints.md "Residual"); NaN on bad input
  bool regularized = false;               ///< direct path only: W was singular, W + εI was factorised
  bool degraded() const { return status != SolveStatus::converged; }
};

/// Solves for λ (`m`, N) given the compliance W (`m by m`, m/N, symmetric positive semidefinite,
/// W = Σ_n H_n A_n⁻¹ H_nᵀ) and the violations δ (`m`, m): find λ with w = Wλ − δ obeying each row's
/// law (RowKind; friction rows bounded by |λ_f| ≤ μ_f |λ_k|, k = normal_row[f], or by the constant
/// μ_f in N when k = −1). The corrected increment is then dx_n = dx_free,n + A_n⁻¹ H_nᵀ λ.
///
///  - All rows bilateral: dense Cholesky W = LLᵀ (Eigen LLT) and up to 2 steps of iterative refinement;
///    converged, `iterations` = number of solves with the factor. If W is not numerically positive
///    definite (redundant rows) the factor is of W + εI, ε = 1e-10·max_i W_ii (LDLᵀ, Eigen LDLT) with
///    up to 4 refinement steps against W (iterated Tikhonov, which tends to the minimum-norm λ); then
///    `regularized` is set and the status is converged only if the residual reaches `tolerance`,
///    failed otherwise (δ not in the range of W: contradicting redundant rows).
///  - Otherwise: projected Gauss–Seidel in row order (bilateral rows unprojected, unilateral λ ≥ 0,
///    friction clamped to ±bound with the current normal λ), warm-started from `warm_start`
///    (projected first; nullptr or zeros: from 0), capped by max_iterations and time_limit_ms.
///    Rows with W_ii = 0 are left at their projected warm start.
/// Non-finite W, δ, μ or warm start, μ < 0, or W_ii < 0: status failed (no throw). Sizes and
/// normal-row indices are asserted (ContractViolation). ‖δ‖ = 0 returns λ = 0, converged, 0 iterations.
ConstraintSolution solve_constraints(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                                     const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                                     const std::vector<double>& friction, const ConstraintSolverOptions& options,
                                     const VectorX* warm_start = nullptr);

/// Same, with kinds, normal rows, μ and δ taken from `rows`.
ConstraintSolution solve_constraints(const Eigen::Ref<const MatrixX>& W, const ConstraintRows& rows,
                                     const ConstraintSolverOptions& options, const VectorX* warm_start = nullptr);

/// The residual measure r(λ) (m) of docs/constraints.md, unnormalised: the 2-norm of the scaled
/// natural residual r_i = a_i − P_i(a_i − w_i), a_i = W_ii λ_i, w = Wλ − δ, P_i the projection onto
/// the row's admissible set scaled by W_ii (ℝ for bilateral rows, so r_i = w_i; [0, ∞) for unilateral
/// rows, so r_i = min(W_ii λ_i, w_i); [−W_ii c, W_ii c] for friction rows with bound c). Zero exactly
/// when λ satisfies every row law (for W_ii > 0).
double constraint_residual(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                           const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                           const std::vector<double>& friction, const Eigen::Ref<const VectorX>& lambda);

/// Reusable solver: keeps the factorisation and scratch vectors between calls, so a step whose m
/// repeats does not allocate (besides what `solution.lambda` already holds). Same semantics as
/// solve_constraints.
class ConstraintSolver {
public:
  void solve(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
             const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
             const std::vector<double>& friction, const ConstraintSolverOptions& options,
             const VectorX* warm_start, ConstraintSolution& solution);

private:
  void solve_direct(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                    const ConstraintSolverOptions& options, ConstraintSolution& solution);
  void solve_projected_gauss_seidel(const Eigen::Ref<const MatrixX>& W, const Eigen::Ref<const VectorX>& delta,
                                    const std::vector<RowKind>& kinds, const std::vector<int>& normal_row,
                                    const std::vector<double>& friction, const ConstraintSolverOptions& options,
                                    const VectorX* warm_start, ConstraintSolution& solution);

  Eigen::LLT<MatrixX> m_llt;
  Eigen::LDLT<MatrixX> m_ldlt;
  MatrixX m_regularized;
  VectorX m_w;           // Wλ − δ
  VectorX m_correction;  // refinement step
};

}  // namespace isoneedle
