#include "isoneedle/core/system_solver.hpp"

#include <atomic>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {
// Epochs unique in the process (SparseFactor); CHOLMOD's factorization numbers its own from 1 in
// another counter, so these count down from the top to stay apart.
std::atomic<std::uint64_t> next_epoch{~std::uint64_t{0} >> 1};
}  // namespace

const MatrixAssembly& SystemSolver::begin_step(const ImplicitEulerSystem& /*system*/, const ObjectState& /*state*/,
                                               FactorUpdateReport& /*report*/) {
  throw ContractViolation("begin_step() on a solver that does not assemble its matrix (assembles_matrix() is false)");
}

void SimplicialSystemSolver::solve_free_motion(const SparseMatrix& A, const VectorX& b, VectorX& dx,
                                               FactorUpdateReport& report) {
  ISONEEDLE_ASSERT(A.rows() == A.cols() && b.size() == A.rows(), "solve_free_motion: A must be square and b match it");
  if (!m_analyzed) {
    m_ldlt.analyzePattern(A);
    m_analyzed = true;
    m_view.pattern_epoch = next_epoch--;
  }
  m_ldlt.factorize(A);
  m_factorized = m_ldlt.info() == Eigen::Success && (m_ldlt.vectorD().array() > 0).all();  // D > 0: A SPD
  if (!m_factorized) throw NumericalError("the system matrix is not positive definite");
  dx = m_ldlt.solve(b);
  report = FactorUpdateReport{};
  m_view_ready = false;
  m_view.values_epoch = next_epoch--;
}

void SimplicialSystemSolver::solve(const Eigen::Ref<const VectorX>& rhs, Eigen::Ref<VectorX> x) const {
  ISONEEDLE_ASSERT(m_factorized, "solve() before solve_free_motion()");
  x = m_ldlt.solve(VectorX(rhs));
}

const SparseFactor& SimplicialSystemSolver::factor_view() {
  ISONEEDLE_ASSERT(m_factorized, "factor_view() before solve_free_motion()");
  if (m_view_ready) return m_view;
  // Eigen: P A Pᵀ = L D Lᵀ with P the permutation permutationP(), (P v)_k = v[Pinv(k)].
  const auto L = m_ldlt.matrixL();
  const SparseMatrix lower = SparseMatrix(L.nestedExpression());  // strictly lower, unit diagonal implied
  const Index n = lower.rows();
  SparseFactor& f = m_view;
  f.n = static_cast<int>(n);
  f.perm.resize(static_cast<std::size_t>(n));
  const auto& Pinv = m_ldlt.permutationPinv().indices();
  for (Index k = 0; k < n; ++k) f.perm[static_cast<std::size_t>(k)] = Pinv[k];
  f.col_ptr.assign(1, 0);
  f.row_index.clear();
  f.values.clear();
  f.parent.assign(static_cast<std::size_t>(n), -1);
  for (Index j = 0; j < n; ++j) {
    f.row_index.push_back(static_cast<int>(j));
    f.values.push_back(1.0);
    for (SparseMatrix::InnerIterator it(lower, j); it; ++it) {
      if (it.row() <= j) continue;
      if (f.parent[static_cast<std::size_t>(j)] < 0) f.parent[static_cast<std::size_t>(j)] = static_cast<int>(it.row());
      f.row_index.push_back(static_cast<int>(it.row()));
      f.values.push_back(it.value());
    }
    f.col_ptr.push_back(static_cast<int>(f.row_index.size()));
  }
  const VectorX D = m_ldlt.vectorD();  // a copy: vectorD() returns by value
  f.diagonal.assign(D.data(), D.data() + n);
  m_view_ready = true;
  return f;
}

}  // namespace isoneedle
