#pragma once
// Private to isoneedle::gpu: the compliance kernels — their push constants, the command helpers
// every recording uses, the sizes they are specialized for, and their pipelines, one set per
// context and shape (docs/gpu.md "The algorithm").
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>

#include "isoneedle/gpu/vulkan_tuning.hpp"
#include "vulkan_context_impl.hpp"
#include "vulkan_raii.hpp"

namespace isoneedle::gpu::detail {

// Push constants of each shader (std430, mirrored field by field; buffer device addresses first).
// Every push writes the pipeline layout's whole 128-byte range (push_constants()).

/// shaders/compliance_partitioned_inverse.comp
struct PartitionedInversePush {
  VkDeviceAddress col_ptr, values, q, table;
  std::uint32_t count, is_ldlt;
};
/// shaders/compliance_scatter.comp
struct ScatterPush {
  VkDeviceAddress h_ptr, h_index, h_value, active_rows, y, x;
  std::uint32_t n, num_columns, active_row_count;
};
/// shaders/compliance_forward_solve.comp
struct SolvePush {
  VkDeviceAddress row_index, q, tasks, pairs, y, x, sync, counters;
  std::uint32_t n, task_base, polls, gave_up;
};
/// shaders/compliance_gram.comp
struct GramPush {
  VkDeviceAddress reach_ptr, reach, x, diagonal, result;
  std::uint32_t n, m, num_columns;
};
/// shaders/compliance_correction_rhs.comp
struct CorrectionRhsPush {
  VkDeviceAddress active_rows, x, diagonal, lambda, z;
  std::uint32_t n, m, active_row_count;
};
/// shaders/compliance_backward_solve.comp
struct BackwardSolvePush {
  VkDeviceAddress col_ptr, row_index, q, blocks, perm, z, w, dx;
  std::uint32_t block_base;
};
constexpr std::uint32_t k_push_bytes = 128;  // the layout's range: the minimum of maxPushConstantsSize
static_assert(sizeof(PartitionedInversePush) <= k_push_bytes && sizeof(ScatterPush) <= k_push_bytes &&
              sizeof(SolvePush) <= k_push_bytes && sizeof(GramPush) <= k_push_bytes &&
              sizeof(CorrectionRhsPush) <= k_push_bytes && sizeof(BackwardSolvePush) <= k_push_bytes);

template <class T>
void push_constants(VkCommandBuffer c, VkPipelineLayout layout, const T& value) {
  std::uint8_t bytes[k_push_bytes] = {};
  std::memcpy(bytes, &value, sizeof(T));
  vkCmdPushConstants(c, layout, VK_SHADER_STAGE_COMPUTE_BIT, 0, k_push_bytes, bytes);
}

/// `c` reset and begun for one submission.
inline void begin_commands(VkCommandBuffer c) {
  detail::check(vkResetCommandBuffer(c, 0), "vkResetCommandBuffer");
  VkCommandBufferBeginInfo begin{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
  begin.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
  detail::check(vkBeginCommandBuffer(c, &begin), "vkBeginCommandBuffer");
}

/// A memory barrier from the stages/accesses before to those after (every pass reads what the one
/// before it wrote; the host reads the results after the fence).
inline void barrier(VkCommandBuffer c, VkPipelineStageFlags from_stage, VkAccessFlags from, VkPipelineStageFlags to_stage,
             VkAccessFlags to) {
  VkMemoryBarrier b{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
  b.srcAccessMask = from;
  b.dstAccessMask = to;
  vkCmdPipelineBarrier(c, from_stage, to_stage, 0, 1, &b, 0, nullptr, 0, nullptr);
}
inline void shader_to_shader(VkCommandBuffer c) {
  barrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
          VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_SHADER_WRITE_BIT);
}
inline void shader_to_host(VkCommandBuffer c) {
  barrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT, VK_PIPELINE_STAGE_HOST_BIT,
          VK_ACCESS_HOST_READ_BIT);
}

/// The widest panel (VulkanBackendOptions::solve_workgroup_size): a partitioned-inverse
/// invocation of a panel of s columns runs s(s+1)/2 loop steps, one after the other, and Mesa's
/// llvmpipe cuts a shader's loop after 65535 steps without an error (s = 362 already gives a wrong
/// Q there); 256 stays below on every driver.
constexpr std::uint32_t k_max_panel_width = 256;

/// What the kernels are specialized for: VulkanBackendOptions resolved against the device.
struct KernelShape {
  std::uint32_t panel_cap = 1;          ///< widest panel = workgroup of the solve's rows, the partitioned inverse, the correction
  std::uint32_t task_columns = 1;       ///< columns per solve task (specialization constant 1 of the solve)
  std::uint32_t solve_parts = 1;        ///< invocations per row of a solve task (specialization constant 2)
  std::uint32_t task_rows = 1;          ///< rows per solve pair (the solve's workgroup: task_rows × solve_parts)
  std::uint32_t reduction_columns = 1;  ///< columns per round of the parts' reduction (specialization constant 4)
  std::uint32_t gram_workgroup = 1;     ///< invocations per output entry of the W/W_O pass
  /// The correction's backward solve: invocations per panel column (a power of two, specialization
  /// constant 1) and per workgroup (a block of backward_workgroup / backward_lanes columns).
  std::uint32_t backward_lanes = 1, backward_workgroup = 1;
  bool dataflow = false;                ///< every level in one dispatch (specialization constant 5)
  /// The solve with Q loaded before its waits for at most this many columns (0: never).
  std::uint32_t prefetch_columns = 0;
  bool operator==(const KernelShape&) const = default;
  /// Clamps `options` to `limits`; `cpu_device` (lavapipe): the automatic schedule is by levels.
  static KernelShape resolve(const VkPhysicalDeviceLimits& limits, const VulkanBackendOptions& options, bool cpu_device);
};

/// The pipelines of one shape on one device (one layout: a 128-byte push-constant range).
class CompliancePipelines {
public:
  CompliancePipelines(VkDevice device, const KernelShape& shape);
  const KernelShape& shape() const { return m_shape; }
  VkPipelineLayout layout() const { return m_layout.get(); }
  const ComputePipeline& partitioned_inverse() const { return m_partitioned_inverse; }
  const ComputePipeline& scatter() const { return m_scatter; }
  /// The forward solve; with `prefetch` the one that loads Q before its waits (made on first use).
  const ComputePipeline& solve(bool prefetch) const;
  const ComputePipeline& gram() const { return m_gram; }
  const ComputePipeline& correction_rhs() const { return m_correction_rhs; }
  const ComputePipeline& backward_solve() const { return m_backward_solve; }

private:
  ComputePipeline solve_pipeline(bool prefetch) const;
  VkDevice m_device;
  KernelShape m_shape;
  UniquePipelineLayout m_layout;
  ComputePipeline m_partitioned_inverse, m_scatter, m_solve, m_gram, m_correction_rhs, m_backward_solve;
  mutable std::once_flag m_prefetched_made;
  mutable ComputePipeline m_solve_prefetched;
};

/// The context's pipelines for `shape`, made on the first request and shared by every backend of
/// the context that asks for the same shape (thread-safe).
std::shared_ptr<const CompliancePipelines> context_pipelines(VulkanContext::Impl& context, const KernelShape& shape);

}  // namespace isoneedle::gpu::detail
