// The compliance kernels' shapes and pipelines: see compliance_kernels.hpp.
#include "compliance_kernels.hpp"

#include <algorithm>
#include <bit>
#include <string>

#include "isoneedle/gpu/vulkan_error.hpp"
#include "isoneedle/shaders/compliance_backward_solve.spv.h"
#include "isoneedle/shaders/compliance_correction_rhs.spv.h"
#include "isoneedle/shaders/compliance_forward_solve.spv.h"
#include "isoneedle/shaders/compliance_gram.spv.h"
#include "isoneedle/shaders/compliance_partitioned_inverse.spv.h"
#include "isoneedle/shaders/compliance_scatter.spv.h"

namespace isoneedle::gpu::detail {

KernelShape KernelShape::resolve(const VkPhysicalDeviceLimits& limits, const VulkanBackendOptions& options, bool cpu_device) {
  KernelShape s;
  const std::uint32_t max_wg = std::min(limits.maxComputeWorkGroupSize[0], limits.maxComputeWorkGroupInvocations);
  auto clamp_wg = [&](std::uint32_t w) { return std::clamp<std::uint32_t>(w, 1u, max_wg); };
  // The solve and the partitioned-inverse pass share the width: one invocation per panel column,
  // at most k_max_panel_width (an invocation of the partitioned inverse runs s(s+1)/2 steps).
  const std::uint32_t solve_wg = std::min(clamp_wg(options.solve_workgroup_size), k_max_panel_width);
  // The solve: task_rows × parts invocations. Its shared memory holds the source panel's y for the
  // chunk's columns and one round of the parts' reduction (the sums of parts 1.. for `reduction`
  // columns): 8 · columns · wg + 8 · reduction · (parts − 1) · task_rows + 16 bytes (wg = the
  // widest panel; the sums' spare entry and the ticket). Parts (with 1 column and a round of 1 at
  // the least), then columns, then the round, within what the device holds.
  s.task_rows = std::clamp<std::uint32_t>(options.solve_task_rows, 1u, solve_wg);
  const std::uint32_t shared = limits.maxComputeSharedMemorySize - 16u - 8u * solve_wg;  // > 0: wg ≤ 256, ≥ 16 KiB
  s.solve_parts = std::clamp<std::uint32_t>(options.solve_parts, 1u,
                                            std::clamp(std::min(max_wg / s.task_rows, 1u + shared / (8u * s.task_rows)), 1u, 32u));
  const std::uint32_t sums_row = 8u * (s.solve_parts - 1u) * s.task_rows;  // bytes per column of a round
  const std::uint32_t fit = 1u + (shared - sums_row) / (8u * solve_wg);
  s.task_columns = std::clamp<std::uint32_t>(options.solve_task_columns, 1u, std::clamp(fit, 1u, 32u));
  const std::uint32_t left = shared + 8u * solve_wg - 8u * solve_wg * s.task_columns;  // ≥ sums_row
  s.reduction_columns = sums_row == 0 ? s.task_columns : std::clamp(left / sums_row, 1u, s.task_columns);
  s.dataflow = options.solve_schedule == SolveSchedule::dataflow ||
               (options.solve_schedule == SolveSchedule::automatic && !options.time_levels && !cpu_device);
  // A row's share of Q in registers: at most 32 doubles per invocation (the shader's QN).
  s.prefetch_columns = (solve_wg + s.solve_parts - 1u) / s.solve_parts <= 32u ? options.solve_prefetch_columns : 0u;
  s.panel_cap = solve_wg;
  s.gram_workgroup = clamp_wg(options.gram_workgroup_size);
  // The backward solve: 32 lanes per column (coalesced reads of a column of Q), 8 columns per
  // workgroup where the device holds 256 invocations; powers of two for the lanes' tree sum.
  s.backward_workgroup = std::bit_floor(std::min(max_wg, 256u));
  s.backward_lanes = std::min(32u, s.backward_workgroup);
  return s;
}

CompliancePipelines::CompliancePipelines(VkDevice device, const KernelShape& shape) : m_device(device), m_shape(shape) {
  VkPushConstantRange range{VK_SHADER_STAGE_COMPUTE_BIT, 0, k_push_bytes};
  VkPipelineLayoutCreateInfo layout_info{VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO};
  layout_info.pushConstantRangeCount = 1;
  layout_info.pPushConstantRanges = &range;
  VkPipelineLayout layout = VK_NULL_HANDLE;
  check(vkCreatePipelineLayout(device, &layout_info, nullptr, &layout), "vkCreatePipelineLayout");
  m_layout = UniquePipelineLayout(layout, {device});
  const std::uint32_t wg = shape.panel_cap;
  m_partitioned_inverse = ComputePipeline(device, layout, isoneedle_spv_compliance_partitioned_inverse,
                                          sizeof(isoneedle_spv_compliance_partitioned_inverse), wg);
  m_scatter = ComputePipeline(device, layout, isoneedle_spv_compliance_scatter, sizeof(isoneedle_spv_compliance_scatter), wg);
  m_solve = solve_pipeline(false);
  m_gram = ComputePipeline(device, layout, isoneedle_spv_compliance_gram, sizeof(isoneedle_spv_compliance_gram), shape.gram_workgroup);
  m_correction_rhs = ComputePipeline(device, layout, isoneedle_spv_compliance_correction_rhs,
                                     sizeof(isoneedle_spv_compliance_correction_rhs), wg);
  m_backward_solve = ComputePipeline(device, layout, isoneedle_spv_compliance_backward_solve,
                                     sizeof(isoneedle_spv_compliance_backward_solve), shape.backward_workgroup,
                                     {shape.backward_lanes});
}

ComputePipeline CompliancePipelines::solve_pipeline(bool prefetch) const {
  const KernelShape& s = m_shape;
  return ComputePipeline(m_device, m_layout.get(), isoneedle_spv_compliance_forward_solve, sizeof(isoneedle_spv_compliance_forward_solve),
                         s.task_rows * s.solve_parts,
                         {s.task_columns, s.solve_parts, s.panel_cap, s.reduction_columns, s.dataflow ? 1u : 0u, prefetch ? 1u : 0u});
}

const ComputePipeline& CompliancePipelines::solve(bool prefetch) const {
  if (!prefetch) return m_solve;
  std::call_once(m_prefetched_made, [&] { m_solve_prefetched = solve_pipeline(true); });
  return m_solve_prefetched;
}

std::shared_ptr<const CompliancePipelines> context_pipelines(VulkanContext::Impl& context, const KernelShape& shape) {
  const std::lock_guard lock(context.pipelines_mutex);
  for (const auto& set : context.pipelines)
    if (set->shape() == shape) return set;
  if (context.limits.maxPushConstantsSize < k_push_bytes)
    throw VulkanError("vkGetPhysicalDeviceProperties", VK_ERROR_FEATURE_NOT_PRESENT,
                      "maxPushConstantsSize " + std::to_string(context.limits.maxPushConstantsSize) + " < " +
                          std::to_string(k_push_bytes));
  context.pipelines.push_back(std::make_shared<CompliancePipelines>(context.device.get(), shape));
  return context.pipelines.back();
}

}  // namespace isoneedle::gpu::detail
