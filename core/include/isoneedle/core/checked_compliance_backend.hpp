#pragma once
/// Decorators over the compliance-backend interface: a cross-check of two backends, and a
/// fallback that keeps a simulation going when the primary backend fails.
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "isoneedle/core/compliance_backend.hpp"

namespace isoneedle {

/// Maximum absolute and relative (to the reference's max |entry|) difference of one output.
struct PrecisionReport {
  double max_absolute = 0;
  double max_relative = 0;
  void merge(const PrecisionReport& other);
};

/// Runs `tested` and `reference` on the same input and records how far `tested`'s W and W_O are
/// from the reference (VkFFT-style precision report). The reference's results are returned.
class CheckedComplianceBackend final : public ComplianceBackend {
public:
  CheckedComplianceBackend(std::unique_ptr<ComplianceBackend> tested, std::unique_ptr<ComplianceBackend> reference);
  std::string name() const override;
  void set_factor(const SparseFactor& factor) override;
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override;
  /// The checked backends of a batch: the tested backends' jobs in one compute_compliance() call
  /// (one submission where they are Vulkan backends on one device), then the references'.
  const void* batch_key() const override;
  void compute_all(std::span<ComplianceJob> jobs) override;

  /// Differences of the last compute() call, and the worst over all calls.
  const PrecisionReport& last_W() const { return m_last_W; }
  const PrecisionReport& last_W_O() const { return m_last_W_O; }
  const PrecisionReport& worst_W() const { return m_worst_W; }
  const PrecisionReport& worst_W_O() const { return m_worst_W_O; }

private:
  void record_differences(const MatrixX& W, const MatrixX& W_O);
  std::unique_ptr<ComplianceBackend> m_tested, m_reference;
  MatrixX m_W, m_W_O;
  std::vector<ComplianceJob> m_inner;  ///< compute_all()'s jobs for the wrapped backends (kept: no allocation per step)
  PrecisionReport m_last_W, m_last_W_O, m_worst_W, m_worst_W_O;
};

/// Uses `primary` until it throws an isoneedle::Error (no device, out of memory, device lost, fence
/// timeout), then switches for good to `fallback`, repeating the failed call on it so the step is
/// not lost. `failure()` says why, empty while the primary works.
class FallbackComplianceBackend final : public ComplianceBackend {
public:
  FallbackComplianceBackend(std::unique_ptr<ComplianceBackend> primary, std::unique_ptr<ComplianceBackend> fallback);
  std::string name() const override;
  void set_factor(const SparseFactor& factor) override;
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override;
  /// The primary's, while it works; a failure (in either half) switches to the fallback and
  /// returns false (the caller solves on the CPU; the fallback's X is not the primary's).
  bool begin_correction(const VectorX& lambda) override;
  bool finish_correction(VectorX& dx) override;
  /// The primaries' corrections of a batch begun in one begin_corrections() call; a failure moves
  /// every backend of the batch whose primary was in it to its fallback (their jobs not begun).
  void begin_correction_all(std::span<CorrectionJob> jobs) override;
  /// compute_all() in two halves where every job's primary works and all share one batch (one
  /// device): the primaries' batch begun, then finished; a failure in either half moves the
  /// batch to its fallbacks, which compute the jobs (the same W as compute_all()). False, doing
  /// nothing, otherwise.
  bool begin_compute_all(std::span<ComplianceJob> jobs) override;
  void finish_compute_all(std::span<ComplianceJob> jobs) override;
  /// The fallback backends of a batch: the primaries' jobs in one compute_compliance() call. If it
  /// throws, every backend of the batch whose primary was in it switches to its fallback (they
  /// share the failed device) and computes its job there.
  const void* batch_key() const override;
  void compute_all(std::span<ComplianceJob> jobs) override;
  bool fell_back() const { return !m_failure.empty(); }
  const std::string& failure() const { return m_failure; }

private:
  void fail_over(const std::exception& e);
  std::unique_ptr<ComplianceBackend> m_primary, m_fallback;
  SparseFactor m_factor_copy;
  std::string m_failure;
  std::vector<ComplianceJob> m_inner;  ///< compute_all()'s jobs for the primaries
  std::vector<CorrectionJob> m_inner_corrections;  ///< begin_correction_all()'s, likewise
  bool m_inner_begun = false;  ///< begin_compute_all() left the primaries' batch (m_inner) running
  /// After a failure of the primaries' batch: every backend of `jobs` whose primary was in it
  /// switches to its fallback (given the held factor); fail_over_batch() then computes each job on it.
  template <class Job>
  static void fail_over_all(std::span<Job> jobs, const std::exception& e);
  static void fail_over_batch(std::span<ComplianceJob> jobs, const std::exception& e);
  /// `call(primary)` for a half of the correction while the primary works; a failure switches to
  /// the fallback (given the held factor) and declines (false), as does a fallen-back backend.
  template <class Call>
  bool primary_correction(Call&& call);
};

/// max |a − b| and max |a − b| / max(max |b|, tiny): the precision of `a` against reference `b`.
PrecisionReport compare(const MatrixX& a, const MatrixX& b);

}  // namespace isoneedle
