#pragma once
/// The runtime's solver of an object's system A dx = b: CHOLMOD, refactorized in the step (`sync`),
/// by a background worker while the step uses the newest finished factor (`async`), or by a
/// background worker between steps (`ahead`; docs/factorization.md "Asynchronous factor update").
#include <memory>
#include <string>
#include <vector>

#include "isoneedle/core/simulated_object.hpp"
#include "isoneedle/core/system_solver.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/factor_update.hpp"

namespace isoneedle::host {

using isoneedle::SimulatedObject;

class AsyncFactor;

/// SystemSolver on CHOLMOD. The symbolic factorization is computed on the first step and reused
/// (fixed sparsity pattern). With FactorUpdateMode::async the numeric factorization runs on a
/// background thread and solve(), factor_view() and the free motion all use the newest finished
/// factor.
class CholmodSystemSolver final : public SystemSolver {
public:
  explicit CholmodSystemSolver(CholmodOptions factor_options = {}, FactorUpdateOptions factor_update = {});
  ~CholmodSystemSolver() override;

  void solve_free_motion(const SparseMatrix& A, const VectorX& b, VectorX& dx, FactorUpdateReport& report) override;
  void solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const override;
  /// `sync`: extracted on the first call after solve_free_motion() and cached for the rest of the
  /// step; `async`: extracted by the worker.
  const SparseFactor& factor_view() override;
  /// True for `ahead`, and for `async` with StaleSolve::direct: the worker assembles A from a copy
  /// of the state and factorizes it; the step computes b matrix-free (docs/factorization.md
  /// "Matrix-free step").
  bool assembles_matrix() const override;
  const MatrixAssembly& begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                   FactorUpdateReport& report) override;
  /// `ahead`: hands the state the step ended at to the worker (the next step's A).
  void end_step(const ImplicitEulerSystem& system, const ObjectState& state) override;

  /// The factor the current step uses (of this step's A with `sync`; of the A of
  /// FactorUpdateReport::factor_age steps ago with `async`).
  const CholmodFactorization& factorization() const;
  FactorUpdateMode mode() const { return m_factor_update.mode; }

private:
  CholmodFactorization m_factor;  // sync
  FactorUpdateOptions m_factor_update;
  std::unique_ptr<AsyncFactor> m_async;  // async, ahead
  SparseFactor m_factor_view;
  bool m_factor_view_ready = false;
};

/// A simulated object whose system is solved by CHOLMOD (CholmodSystemSolver).
std::unique_ptr<SimulatedObject> make_simulated_object(std::string name, ObjectState state,
                                                       std::vector<std::unique_ptr<ForceField>> force_fields,
                                                       const ImplicitEulerParameters& parameters,
                                                       CholmodOptions factor_options = {},
                                                       FactorUpdateOptions factor_update = {});

/// The CHOLMOD factor `object` uses now. Throws ContractViolation if its solver is not a
/// CholmodSystemSolver.
const CholmodFactorization& cholmod_factorization(const SimulatedObject& object);

}  // namespace isoneedle::host
