// The batched compliance call: see compliance_backend.hpp.
#include "isoneedle/core/compliance_backend.hpp"

#include <algorithm>
#include <array>
#include <exception>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {

void ComplianceBackend::compute_all(std::span<ComplianceJob> jobs) {
  for (ComplianceJob& job : jobs) job.backend->compute(*job.H, *job.H_O, *job.W, *job.W_O);
}

void ComplianceBackend::begin_correction_all(std::span<CorrectionJob> jobs) {
  for (CorrectionJob& job : jobs) job.begun = job.backend->begin_correction(*job.lambda);
}

namespace {

/// Calls `alone(job)` for a job whose backend has no batch key and `batch(group)` for the jobs of
/// one key, moved up behind the first of them in their order.
template <class Job, class Alone, class Batch>
void by_batch(std::span<Job> jobs, Alone&& alone, Batch&& batch) {
  for (std::size_t i = 0; i < jobs.size();) {
    const void* key = jobs[i].backend->batch_key();
    std::size_t end = i + 1;
    if (key != nullptr)  // the later jobs of the same batch moved up behind this one, in their order
      for (std::size_t j = end; j < jobs.size(); ++j)
        if (jobs[j].backend->batch_key() == key) {
          std::rotate(jobs.begin() + static_cast<std::ptrdiff_t>(end), jobs.begin() + static_cast<std::ptrdiff_t>(j),
                      jobs.begin() + static_cast<std::ptrdiff_t>(j) + 1);
          ++end;
        }
    if (key == nullptr) alone(jobs[i]);
    else batch(jobs.subspan(i, end - i));
    i = end;
  }
}

}  // namespace

void compute_compliance(std::span<ComplianceJob> jobs) {
  for (const ComplianceJob& job : jobs)
    ISONEEDLE_ASSERT(job.backend && job.H && job.H_O && job.W && job.W_O, "compute_compliance: a job lacks its backend or a matrix");
  // The batches a device computes are submitted first (at most k_most: the others synchronously),
  // then the CPU's jobs and the other batches run while the devices work, then the devices' are
  // read. The first pass leaves the span grouped, so the second meets the same groups in order.
  constexpr std::size_t k_most = 8;
  std::array<std::span<ComplianceJob>, k_most> begun;
  std::size_t count = 0, next = 0;
  // Every begun batch is finished (its buffers stay consistent); the first failure is returned.
  auto finish_begun = [&] {
    std::exception_ptr failure;
    for (std::size_t b = 0; b < count; ++b) try {
        begun[b].front().backend->finish_compute_all(begun[b]);
      } catch (const std::exception&) {
        if (!failure) failure = std::current_exception();
      }
    return failure;
  };
  try {
    by_batch(
        jobs, [](ComplianceJob&) {},
        [&](std::span<ComplianceJob> group) {
          if (count < k_most && group.front().backend->begin_compute_all(group)) begun[count++] = group;
        });
    by_batch(
        jobs, [](ComplianceJob& job) { job.backend->compute(*job.H, *job.H_O, *job.W, *job.W_O); },
        [&](std::span<ComplianceJob> group) {
          if (next < count && group.data() == begun[next].data()) ++next;
          else group.front().backend->compute_all(group);
        });
  } catch (const std::exception&) {
    finish_begun();  // the passes' failure comes first
    throw;
  }
  if (const std::exception_ptr failure = finish_begun()) std::rethrow_exception(failure);
}

void begin_corrections(std::span<CorrectionJob> jobs) {
  for (CorrectionJob& job : jobs) {
    ISONEEDLE_ASSERT(job.backend && job.lambda, "begin_corrections: a job lacks its backend or its lambda");
    job.begun = false;
  }
  by_batch(
      jobs, [](CorrectionJob& job) { job.begun = job.backend->begin_correction(*job.lambda); },
      [](std::span<CorrectionJob> group) { group.front().backend->begin_correction_all(group); });
}

}  // namespace isoneedle
