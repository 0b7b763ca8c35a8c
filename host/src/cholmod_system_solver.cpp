#include "isoneedle/host/cholmod_system_solver.hpp"

#include "async_factor.hpp"
#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle::host {

CholmodSystemSolver::CholmodSystemSolver(CholmodOptions factor_options, FactorUpdateOptions factor_update)
    : m_factor(factor_options), m_factor_update(factor_update) {
  if (factor_update.mode != FactorUpdateMode::sync) m_async = std::make_unique<AsyncFactor>(factor_options, factor_update);
}

CholmodSystemSolver::~CholmodSystemSolver() = default;

const CholmodFactorization& CholmodSystemSolver::factorization() const { return m_async ? m_async->current() : m_factor; }

void CholmodSystemSolver::solve_free_motion(const SparseMatrix& A, const VectorX& b, VectorX& dx, FactorUpdateReport& report) {
  if (m_async) {
    m_async->free_motion(A, b, dx, report);
    return;
  }
  if (!m_factor.is_analyzed()) m_factor.analyze(A);
  m_factor_view_ready = false;
  m_factor.factorize(A);
  m_factor.solve(b, dx);
  report = FactorUpdateReport{};
}

bool CholmodSystemSolver::assembles_matrix() const {
  return m_async != nullptr && (m_factor_update.mode == FactorUpdateMode::ahead || m_factor_update.solve == StaleSolve::direct);
}

void CholmodSystemSolver::end_step(const ImplicitEulerSystem& system, const ObjectState& state) {
  if (m_async) m_async->end_step(system, state);
}

const MatrixAssembly& CholmodSystemSolver::begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                                      FactorUpdateReport& report) {
  ISONEEDLE_ASSERT(assembles_matrix(), "begin_step() needs ahead, or async with the direct stale solve");
  return m_async->begin_step(system, state, report);
}

void CholmodSystemSolver::solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const {
  factorization().solve(rhs, x);
}

const SparseFactor& CholmodSystemSolver::factor_view() {
  if (m_async) {
    ISONEEDLE_ASSERT(m_async->current().is_factorized(), "factor_view() before solve_free_motion()");
    return m_async->current_view();
  }
  ISONEEDLE_ASSERT(m_factor.is_factorized(), "factor_view() before solve_free_motion()");
  if (!m_factor_view_ready) {
    m_factor.factor_view(m_factor_view);
    m_factor_view_ready = true;
  }
  return m_factor_view;
}

std::unique_ptr<SimulatedObject> make_simulated_object(std::string name, ObjectState state,
                                                       std::vector<std::unique_ptr<ForceField>> force_fields,
                                                       const ImplicitEulerParameters& parameters,
                                                       CholmodOptions factor_options, FactorUpdateOptions factor_update) {
  return std::make_unique<SimulatedObject>(std::move(name), std::move(state), std::move(force_fields), parameters,
                                           std::make_unique<CholmodSystemSolver>(factor_options, factor_update));
}

const CholmodFactorization& cholmod_factorization(const SimulatedObject& object) {
  const auto* solver = dynamic_cast<const CholmodSystemSolver*>(&object.solver());
  ISONEEDLE_ASSERT(solver != nullptr, "cholmod_factorization: the object's solver is not CHOLMOD");
  return solver->factorization();
}

}  // namespace isoneedle::host
