#include "isoneedle/core/checked_compliance_backend.hpp"

#include <algorithm>
#include <limits>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

void PrecisionReport::merge(const PrecisionReport& other) {
  max_absolute = std::max(max_absolute, other.max_absolute);
  max_relative = std::max(max_relative, other.max_relative);
}

PrecisionReport compare(const MatrixX& a, const MatrixX& b) {
  PrecisionReport r;
  if (a.rows() != b.rows() || a.cols() != b.cols()) {
    r.max_absolute = r.max_relative = std::numeric_limits<double>::infinity();
    return r;
  }
  if (a.size() == 0) return r;
  r.max_absolute = (a - b).cwiseAbs().maxCoeff();
  const double scale = std::max(b.cwiseAbs().maxCoeff(), std::numeric_limits<double>::min());
  r.max_relative = r.max_absolute / scale;
  return r;
}

CheckedComplianceBackend::CheckedComplianceBackend(std::unique_ptr<ComplianceBackend> tested,
                                                   std::unique_ptr<ComplianceBackend> reference)
    : m_tested(std::move(tested)), m_reference(std::move(reference)) {
  ISONEEDLE_ASSERT(m_tested && m_reference, "checked backend needs two backends");
}

std::string CheckedComplianceBackend::name() const {
  return "checked (" + m_tested->name() + " against " + m_reference->name() + ")";
}

void CheckedComplianceBackend::set_factor(const SparseFactor& factor) {
  m_tested->set_factor(factor);
  m_reference->set_factor(factor);
}

void CheckedComplianceBackend::compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) {
  m_tested->compute(H, H_O, m_W, m_W_O);
  m_reference->compute(H, H_O, W, W_O);
  m_last_W = compare(m_W, W);
  m_last_W_O = compare(m_W_O, W_O);
  m_worst_W.merge(m_last_W);
  m_worst_W_O.merge(m_last_W_O);
}

FallbackComplianceBackend::FallbackComplianceBackend(std::unique_ptr<ComplianceBackend> primary,
                                                     std::unique_ptr<ComplianceBackend> fallback)
    : m_primary(std::move(primary)), m_fallback(std::move(fallback)) {
  ISONEEDLE_ASSERT(m_primary && m_fallback, "fallback backend needs two backends");
}

std::string FallbackComplianceBackend::name() const {
  return fell_back() ? m_fallback->name() + " (after " + m_primary->name() + " failed)" : m_primary->name();
}

void FallbackComplianceBackend::fail_over(const std::exception& e) {
  m_failure = e.what();
  m_primary.reset();  // release the device resources; it is not used again
}

void FallbackComplianceBackend::set_factor(const SparseFactor& factor) {
  if (!fell_back()) {
    try {
      m_primary->set_factor(factor);
      // Kept so that a failure in compute() can be replayed on the fallback; an unchanged factor
      // (same epochs, e.g. a resident one between two asynchronous updates) is not copied again.
      if (factor.values_epoch == 0 || factor.values_epoch != m_factor_copy.values_epoch ||
          factor.pattern_epoch != m_factor_copy.pattern_epoch)
        m_factor_copy = factor;
      return;
    } catch (const Error& e) {
      fail_over(e);
    }
  }
  m_fallback->set_factor(factor);
}

void FallbackComplianceBackend::compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) {
  if (!fell_back()) {
    try {
      m_primary->compute(H, H_O, W, W_O);
      return;
    } catch (const Error& e) {
      fail_over(e);
      m_fallback->set_factor(m_factor_copy);
    }
  }
  m_fallback->compute(H, H_O, W, W_O);
}

bool FallbackComplianceBackend::correction(const VectorX& lambda, VectorX& dx) {
  if (fell_back()) return false;
  try {
    return m_primary->correction(lambda, dx);
  } catch (const Error& e) {
    fail_over(e);
    return false;
  }
}

}  // namespace isoneedle
