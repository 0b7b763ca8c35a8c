// The compliance kernels' commands: see compliance_recorder.hpp and docs/gpu.md.
#include "compliance_recorder.hpp"

#include <algorithm>

namespace isoneedle::gpu::detail {
namespace {

/// The staged factor arrays copied to the device-only ones, and Q of a new factor.
void record_factor_inputs(VkCommandBuffer c, const VkPhysicalDeviceLimits& limits, const CompliancePipelines& kernels,
                          const ComplianceBuffers& b, const JobRecording& job) {
  if (job.copy_pattern || job.copy_values) {
    // Staged factor arrays → device-only buffers, then visible to the shaders.
    auto copy = [&](const DeviceBuffer& from, const DeviceBuffer& to, std::size_t bytes) {
      const VkBufferCopy region{0, 0, bytes};
      vkCmdCopyBuffer(c, from.buffer(), to.buffer(), 1, &region);
    };
    if (job.copy_pattern) {
      copy(b.col_ptr_stage, b.col_ptr, sizeof(std::uint32_t) * (std::size_t{job.n} + 1));
      copy(b.row_index_stage, b.row_index, sizeof(std::uint32_t) * job.factor_nonzeros);
    }
    if (job.copy_values) {
      copy(b.values_stage, b.values, sizeof(double) * job.factor_nonzeros);
      copy(b.diagonal_stage, b.diagonal, sizeof(double) * job.n);
    }
    // Reason: the shaders read L, D and col_ptr that the copies just wrote.
    barrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
            VK_ACCESS_SHADER_READ_BIT);
  }
  if (job.refresh_q) {
    // Q = [I; L_BS] L_SS⁻¹ of every panel of the new factor (compliance_partitioned_inverse.comp).
    push_constants(c, kernels.layout(),
                   PartitionedInversePush{b.col_ptr.address(), b.values.address(), b.q.address(), b.q_table.address(), job.q_runs,
                                          job.ldlt ? 1u : 0u});
    vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.partitioned_inverse().get());
    vkCmdDispatch(c, std::min(job.q_runs, limits.maxComputeWorkGroupCount[0]), 1, 1);
    shader_to_shader(c);  // Reason: the solve reads Q
  }
}

/// The levels of the solve (compliance_forward_solve.comp), each reading what the levels below it
/// wrote; a level with more tasks than one dispatch may hold is split.
void record_solve(VkCommandBuffer c, const VkPhysicalDeviceLimits& limits, const CompliancePipelines& kernels,
                  const ComplianceBuffers& b, const RowPlan& rows, const JobRecording& job) {
  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.solve(job.prefetched).get());
  SolvePush spc{b.row_index.address(), b.q.address(), b.tasks.address(), b.pairs.address(), b.y.address(), b.x.address(),
                b.sync.address(), b.counters.address(), job.n, 0, job.polls, rows.key_count};
  const std::uint32_t max_x = limits.maxComputeWorkGroupCount[0];
  const auto levels = static_cast<std::uint32_t>(rows.level_begin.size() - 1);
  const std::uint32_t tasks = rows.level_begin.back();
  if (job.dataflow) {
    // The shader's DATAFLOW takes tasks by ticket: in level order, one dispatch per level or not.
    vkCmdFillBuffer(c, b.counters.buffer(), 0, sizeof(std::uint32_t) * (rows.key_count + 1), 0);
    // Reason: the solve's atomics count from the zeroed counters.
    barrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
            VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_SHADER_WRITE_BIT);
  }
  if (job.one_dispatch) {
    // Every task at once: tasks wait on counters for the ones they read from; several dispatches
    // without a barrier if one cannot hold them all.
    push_constants(c, kernels.layout(), spc);
    for (std::uint32_t t = 0; t < tasks; t += max_x) vkCmdDispatch(c, std::min(tasks - t, max_x), 1, 1);
    shader_to_shader(c);  // Reason: the Gram pass reads X
    return;
  }
  if (job.level_queries != VK_NULL_HANDLE) {
    vkCmdResetQueryPool(c, job.level_queries, 0, levels + 1);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, job.level_queries, 0);
  }
  for (std::uint32_t h = 0; h < levels; ++h) {
    for (std::uint32_t t = rows.level_begin[h]; t < rows.level_begin[h + 1]; t += max_x) {
      spc.task_base = t;
      push_constants(c, kernels.layout(), spc);
      vkCmdDispatch(c, std::min(rows.level_begin[h + 1] - t, max_x), 1, 1);
    }
    shader_to_shader(c);  // Reason: the next level (or the Gram pass) reads this level's Y and X
    if (job.level_queries != VK_NULL_HANDLE) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, job.level_queries, h + 1);
  }
}

}  // namespace

void record_compliance(VkCommandBuffer c, const VkPhysicalDeviceLimits& limits, const CompliancePipelines& kernels,
                       const ComplianceBuffers& b, const RowPlan& rows, const JobRecording& job) {
  if (job.queries != VK_NULL_HANDLE) {
    vkCmdResetQueryPool(c, job.queries, 0, k_query_count);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, job.queries, 0);
  }
  record_factor_inputs(c, limits, kernels, b, job);
  if (job.queries != VK_NULL_HANDLE) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, job.queries, 1);

  // Y = P [Hᵀ H_Oᵀ] and X = 0 on the active rows (compliance_scatter.comp).
  push_constants(c, kernels.layout(),
                 ScatterPush{b.h_ptr.address(), b.h_index.address(), b.h_value.address(), b.active_rows.address(), b.y.address(),
                             b.x.address(), job.n, job.columns, static_cast<std::uint32_t>(rows.active_rows.size())});
  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.scatter().get());
  vkCmdDispatch(c, job.columns, 1, 1);
  shader_to_shader(c);  // Reason: the first level reads Y

  record_solve(c, limits, kernels, b, rows, job);
  if (job.queries != VK_NULL_HANDLE) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, job.queries, 2);

  push_constants(c, kernels.layout(),
                 GramPush{b.reach_ptr.address(), b.reach.address(), b.x.address(), b.diagonal.address(), b.result.address(), job.n,
                          job.m, job.columns});
  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.gram().get());
  vkCmdDispatch(c, job.columns, job.m, 1);
  if (job.queries != VK_NULL_HANDLE) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, job.queries, 3);

  if (job.one_dispatch) {
    // Reason: the count of the solve's waits that ran out goes to the mapped wait_status.
    barrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_PIPELINE_STAGE_TRANSFER_BIT,
            VK_ACCESS_TRANSFER_READ_BIT);
    const VkBufferCopy region{sizeof(std::uint32_t) * rows.key_count, 0, sizeof(std::uint32_t)};
    vkCmdCopyBuffer(c, b.counters.buffer(), b.wait_status.buffer(), 1, &region);
    // Reason: the host reads it after the fence.
    barrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_PIPELINE_STAGE_HOST_BIT, VK_ACCESS_HOST_READ_BIT);
  }
  shader_to_host(c);  // Reason: the host reads W and W_O through the mapped result buffer
}

void record_correction(VkCommandBuffer c, const VkPhysicalDeviceLimits& limits, const CompliancePipelines& kernels,
                       const ComplianceBuffers& b, const FactorPlan& plan, std::uint32_t active_rows, std::uint32_t n,
                       std::uint32_t m, VkQueryPool queries) {
  if (queries != VK_NULL_HANDLE) {
    vkCmdResetQueryPool(c, queries, 0, 2);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, queries, 0);
  }
  // z = 0, then D⁻¹ X λ on the active rows (X is zero elsewhere).
  vkCmdFillBuffer(c, b.z.buffer(), 0, VK_WHOLE_SIZE, 0);
  // Reason: the right-hand side pass writes into the zeroed z, which the backward solve reads.
  barrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
          VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_SHADER_WRITE_BIT);
  if (active_rows > 0) {
    push_constants(c, kernels.layout(),
                   CorrectionRhsPush{b.active_rows.address(), b.x.address(), b.diagonal.address(), b.lambda.address(), b.z.address(), n,
                                     m, active_rows});
    vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.correction_rhs().get());
    const std::uint32_t wg = kernels.correction_rhs().workgroup_size();
    vkCmdDispatch(c, (active_rows + wg - 1) / wg, 1, 1);
  }
  shader_to_shader(c);  // Reason: the backward solve reads z
  // Lᵀ w = z level by level from the root; dx = Pᵀ w.
  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, kernels.backward_solve().get());
  BackwardSolvePush bpc{b.col_ptr.address(), b.row_index.address(), b.q.address(), b.backward_blocks.address(),
                        b.perm.address(), b.z.address(), b.w.address(), b.dx.address(), 0};
  const std::uint32_t max_x = limits.maxComputeWorkGroupCount[0];
  const std::vector<std::uint32_t>& level = plan.backward_level_begin;
  for (std::size_t h = 0; h + 1 < level.size(); ++h) {
    for (std::uint32_t k = level[h]; k < level[h + 1]; k += max_x) {
      bpc.block_base = k;
      push_constants(c, kernels.layout(), bpc);
      vkCmdDispatch(c, std::min(level[h + 1] - k, max_x), 1, 1);
    }
    shader_to_shader(c);  // Reason: the next level reads this level's w
  }
  if (queries != VK_NULL_HANDLE) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, queries, 1);
  shader_to_host(c);  // Reason: the host reads dx through the mapped buffer after the fence
}

}  // namespace isoneedle::gpu::detail
