// The Vulkan compliance backend: one object's state (its plans, buffers, submission and
// statistics) and the batched call. The rooms it uses: compliance_kernels (pipelines, one set per
// context), compliance_buffers (the object's device arrays), compliance_recorder (one job's
// commands into a given command buffer) and VulkanContext::Impl::submit_and_wait.
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <exception>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "compliance_buffers.hpp"
#include "compliance_kernels.hpp"
#include "compliance_recorder.hpp"
#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/compliance_plan.hpp"
#include "isoneedle/core/error.hpp"
#include "vulkan_context_impl.hpp"
#include "vulkan_raii.hpp"

namespace isoneedle::gpu {

constexpr double k_nan = std::numeric_limits<double>::quiet_NaN();

struct VulkanComplianceBackend::Impl {
  Impl(VulkanContext::Impl& context, const VulkanBackendOptions& options);

  VulkanContext::Impl* ctx = nullptr;
  VkDevice device = VK_NULL_HANDLE;
  std::shared_ptr<const detail::CompliancePipelines> kernels;  // the context's, for this shape
  detail::KernelShape shape;
  detail::ComplianceBuffers buffers;
  /// A command buffer with its fence. A batch (compute_all()) records into its first backend's and
  /// every backend of it holds that one as `pending` until the fence is waited.
  struct Submission {
    detail::UniqueCommandPool pool;
    detail::UniqueCommandBuffer cb;
    detail::UniqueFence fence;
  };
  std::shared_ptr<Submission> own;
  std::shared_ptr<Submission> pending;  // a submission using this backend's buffers, not yet waited
  bool timestamps = false;
  detail::UniqueQueryPool queries, level_queries;
  std::uint32_t level_query_count = 0;

  SolveColumnOrder column_order = SolveColumnOrder::tree;
  bool time_levels = false;                 // a timestamp after every solve level (level_queries)
  std::size_t correction_min_nonzeros = 0;  // VulkanBackendOptions::correction_min_factor_nonzeros
  std::size_t factor_nonzeros = 0;          // nnz(L) of the held factor
  bool q_stale = false;  // new factor values: the partitioned-inverse pass runs before the next solve
  bool has_factor = false;
  std::uint64_t pattern_epoch = 0, values_epoch = 0;  // of the held factor (0: unknown)
  bool ldlt = false;
  int n = 0;
  // The plans (core/compliance_plan.hpp): of the held factor's pattern and of the last rows'.
  FactorPlan plan;
  RowPlan rows;
  RowPlanOptions row_options() const {
    return {.column_order = column_order, .task_columns = shape.task_columns, .task_rows = shape.task_rows, .schedule = true,
            .elimination_order = false};
  }
  bool x_valid = false;  // X of the held factor and the last H: correction() may use it
  bool lost = false;
  // The job of a batch between prepare() and finish(): its sizes, and pair 0's wait while the
  // solve_wait test hook has replaced it.
  std::uint32_t job_m = 0, job_columns = 0;
  bool job_one_dispatch = false;
  std::uint32_t* stuck_slot = nullptr;
  std::uint32_t stuck_kept = 0;
  InjectedFault fault = InjectedFault::none;
  // Statistics (stats()).
  bool prefetched = false;  // the last compute()'s solve loaded Q before its waits
  std::size_t dataflow_fallbacks = 0, pattern_analyses = 0;
  double last_total_ms = k_nan, last_solve_ms = k_nan, last_upload_ms = k_nan, last_correction_ms = k_nan;
  double last_analysis_ms = 0.0;
  std::vector<double> level_ms;
  std::vector<Impl*> batch;  // compute_all()'s members and jobs (kept: no allocation per step)
  std::vector<ComplianceJob*> batch_jobs;

  [[noreturn]] void fail_wait(VkResult r, const char* what) {
    if (r == VK_ERROR_DEVICE_LOST) lost = true;
    const double ms = static_cast<double>(ctx->fence_timeout.count()) * 1e-6;
    throw VulkanError("vkWaitForFences", r,
                      r == VK_TIMEOUT ? std::string(what) + ": fence deadline of " + std::to_string(ms) + " ms passed"
                                      : std::string(what));
  }
  /// Waits for a submission left running (by an earlier timeout, or a correction begun and not
  /// finished) before touching its buffers.
  void finish_in_flight() {
    if (lost) throw VulkanError("VulkanComplianceBackend", VK_ERROR_DEVICE_LOST, "device was lost earlier");
    correction_begun = false;
    if (!pending) return;
    const VkFence f = pending->fence.get();
    const VkResult r = vkWaitForFences(device, 1, &f, VK_TRUE, ctx->timeout_ns());
    if (r != VK_SUCCESS) fail_wait(r, "previous submission still running");
    pending.reset();
  }

  void analyse_factor_pattern(const SparseFactor& f);
  void analyse_pattern(const SparseMatrix& H, const SparseMatrix& H_O);
  /// A job of compute_all(), in three parts. prepare(): the rows' pattern analysed where new, the
  /// values of H and H_O uploaded, the buffers sized; false where there is nothing to record (m = 0,
  /// W and W_O then empty). record(): its commands into `c`, begun; with one_dispatch (the dataflow
  /// schedule) all levels in one dispatch. finish(), after the submission's fence: the results read
  /// into W and W_O, and, if a task of a one-dispatch solve ran out of polls, the job solved again
  /// alone one dispatch per level (dataflow_fallbacks).
  bool prepare(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O);
  void record(VkCommandBuffer c, bool one_dispatch);
  void finish(MatrixX& W, MatrixX& W_O);
  void read_times();  // the last job's timestamps
  /// Submits the command buffer of `submission` (the commands of the jobs of `members`) and waits
  /// for it; every member holds the submission as pending until then, and is lost with the device.
  void submit(std::span<Impl* const> members, const std::shared_ptr<Submission>& submission, const char* what);
  /// The two halves of submit(): launch() submits and leaves the submission pending in every
  /// member; land() waits for it (the first member's pending) and clears it.
  void launch(std::span<Impl* const> members, const std::shared_ptr<Submission>& submission);
  void land(std::span<Impl* const> members, const char* what);
  /// After a failed launch() or land(): the members' test hook restored, the device marked lost,
  /// and pending cleared where nothing was submitted.
  static void abandon(std::span<Impl* const> members, const VulkanError& e);
  /// The correction (device_correction()) in its two halves: takes(): whether this backend takes
  /// the correction of `lambda`; record_correction(): λ uploaded and the commands recorded into
  /// `c`, begun; launch_corrections(): the corrections of `members` (λ `lambdas[j]` each) recorded
  /// into the first one's command buffer and submitted once; finish_correction(): its submission
  /// landed and dx read.
  bool takes(const VectorX& lambda) const { return x_valid && factor_nonzeros >= correction_min_nonzeros && lambda.size() == rows.m; }
  void record_correction(VkCommandBuffer c, const VectorX& lambda);
  static void launch_corrections(std::span<Impl* const> members, std::span<const VectorX* const> lambdas);
  void finish_correction(VectorX& dx);
  std::vector<const VectorX*> batch_lambdas;  // begin_correction_all()'s (kept: no allocation per step)
  bool correction_begun = false;  // begin_correction() launched, finish_correction() not yet
  /// Timestamps 0..count-1 of `pool` from the last submission; false where the queue has none or not yet.
  bool read_timestamps(VkQueryPool pool, std::uint64_t* t, std::uint32_t count);
  double ticks_ms(std::uint64_t ticks) const;
};

VulkanComplianceBackend::Impl::Impl(VulkanContext::Impl& context, const VulkanBackendOptions& options)
    : ctx(&context),
      device(context.device.get()),
      shape(detail::KernelShape::resolve(context.limits, options, context.info.type == "cpu")),
      // Discrete GPUs: L in VRAM through staging copies (host-visible memory there is either a small
      // BAR window or system memory read over PCIe on every use). Others: mapped memory is local.
      buffers(context.physical, context.device.get(),
              options.staging == StagingMode::always || (options.staging == StagingMode::automatic && context.info.type == "discrete")),
      column_order(options.column_order),
      time_levels(options.time_levels),
      correction_min_nonzeros(options.correction_min_factor_nonzeros) {
  kernels = detail::context_pipelines(context, shape);
  own = std::make_shared<Submission>();
  own->pool = detail::make_command_pool(device, context.queue_family);
  own->cb = detail::make_command_buffer(device, own->pool.get());
  own->fence = detail::make_fence(device);
  timestamps = context.timestamp_valid_bits > 0 && context.limits.timestampPeriod > 0.0f;
  if (timestamps) queries = detail::make_timestamp_query_pool(device, detail::k_query_count);
}

VulkanComplianceBackend::VulkanComplianceBackend(const ContextOptions& context_options, const VulkanBackendOptions& options)
    : VulkanComplianceBackend(std::make_shared<VulkanContext>(context_options), options) {}

VulkanComplianceBackend::VulkanComplianceBackend(std::shared_ptr<VulkanContext> context, const VulkanBackendOptions& options)
    : m_context(std::move(context)) {
  ISONEEDLE_ASSERT(m_context != nullptr, "VulkanComplianceBackend needs a context");
  m_impl = std::make_unique<Impl>(m_context->impl(), options);
}

VulkanComplianceBackend::~VulkanComplianceBackend() {
  if (m_impl && m_impl->pending && !m_impl->lost) {
    const VkFence f = m_impl->pending->fence.get();
    if (vkWaitForFences(m_impl->device, 1, &f, VK_TRUE, m_impl->ctx->timeout_ns()) != VK_SUCCESS)
      vkDeviceWaitIdle(m_impl->device);  // nothing else is safe before freeing buffers in use
  }
}

std::string VulkanComplianceBackend::name() const { return "vulkan (" + m_context->device_info().name + ")"; }

/// A new factor pattern: its plan (panels, their parents and updates, the partitioned-inverse
/// table and the correction's level schedule; docs/gpu.md "The algorithm") and its device arrays.
void VulkanComplianceBackend::Impl::analyse_factor_pattern(const SparseFactor& f) {
  plan = FactorPlan(f, shape.panel_cap, shape.backward_workgroup / shape.backward_lanes);
  buffers.upload(buffers.backward_blocks, plan.backward_blocks);
  buffers.upload(buffers.perm, plan.perm);
  buffers.upload(buffers.q_table, plan.inverse_runs);
  buffers.ensure(buffers.q, sizeof(double) * f.values.size(), detail::BufferMemory::device);
  n = f.n;
  rows.invalidate();  // reaches and levels depend on the factor pattern
}

void VulkanComplianceBackend::set_factor(const SparseFactor& f) {
  Impl& s = *m_impl;
  detail::ComplianceBuffers& b = s.buffers;
  s.finish_in_flight();
  const int n = f.n;
  const std::size_t nnz = f.values.size();
  if (n <= 0) throw InputError("SparseFactor", "n = " + std::to_string(n) + ", expected > 0");
  s.factor_nonzeros = nnz;
  if (f.values.size() != f.row_index.size() || f.col_ptr.size() != static_cast<std::size_t>(n) + 1 ||
      (!f.diagonal.empty() && f.diagonal.size() != static_cast<std::size_t>(n)))
    validate_factor_pattern(f);  // names what is wrong

  // The factor held: nothing to upload (a resident factor, e.g. a step of an asynchronous factor
  // update that found no new factor).
  if (s.has_factor && f.values_epoch != 0 && f.values_epoch == s.values_epoch && f.pattern_epoch == s.pattern_epoch) return;
  const bool same = s.has_factor && s.n == n &&
                    (f.pattern_epoch != 0 && f.pattern_epoch == s.pattern_epoch ? true : s.plan.has_pattern_of(f));
  if (!same) {
    s.analyse_factor_pattern(f);
    std::memcpy(b.ensure_factor(b.col_ptr, b.col_ptr_stage, sizeof(std::uint32_t) * (n + 1)), f.col_ptr.data(),
                sizeof(std::uint32_t) * (n + 1));
    std::memcpy(b.ensure_factor(b.row_index, b.row_index_stage, sizeof(std::uint32_t) * nnz), f.row_index.data(),
                sizeof(std::uint32_t) * nnz);
    b.pattern_dirty = b.staging;
  }
  std::memcpy(b.ensure_factor(b.values, b.values_stage, sizeof(double) * nnz), f.values.data(), sizeof(double) * nnz);
  s.ldlt = f.is_ldlt();
  double* d = static_cast<double*>(b.ensure_factor(b.diagonal, b.diagonal_stage, sizeof(double) * n));
  b.values_dirty = b.staging;
  s.q_stale = true;
  s.x_valid = false;
  if (s.ldlt)
    std::memcpy(d, f.diagonal.data(), sizeof(double) * n);
  else
    std::fill(d, d + n, 1.0);  // LLᵀ: D = I
  s.pattern_epoch = f.pattern_epoch;
  s.values_epoch = f.values_epoch;
  s.has_factor = true;
}

void VulkanComplianceBackend::Impl::analyse_pattern(const SparseMatrix& H, const SparseMatrix& H_O) {
  rows.build(plan, H, H_O, row_options());
  detail::ComplianceBuffers& b = buffers;
  b.upload(b.h_ptr, rows.h_ptr);
  b.upload(b.h_index, rows.h_index);
  b.upload(b.reach_ptr, rows.reach_ptr);
  b.upload(b.reach, rows.reach);
  b.upload(b.active_rows, rows.active_rows);
  b.upload(b.pairs, rows.pairs);
  b.upload(b.tasks, rows.tasks);
  b.upload(b.sync, rows.sync);
  b.ensure(b.counters, sizeof(std::uint32_t) * (rows.key_count + 1), detail::BufferMemory::device);
  b.ensure(b.wait_status, sizeof(std::uint32_t), detail::BufferMemory::readback);
  ++pattern_analyses;
}

bool VulkanComplianceBackend::Impl::prepare(const SparseMatrix& H_in, const SparseMatrix& H_O_in, MatrixX& W, MatrixX& W_O) {
  ISONEEDLE_ASSERT(has_factor, "VulkanComplianceBackend::compute() before set_factor()");
  ISONEEDLE_ASSERT(H_in.cols() == n, "H must have n columns");
  ISONEEDLE_ASSERT(H_O_in.rows() == 0 || H_O_in.cols() == n, "H_O must have n columns");
  finish_in_flight();
  const Index m = H_in.rows(), k = H_O_in.rows();
  W.resize(m, m);
  W_O.resize(k, m);
  last_total_ms = last_solve_ms = last_upload_ms = k_nan;
  level_ms.clear();
  x_valid = false;
  if (m == 0) return false;

  // Compressed storage is what the pattern cache compares; copy only if the caller's is not.
  SparseMatrix H_copy, H_O_copy;
  const SparseMatrix* Hp = &H_in;
  const SparseMatrix* Op = &H_O_in;
  if (!H_in.isCompressed()) {
    H_copy = H_in;
    H_copy.makeCompressed();
    Hp = &H_copy;
  }
  if (!H_O_in.isCompressed() || (k == 0 && H_O_in.cols() != n)) {
    H_O_copy = k == 0 ? SparseMatrix(0, n) : H_O_in;
    H_O_copy.makeCompressed();
    Op = &H_O_copy;
  }
  const SparseMatrix& H = *Hp;
  const SparseMatrix& H_O = *Op;
  const std::uint64_t cols = static_cast<std::uint64_t>(m + k);
  if (cols * static_cast<std::uint64_t>(n) >= (1ull << 32))
    throw InputError("VulkanComplianceBackend",
                     "n*(m+k) = " + std::to_string(cols * n) + " exceeds the 32-bit index range of the shaders");

  last_analysis_ms = 0.0;
  if (!rows.built_for(H, H_O, row_options())) {
    const auto t0 = std::chrono::steady_clock::now();
    analyse_pattern(H, H_O);
    last_analysis_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }

  detail::ComplianceBuffers& b = buffers;
  const std::size_t nnz_h = static_cast<std::size_t>(H.nonZeros());
  const std::size_t nnz_o = static_cast<std::size_t>(H_O.nonZeros());
  b.ensure(b.h_value, sizeof(double) * (nnz_h + nnz_o));
  double* hv = b.h_value.data<double>();
  for (std::size_t p = 0; p < nnz_h; ++p) hv[rows.value_slot[p]] = H.valuePtr()[p];
  for (std::size_t p = 0; p < nnz_o; ++p) hv[rows.value_slot[nnz_h + p]] = H_O.valuePtr()[p];
  b.ensure(b.x, sizeof(double) * cols * static_cast<std::size_t>(n), detail::BufferMemory::device);
  b.ensure(b.y, sizeof(double) * cols * static_cast<std::size_t>(n), detail::BufferMemory::device);
  b.ensure(b.result, sizeof(double) * cols * static_cast<std::size_t>(m), detail::BufferMemory::readback);
  job_m = static_cast<std::uint32_t>(m);
  job_columns = static_cast<std::uint32_t>(cols);
  return true;
}

void VulkanComplianceBackend::Impl::record(VkCommandBuffer c, bool one_dispatch) {
  const std::uint32_t max_groups = std::min(ctx->limits.maxComputeWorkGroupCount[0], ctx->limits.maxComputeWorkGroupCount[1]);
  if (job_columns > max_groups)
    throw InputError("VulkanComplianceBackend", "m+k = " + std::to_string(job_columns) +
                                                    " exceeds maxComputeWorkGroupCount = " + std::to_string(max_groups));
  job_one_dispatch = one_dispatch;
  prefetched = job_columns <= shape.prefetch_columns;
  detail::JobRecording job{.n = static_cast<std::uint32_t>(n), .m = job_m, .columns = job_columns,
                           .factor_nonzeros = factor_nonzeros, .copy_pattern = buffers.pattern_dirty,
                           .copy_values = buffers.values_dirty, .refresh_q = q_stale, .ldlt = ldlt,
                           .q_runs = static_cast<std::uint32_t>(plan.inverse_runs.size() / 4), .one_dispatch = one_dispatch,
                           .dataflow = shape.dataflow, .prefetched = prefetched};
  if (timestamps) job.queries = queries.get();
  const auto levels = static_cast<std::uint32_t>(rows.level_begin.size() - 1);
  if (timestamps && time_levels && !one_dispatch) {
    if (level_query_count < levels + 1) {
      level_queries = detail::make_timestamp_query_pool(device, levels + 1);
      level_query_count = levels + 1;
    }
    job.level_queries = level_queries.get();
  }
  // The test hook: pair 0 (of a task of level 0) waits for a count that never comes, and may poll
  // only once; its wait is put back once the submission has run (or thrown: submit()).
  if (one_dispatch && fault == InjectedFault::solve_wait && rows.level_begin.back() > 0) {
    stuck_slot = static_cast<std::uint32_t*>(buffers.pairs.mapped()) + 7;  // pair 0's wait value
    stuck_kept = std::exchange(*stuck_slot, std::numeric_limits<std::uint32_t>::max());
    job.polls = 1;
  }
  detail::record_compliance(c, ctx->limits, *kernels, buffers, rows, job);
}

void VulkanComplianceBackend::Impl::submit(std::span<Impl* const> members, const std::shared_ptr<Submission>& submission,
                                           const char* what) {
  launch(members, submission);
  land(members, what);
}

void VulkanComplianceBackend::Impl::launch(std::span<Impl* const> members, const std::shared_ptr<Submission>& submission) {
  for (Impl* member : members) member->pending = submission;
  try {
    ctx->submit(submission->cb.get(), submission->fence.get());
  } catch (const VulkanError& e) {
    abandon(members, e);
    throw;
  }
}

void VulkanComplianceBackend::Impl::land(std::span<Impl* const> members, const char* what) {
  try {
    ctx->wait(members.front()->pending->fence.get(), what);
  } catch (const VulkanError& e) {
    abandon(members, e);
    throw;
  }
  for (Impl* member : members) member->pending.reset();
}

void VulkanComplianceBackend::Impl::abandon(std::span<Impl* const> members, const VulkanError& e) {
  for (Impl* member : members) {
    if (member->stuck_slot != nullptr) *std::exchange(member->stuck_slot, nullptr) = member->stuck_kept;
    if (e.device_lost()) member->lost = true;
    if (e.call() != "vkWaitForFences") member->pending.reset();  // not submitted: nothing runs
  }
}

void VulkanComplianceBackend::Impl::finish(MatrixX& W, MatrixX& W_O) {
  if (stuck_slot != nullptr) *std::exchange(stuck_slot, nullptr) = stuck_kept;
  buffers.pattern_dirty = buffers.values_dirty = q_stale = false;  // the copies and the partitioned inverse have run
  const InjectedFault injected = fault;
  fault = InjectedFault::none;
  if (injected == InjectedFault::fence_timeout) fail_wait(VK_TIMEOUT, "injected fence timeout (test hook)");
  if (injected == InjectedFault::device_lost) fail_wait(VK_ERROR_DEVICE_LOST, "injected device loss (test hook)");
  if (job_one_dispatch && *static_cast<const std::uint32_t*>(buffers.wait_status.mapped()) > 0) {
    // A task went on without what it reads: solve again one dispatch per level, where every wait
    // is met at its first read (the same result; the times are the second solve's).
    ++dataflow_fallbacks;
    VkCommandBuffer c = own->cb.get();
    detail::begin_commands(c);
    record(c, false);
    Impl* self = this;
    submit(std::span<Impl* const>(&self, 1), own, "W/W_O assembly");
    finish(W, W_O);
    return;
  }
  read_times();
  x_valid = true;
  const std::size_t cols = job_columns;
  const Index m = job_m, k = static_cast<Index>(cols) - m;
  const double* out = buffers.result.data<double>();
  const std::uint32_t* col = rows.column_of_row.data();
  for (Index c = 0; c < m; ++c) {
    const double* w = out + cols * col[c];
    for (Index r = 0; r < m; ++r) W(r, c) = w[col[r]];
    for (Index r = 0; r < k; ++r) W_O(r, c) = w[col[m + r]];
  }
}

void VulkanComplianceBackend::Impl::read_times() {
  last_total_ms = last_solve_ms = last_upload_ms = k_nan;
  std::uint64_t t[detail::k_query_count] = {};
  if (read_timestamps(queries.get(), t, detail::k_query_count)) {
    last_upload_ms = ticks_ms(t[1] - t[0]);
    last_solve_ms = ticks_ms(t[2] - t[1]);
    last_total_ms = ticks_ms(t[3] - t[0]);
  }
  level_ms.clear();
  const auto levels = static_cast<std::uint32_t>(rows.level_begin.size() - 1);
  if (timestamps && time_levels && !job_one_dispatch) {
    std::vector<std::uint64_t> lt(levels + 1);
    if (read_timestamps(level_queries.get(), lt.data(), levels + 1))
      for (std::uint32_t h = 0; h < levels; ++h) level_ms.push_back(ticks_ms(lt[h + 1] - lt[h]));
  }
}

bool VulkanComplianceBackend::Impl::read_timestamps(VkQueryPool pool, std::uint64_t* t, std::uint32_t count) {
  if (!timestamps) return false;
  const VkResult qr = vkGetQueryPoolResults(device, pool, 0, count, sizeof(std::uint64_t) * count, t, sizeof(std::uint64_t),
                                            VK_QUERY_RESULT_64_BIT);
  if (qr == VK_NOT_READY) return false;  // no time for this call (NaN); the results themselves are complete
  detail::check(qr, "vkGetQueryPoolResults");
  return true;
}

double VulkanComplianceBackend::Impl::ticks_ms(std::uint64_t ticks) const {
  const std::uint32_t bits = ctx->timestamp_valid_bits;
  const std::uint64_t mask = bits >= 64 ? ~0ull : ((1ull << bits) - 1);
  return static_cast<double>(ticks & mask) * static_cast<double>(ctx->limits.timestampPeriod) * 1e-6;
}

void VulkanComplianceBackend::compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) {
  ComplianceJob job{this, &H, &H_O, &W, &W_O};
  compute_all(std::span<ComplianceJob>(&job, 1));
}

const void* VulkanComplianceBackend::batch_key() const { return m_impl->ctx; }

void VulkanComplianceBackend::compute_all(std::span<ComplianceJob> jobs) {
  begin_compute_all(jobs);
  finish_compute_all(jobs);
}

bool VulkanComplianceBackend::begin_compute_all(std::span<ComplianceJob> jobs) {
  // Kompute's record-then-evaluate: every job's commands into one command buffer, one submission,
  // one fence (the first recorded job's); finish_compute_all() waits and each job reads its results.
  std::vector<Impl*>& members = m_impl->batch;
  std::vector<ComplianceJob*>& recorded = m_impl->batch_jobs;
  members.clear();
  recorded.clear();
  for (ComplianceJob& job : jobs) {
    Impl& s = *static_cast<VulkanComplianceBackend&>(*job.backend).m_impl;  // the key is this context's
    ISONEEDLE_ASSERT(s.ctx == m_impl->ctx, "VulkanComplianceBackend::compute_all: a job on another device");
    ISONEEDLE_ASSERT(std::find(members.begin(), members.end(), &s) == members.end(),
                     "VulkanComplianceBackend::compute_all: two jobs on one backend");
    if (!s.prepare(*job.H, *job.H_O, *job.W, *job.W_O)) continue;
    members.push_back(&s);
    recorded.push_back(&job);
  }
  if (members.empty()) return true;
  const std::shared_ptr<Impl::Submission> submission = members.front()->own;
  VkCommandBuffer c = submission->cb.get();
  detail::begin_commands(c);
  for (Impl* s : members) s->record(c, s->shape.dataflow);
  members.front()->launch(members, submission);
  return true;
}

void VulkanComplianceBackend::finish_compute_all(std::span<ComplianceJob> /*jobs*/) {
  std::vector<Impl*>& members = m_impl->batch;
  std::vector<ComplianceJob*>& recorded = m_impl->batch_jobs;
  if (members.empty()) return;
  members.front()->land(members, "W/W_O assembly");
  // Every job is finished (its test hooks reset, its results read) before the first failure is thrown.
  std::exception_ptr failure;
  for (std::size_t j = 0; j < members.size(); ++j) {
    try {
      members[j]->finish(*recorded[j]->W, *recorded[j]->W_O);
    } catch (const Error&) {
      if (!failure) failure = std::current_exception();
    }
  }
  members.clear();  // finished: a second finish_compute_all() has nothing to read
  if (failure) std::rethrow_exception(failure);
}

bool VulkanComplianceBackend::begin_correction(const VectorX& lambda) {
  CorrectionJob job{this, &lambda};
  begin_correction_all(std::span<CorrectionJob>(&job, 1));
  return job.begun;
}

void VulkanComplianceBackend::begin_correction_all(std::span<CorrectionJob> jobs) {
  std::vector<Impl*>& members = m_impl->batch;
  std::vector<const VectorX*>& lambdas = m_impl->batch_lambdas;
  members.clear();
  lambdas.clear();
  for (CorrectionJob& job : jobs) {
    Impl& s = *static_cast<VulkanComplianceBackend&>(*job.backend).m_impl;  // the key is this context's
    ISONEEDLE_ASSERT(s.ctx == m_impl->ctx, "VulkanComplianceBackend::begin_correction_all: a job on another device");
    job.begun = s.takes(*job.lambda);
    if (!job.begun) continue;
    members.push_back(&s);
    lambdas.push_back(job.lambda);
  }
  if (!members.empty()) Impl::launch_corrections(members, lambdas);
}

bool VulkanComplianceBackend::finish_correction(VectorX& dx) {
  m_impl->finish_correction(dx);
  return true;
}

void VulkanComplianceBackend::device_correction(const VectorX& lambda, VectorX& dx) {
  Impl& s = *m_impl;
  ISONEEDLE_ASSERT(s.x_valid, "VulkanComplianceBackend::device_correction() needs a compute() with rows on the held factor");
  ISONEEDLE_ASSERT(lambda.size() == s.rows.m, "lambda must have one entry per row of the last compute()'s H");
  Impl* self = &s;
  const VectorX* l = &lambda;
  Impl::launch_corrections(std::span<Impl* const>(&self, 1), std::span<const VectorX* const>(&l, 1));
  s.finish_correction(dx);
}

void VulkanComplianceBackend::Impl::launch_corrections(std::span<Impl* const> members, std::span<const VectorX* const> lambdas) {
  for (Impl* s : members) s->finish_in_flight();  // before their buffers are written
  const std::shared_ptr<Submission> submission = members.front()->own;
  VkCommandBuffer c = submission->cb.get();
  detail::begin_commands(c);
  for (std::size_t j = 0; j < members.size(); ++j) members[j]->record_correction(c, *lambdas[j]);
  members.front()->launch(members, submission);
  for (Impl* s : members) s->correction_begun = true;
}

void VulkanComplianceBackend::Impl::record_correction(VkCommandBuffer c, const VectorX& lambda) {
  detail::ComplianceBuffers& b = buffers;
  last_correction_ms = k_nan;
  const auto dofs = static_cast<std::uint32_t>(n);
  const auto m = static_cast<std::uint32_t>(rows.m);
  b.ensure(b.lambda, sizeof(double) * m);
  double* l = b.lambda.data<double>();
  for (std::uint32_t r = 0; r < m; ++r) l[rows.column_of_row[r]] = lambda[r];  // λ in the columns' order
  b.ensure(b.z, sizeof(double) * dofs, detail::BufferMemory::device);
  b.ensure(b.w, sizeof(double) * dofs, detail::BufferMemory::device);
  b.ensure(b.dx, sizeof(double) * dofs, detail::BufferMemory::readback);
  detail::record_correction(c, ctx->limits, *kernels, b, plan, static_cast<std::uint32_t>(rows.active_rows.size()), dofs, m,
                            timestamps ? queries.get() : VK_NULL_HANDLE);
}

void VulkanComplianceBackend::Impl::finish_correction(VectorX& dx) {
  ISONEEDLE_ASSERT(correction_begun, "VulkanComplianceBackend::finish_correction() without a begun correction");
  correction_begun = false;
  Impl* self = this;
  land(std::span<Impl* const>(&self, 1), "correction");
  std::uint64_t t[2] = {};
  if (read_timestamps(queries.get(), t, 2)) last_correction_ms = ticks_ms(t[1] - t[0]);
  dx = Eigen::Map<const VectorX>(buffers.dx.data<double>(), n);
}

ComplianceStats VulkanComplianceBackend::stats() const {
  const Impl& s = *m_impl;
  ComplianceStats out;
  out.gpu_time_ms = s.last_total_ms;
  out.solve_time_ms = s.last_solve_ms;
  out.upload_time_ms = s.last_upload_ms;
  out.correction_time_ms = s.last_correction_ms;
  out.level_times_ms = s.level_ms;
  out.analysis_time_ms = s.last_analysis_ms;
  out.schedule = s.rows.stats();
  out.panels = s.plan.panels.size();
  out.staging = s.buffers.staging;
  out.dataflow = s.shape.dataflow;
  out.prefetched = s.prefetched;
  out.task_columns = s.shape.task_columns;
  out.parts = s.shape.solve_parts;
  out.task_rows = s.shape.task_rows;
  out.reduction_columns = s.shape.reduction_columns;
  out.buffer_allocations = s.buffers.allocations;
  out.device_bytes = s.buffers.device_bytes();
  out.pattern_analyses = s.pattern_analyses;
  out.dataflow_fallbacks = s.dataflow_fallbacks;
  return out;
}

void VulkanComplianceBackend::inject_fault_for_test(InjectedFault fault) { m_impl->fault = fault; }

}  // namespace isoneedle::gpu
