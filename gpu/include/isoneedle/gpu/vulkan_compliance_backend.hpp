#pragma once
/// The Vulkan compute backend for W = H A⁻¹ Hᵀ and W_O = H_O A⁻¹ Hᵀ (docs/design.md §5, docs/gpu.md).
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "isoneedle/core/compliance_backend.hpp"
#include "isoneedle/core/compliance_plan.hpp"
#include "isoneedle/gpu/vulkan_context.hpp"
#include "isoneedle/gpu/vulkan_error.hpp"
#include "isoneedle/gpu/vulkan_tuning.hpp"

namespace isoneedle::gpu {

/// Deterministic fault injection for tests of the failure paths (the CPU fallback decorator lives
/// in host/). The real fence is always waited first, so the device stays consistent.
enum class InjectedFault {
  none,
  fence_timeout,  ///< the next fence wait reports VK_TIMEOUT
  device_lost,    ///< the next fence wait reports VK_ERROR_DEVICE_LOST; the backend stays lost
  solve_wait,     ///< with the dataflow schedule: in the next compute() one task waits for a count that never
                  ///< comes, polls once and gives up, so the solve runs again one dispatch per level
};

/// The statistics of a VulkanComplianceBackend (VulkanComplianceBackend::stats()).
struct ComplianceStats {
  // GPU times of the last compute() and correction() (ms, from the queue's timestamps; NaN where
  // it has none or nothing ran) and host time of the last compute()'s pattern analysis.
  double gpu_time_ms = 0;         ///< compute(): first to last timestamp
  double solve_time_ms = 0;       ///< the solve's dispatches alone
  double upload_time_ms = 0;      ///< the staging copies of L and the partitioned inverse of a new factor (~0 when L was resident)
  double correction_time_ms = 0;  ///< correction()
  /// With VulkanBackendOptions::time_levels: per level of the last solve, from the end of the
  /// previous level (the first: from the end of the scatter) to the end of this one, so the
  /// dispatch gaps count (empty without timestamps or the option).
  std::vector<double> level_times_ms;
  /// Host time (steady_clock) of the last compute()'s analysis of a new pattern of its rows (the
  /// compliance plan's RowPlan; 0 when the pattern was the last one's). Paid every step whose rows move.
  double analysis_time_ms = 0;
  /// The last pattern's schedule: active panels, levels (one dispatch each with the levels
  /// schedule), tasks, bytes moved and critical paths (docs/gpu.md "Measured effect of each step").
  RowPlanStats schedule;
  std::size_t panels = 0;  ///< panels of the factor (supernode slices of at most solve_workgroup_size columns)
  // The tuning in effect (VulkanBackendOptions after clamping to the device).
  bool staging = false;                 ///< L in device-only memory, filled through staging copies
  bool dataflow = false;                ///< the solve in one dispatch (SolveSchedule resolved)
  bool prefetched = false;              ///< the last solve loaded Q before its waits (solve_prefetch_columns)
  std::uint32_t task_columns = 0;       ///< columns per solve task
  std::uint32_t parts = 0;              ///< invocations per row of a solve task
  std::uint32_t task_rows = 0;          ///< rows per solve task
  /// Columns whose sums of the other parts go through shared memory per round of the solve's
  /// reduction: all of a task's columns where they fit beside its y, else fewer per round.
  std::uint32_t reduction_columns = 0;
  // Counters since construction.
  std::size_t buffer_allocations = 0;  ///< device buffer allocations (none when sizes are unchanged)
  std::size_t device_bytes = 0;        ///< bytes allocated on the device now
  std::size_t pattern_analyses = 0;    ///< analyses of a new pattern of the rows
  /// compute() calls whose one-dispatch solve had a task run out of polls (a bounded wait:
  /// docs/gpu.md "One dispatch for all levels") and that solved again one dispatch per level: the
  /// same W, the time of two solves. Expected 0 on a GPU; llvmpipe meets it now and then.
  std::size_t dataflow_fallbacks = 0;
};

/// ComplianceBackend on a Vulkan device, fp64.
///
/// set_factor() uploads L (CSC, diagonal first), D and the permutation; compute() analyses the
/// pattern of P [Hᵀ H_Oᵀ] (elimination-tree reach of every column, cached while the pattern of H,
/// H_O and the factor stay the same), uploads the values of H and H_O, and records ONE command
/// buffer — the partitioned inverse of a new factor (shaders/compliance_partitioned_inverse.comp),
/// X = L⁻¹ P [Hᵀ H_Oᵀ] level by level over the tree of L's panels (shaders/compliance_scatter.comp,
/// shaders/compliance_forward_solve.comp) and [W; W_O] = [X; X_O]ᵀ D⁻¹ X
/// (shaders/compliance_gram.comp) — submitted with ONE fence waited with the context's deadline.
/// Buffers grow only; equal sizes allocate nothing.
/// Errors: VulkanError (device lost, out of memory, fence timeout); InputError for a factor whose
/// arrays are inconsistent; ContractViolation for size mismatches and compute() before set_factor().
class VulkanComplianceBackend final : public isoneedle::ComplianceBackend {
public:
  /// Creates its own context.
  explicit VulkanComplianceBackend(const ContextOptions& context_options = {},
                                   const VulkanBackendOptions& options = {});
  /// Shares `context` (several objects, one device).
  explicit VulkanComplianceBackend(std::shared_ptr<VulkanContext> context,
                                   const VulkanBackendOptions& options = {});
  ~VulkanComplianceBackend() override;
  VulkanComplianceBackend(const VulkanComplianceBackend&) = delete;
  VulkanComplianceBackend& operator=(const VulkanComplianceBackend&) = delete;

  /// "vulkan (<device name>)".
  std::string name() const override;
  /// `factor`: A = Pᵀ L D Lᵀ P of the object (n by n). Same pattern as before: uploads values only.
  void set_factor(const SparseFactor& factor) override;
  /// `H`: m by n, `H_O`: k by n (k may be 0) → `W` (m by m, m/N), `W_O` (k by m).
  /// W = H A⁻¹ Hᵀ, W_O = H_O A⁻¹ Hᵀ (paper eq. (2), Algorithm 1 lines 3–4).
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override;
  /// The context: the jobs of every Vulkan backend on one device form one batch.
  const void* batch_key() const override;
  /// Every job (each on its own backend of this context, with its own factor and buffers) recorded
  /// into one command buffer and submitted once, with one fence (Kompute's record-then-evaluate
  /// sequence); then each job's W and W_O are read back. The same bits as compute() per job.
  void compute_all(std::span<ComplianceJob> jobs) override;
  /// compute_all()'s two halves: the jobs prepared, recorded and submitted (true); then the fence
  /// waited and each job's W and W_O read.
  bool begin_compute_all(std::span<ComplianceJob> jobs) override;
  void finish_compute_all(std::span<ComplianceJob> jobs) override;

  /// dx = A⁻¹ Hᵀ λ (Algorithm 1 lines 15–17: the correction) with the factor and the H of the
  /// last compute(), from its X left on the device: Pᵀ L⁻ᵀ D⁻¹ X λ, a backward solve level by level
  /// over the tree of L's panels (shaders/compliance_correction_rhs.comp,
  /// shaders/compliance_backward_solve.comp; docs/gpu.md). `lambda`: m (the rows of that H).
  /// ContractViolation without such a compute() since the last set_factor() with a new factor.
  void device_correction(const VectorX& lambda, VectorX& dx);
  /// The step's correction: device_correction() for a factor of at least
  /// VulkanBackendOptions::correction_min_factor_nonzeros nonzeros and a compute() with rows on it;
  /// false (the caller solves on the CPU) otherwise. begin_correction() records and submits it
  /// and returns without waiting; finish_correction() waits for its fence (the context's deadline)
  /// and reads dx (ContractViolation without a begun correction; VulkanError as compute()).
  bool begin_correction(const VectorX& lambda) override;
  bool finish_correction(VectorX& dx) override;
  /// The corrections of every job that its backend takes (as begin_correction() decides) recorded
  /// into one command buffer and submitted once, with one fence; each is finished by its backend's
  /// finish_correction().
  void begin_correction_all(std::span<CorrectionJob> jobs) override;
  /// What the backend did and holds, as one value (counted on request).
  ComplianceStats stats() const;

  VulkanContext& context() { return *m_context; }
  const VulkanContext& context() const { return *m_context; }
  /// Test hook: see InjectedFault. Applies to the next compute() only (device_lost persists).
  void inject_fault_for_test(InjectedFault fault);

  struct Impl;

private:
  std::shared_ptr<VulkanContext> m_context;
  std::unique_ptr<Impl> m_impl;
};

}  // namespace isoneedle::gpu
