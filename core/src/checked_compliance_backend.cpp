#include "isoneedle/core/checked_compliance_backend.hpp"

#include <algorithm>
#include <limits>
#include <utility>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {
// The batch keys of the decorators: one per decorator type, so that compute_all() meets only its own.
constexpr char k_checked_batch = 0;
constexpr char k_fallback_batch = 0;
}  // namespace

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
  record_differences(W, W_O);
}

const void* CheckedComplianceBackend::batch_key() const { return &k_checked_batch; }

void CheckedComplianceBackend::compute_all(std::span<ComplianceJob> jobs) {
  m_inner.clear();
  for (const ComplianceJob& job : jobs) {
    auto& checked = static_cast<CheckedComplianceBackend&>(*job.backend);  // the key is this type's
    m_inner.push_back({checked.m_tested.get(), job.H, job.H_O, &checked.m_W, &checked.m_W_O});
  }
  compute_compliance(m_inner);
  m_inner.clear();
  for (const ComplianceJob& job : jobs)
    m_inner.push_back({static_cast<CheckedComplianceBackend&>(*job.backend).m_reference.get(), job.H, job.H_O, job.W, job.W_O});
  compute_compliance(m_inner);
  for (const ComplianceJob& job : jobs) static_cast<CheckedComplianceBackend&>(*job.backend).record_differences(*job.W, *job.W_O);
}

void CheckedComplianceBackend::record_differences(const MatrixX& W, const MatrixX& W_O) {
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

const void* FallbackComplianceBackend::batch_key() const { return &k_fallback_batch; }

void FallbackComplianceBackend::compute_all(std::span<ComplianceJob> jobs) {
  m_inner.clear();
  for (const ComplianceJob& job : jobs) {
    auto& b = static_cast<FallbackComplianceBackend&>(*job.backend);  // the key is this type's
    if (!b.fell_back()) m_inner.push_back({b.m_primary.get(), job.H, job.H_O, job.W, job.W_O});
  }
  try {
    compute_compliance(m_inner);
  } catch (const Error& e) {
    fail_over_batch(jobs, e);
    return;
  }
  for (const ComplianceJob& job : jobs) {
    auto& b = static_cast<FallbackComplianceBackend&>(*job.backend);
    if (b.fell_back()) b.m_fallback->compute(*job.H, *job.H_O, *job.W, *job.W_O);
  }
}

template <class Job>
void FallbackComplianceBackend::fail_over_all(std::span<Job> jobs, const std::exception& e) {
  for (const Job& job : jobs) {
    auto& b = static_cast<FallbackComplianceBackend&>(*job.backend);  // the key is this type's
    if (b.fell_back()) continue;
    b.fail_over(e);
    b.m_fallback->set_factor(b.m_factor_copy);  // the next compute() is the fallback's
  }
}

void FallbackComplianceBackend::fail_over_batch(std::span<ComplianceJob> jobs, const std::exception& e) {
  fail_over_all(jobs, e);
  for (const ComplianceJob& job : jobs) static_cast<FallbackComplianceBackend&>(*job.backend).m_fallback->compute(*job.H, *job.H_O, *job.W, *job.W_O);
}

bool FallbackComplianceBackend::begin_compute_all(std::span<ComplianceJob> jobs) {
  m_inner_begun = false;
  m_inner.clear();
  for (const ComplianceJob& job : jobs) {
    auto& b = static_cast<FallbackComplianceBackend&>(*job.backend);  // the key is this type's
    if (b.fell_back()) return false;
    m_inner.push_back({b.m_primary.get(), job.H, job.H_O, job.W, job.W_O});
  }
  const void* key = m_inner.front().backend->batch_key();
  for (const ComplianceJob& job : m_inner)
    if (key == nullptr || job.backend->batch_key() != key) return false;  // not one device's batch: compute_all()
  try {
    m_inner_begun = m_inner.front().backend->begin_compute_all(m_inner);
  } catch (const Error& e) {
    fail_over_batch(jobs, e);  // computed: finish_compute_all() has nothing left to do
    return true;
  }
  return m_inner_begun;
}

void FallbackComplianceBackend::finish_compute_all(std::span<ComplianceJob> jobs) {
  if (!std::exchange(m_inner_begun, false)) return;
  try {
    m_inner.front().backend->finish_compute_all(m_inner);
  } catch (const Error& e) {
    fail_over_batch(jobs, e);
  }
}

template <class Call>
bool FallbackComplianceBackend::primary_correction(Call&& call) {
  if (fell_back()) return false;
  try {
    return call(*m_primary);
  } catch (const Error& e) {
    fail_over(e);
    m_fallback->set_factor(m_factor_copy);  // the next compute() is the fallback's
    return false;
  }
}

bool FallbackComplianceBackend::begin_correction(const VectorX& lambda) {
  return primary_correction([&](ComplianceBackend& primary) { return primary.begin_correction(lambda); });
}

void FallbackComplianceBackend::begin_correction_all(std::span<CorrectionJob> jobs) {
  m_inner_corrections.clear();
  for (CorrectionJob& job : jobs) {
    auto& b = static_cast<FallbackComplianceBackend&>(*job.backend);  // the key is this type's
    job.begun = false;
    if (!b.fell_back()) m_inner_corrections.push_back({b.m_primary.get(), job.lambda, job.object});
  }
  try {
    begin_corrections(m_inner_corrections);
  } catch (const Error& e) {
    fail_over_all(jobs, e);
    return;
  }
  for (const CorrectionJob& inner : m_inner_corrections)  // in their batch's order: matched by primary
    for (CorrectionJob& job : jobs)
      if (static_cast<FallbackComplianceBackend&>(*job.backend).m_primary.get() == inner.backend) job.begun = inner.begun;
}

bool FallbackComplianceBackend::finish_correction(VectorX& dx) {
  return primary_correction([&](ComplianceBackend& primary) { return primary.finish_correction(dx); });
}

}  // namespace isoneedle
