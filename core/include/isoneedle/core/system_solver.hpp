#pragma once
/// What a simulated object needs of the solver of its system A dx = b (paper eq. (1)): the free
/// motion of a step, solves with the factor that step uses, and that factor as plain arrays for the
/// compliance backends. The runtime implements it with CHOLMOD, synchronously or with a background
/// factorization (host/cholmod_system_solver.hpp); core ships a simplicial reference on Eigen
/// (SimplicialSystemSolver) so that the coupled step is testable without CHOLMOD.
#include <cstdint>
#include <memory>

#include <Eigen/SparseCholesky>

#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/sparse_factor.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// What one object's factor update did in the last step.
struct FactorUpdateReport {
  int factor_age = 0;       ///< steps between the A that was factorized and this step's A (0: fresh)
  int cg_iterations = 0;    ///< async: CG iterations of the free motion (0: the factor was exact)
  double cg_residual = 0;   ///< async: ‖b − A dx_free‖ / ‖b‖ reached (0 for `sync`)
  bool degraded = false;    ///< async: the step waited for, or made, a fresh factor on its own thread
  double wait_ms = 0;       ///< time the step spent waiting for the worker or factorizing itself
  /// The worker's own time (its assembly of A and the factorization) for the factor the step took
  /// from it (0: none taken this step): with wait_ms, whether a wait is a slow job or a late one.
  double work_ms = 0;
};

/// The solver of one object's system. Per step: solve_free_motion() once (Algorithm 1 line 1),
/// then any number of solve() and factor_view() with the factor that step uses (lines 3–4 and 17).
/// One object's solver is used from one thread at a time.
class SystemSolver {
public:
  virtual ~SystemSolver() = default;
  /// Factorizes `A` (`#dofs by #dofs`, SPD, a pattern fixed from step to step; or takes the factor
  /// its schedule makes current) and solves A dx = b into `dx`; `report` says how. Throws
  /// NumericalError if A is not positive definite.
  virtual void solve_free_motion(const SparseMatrix& A, const VectorX& b, VectorX& dx, FactorUpdateReport& report) = 0;
  /// x = A⁻¹ rhs with the factor of the current step. `rhs`, `x`: `#dofs`, not aliased. Requires
  /// solve_free_motion() first.
  virtual void solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const = 0;
  /// The same factor as plain arrays (SparseFactor; its epochs tell a backend whether it changed).
  /// Requires solve_free_motion() (or begin_step()) first.
  virtual const SparseFactor& factor_view() = 0;

  /// True for a solver that assembles A itself, away from the step, from a copy of the state (the
  /// runtime's `async` solver, whose worker assembles and factorizes). Its object then computes
  /// only b, matrix-free (ImplicitEulerSystem::assemble_right_hand_side), and calls begin_step()
  /// and solve() instead of solve_free_motion(). False (the default): A is assembled in the step.
  virtual bool assembles_matrix() const { return false; }
  /// assembles_matrix() solvers only. Starts the step at `state`: takes the factor the schedule
  /// makes current and, when due, hands a copy of `state` to the assembly of A (from
  /// `system`, borrowed until the solver is destroyed; its pattern must exist). Returns the
  /// matrix that factor is of (for the Dirichlet terms of b), valid until the next begin_step();
  /// `report` says how old it is. Throws NumericalError if a factorization failed.
  virtual const MatrixAssembly& begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                           FactorUpdateReport& report);
  /// assembles_matrix() solvers: the step has ended at `state` (the next step's, unless the caller
  /// changes it). A solver may start assembling and factorizing the next step's A from a copy of
  /// it now (the runtime's `ahead`). The default does nothing.
  virtual void end_step(const ImplicitEulerSystem& /*system*/, const ObjectState& /*state*/) {}
};

/// The core reference: Eigen's simplicial LDLᵀ with its AMD ordering, refactorized every step,
/// its factor view extracted on first use in a step (elimination tree parent[j] = min{i > j :
/// L(i, j) ≠ 0}). For tests and small objects; the runtime uses CHOLMOD.
class SimplicialSystemSolver final : public SystemSolver {
public:
  void solve_free_motion(const SparseMatrix& A, const VectorX& b, VectorX& dx, FactorUpdateReport& report) override;
  void solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const override;
  const SparseFactor& factor_view() override;

private:
  Eigen::SimplicialLDLT<SparseMatrix, Eigen::Lower> m_ldlt;
  bool m_analyzed = false, m_factorized = false, m_view_ready = false;
  SparseFactor m_view;
};

}  // namespace isoneedle
