#include "isoneedle/gpu/vulkan_bandwidth.hpp"

#include <mutex>

#include <algorithm>
#include <cstdint>

#include "isoneedle/gpu/vulkan_error.hpp"
#include "vulkan_context_impl.hpp"
#include "vulkan_raii.hpp"

namespace isoneedle::gpu {

double measure_copy_bandwidth_gbs(VulkanContext& context, std::size_t bytes, int repeats) {
  VulkanContext::Impl& ctx = context.impl();
  if (ctx.timestamp_valid_bits == 0 || !(ctx.limits.timestampPeriod > 0.0f))
    throw VulkanError("measure_copy_bandwidth_gbs", VK_ERROR_FEATURE_NOT_PRESENT, "the queue has no timestamps");
  const VkDevice device = ctx.device.get();
  bytes = std::max<std::size_t>(bytes, 1u << 20) / 16 * 16;
  const detail::DeviceBuffer a(ctx.physical, device, bytes, detail::BufferMemory::device);
  const detail::DeviceBuffer b(ctx.physical, device, bytes, detail::BufferMemory::device);
  const auto pool = detail::make_command_pool(device, ctx.queue_family);
  const auto cb = detail::make_command_buffer(device, pool.get());
  const auto fence = detail::make_fence(device);
  const auto queries = detail::make_timestamp_query_pool(device, 2);
  const std::uint64_t mask = ctx.timestamp_valid_bits >= 64 ? ~0ull : ((1ull << ctx.timestamp_valid_bits) - 1);
  double best_s = 0.0;
  for (int r = 0; r <= std::max(repeats, 1); ++r) {
    VkCommandBuffer c = cb.get();
    detail::check(vkResetCommandBuffer(c, 0), "vkResetCommandBuffer");
    VkCommandBufferBeginInfo begin{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
    begin.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
    detail::check(vkBeginCommandBuffer(c, &begin), "vkBeginCommandBuffer");
    vkCmdResetQueryPool(c, queries.get(), 0, 2);
    vkCmdFillBuffer(c, a.buffer(), 0, VK_WHOLE_SIZE, 0x3ff00000u);
    VkMemoryBarrier filled{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    filled.srcAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT;
    filled.dstAccessMask = VK_ACCESS_TRANSFER_READ_BIT | VK_ACCESS_TRANSFER_WRITE_BIT;
    // Reason: the timed copy reads the filled buffer.
    vkCmdPipelineBarrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_PIPELINE_STAGE_TRANSFER_BIT, 0, 1, &filled, 0, nullptr, 0,
                         nullptr);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_TRANSFER_BIT, queries.get(), 0);
    const VkBufferCopy region{0, 0, bytes};
    vkCmdCopyBuffer(c, a.buffer(), b.buffer(), 1, &region);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_TRANSFER_BIT, queries.get(), 1);
    detail::check(vkEndCommandBuffer(c), "vkEndCommandBuffer");
    const VkFence f = fence.get();
    detail::check(vkResetFences(device, 1, &f), "vkResetFences");
    VkSubmitInfo submit{VK_STRUCTURE_TYPE_SUBMIT_INFO};
    submit.commandBufferCount = 1;
    submit.pCommandBuffers = &c;
    {
      const std::lock_guard queue_lock(ctx.queue_mutex);
      detail::check(vkQueueSubmit(ctx.queue, 1, &submit, f), "vkQueueSubmit");
    }
    const auto timeout = static_cast<std::uint64_t>(std::max<std::int64_t>(ctx.fence_timeout.count(), 0));
    detail::check(vkWaitForFences(device, 1, &f, VK_TRUE, timeout), "vkWaitForFences", "bandwidth probe");
    std::uint64_t t[2] = {};
    detail::check(vkGetQueryPoolResults(device, queries.get(), 0, 2, sizeof(t), t, sizeof(std::uint64_t),
                                        VK_QUERY_RESULT_64_BIT | VK_QUERY_RESULT_WAIT_BIT),
                  "vkGetQueryPoolResults");
    const double s = static_cast<double>((t[1] - t[0]) & mask) * static_cast<double>(ctx.limits.timestampPeriod) * 1e-9;
    if (r > 0 && s > 0.0 && (best_s == 0.0 || s < best_s)) best_s = s;
  }
  if (!(best_s > 0.0)) throw VulkanError("measure_copy_bandwidth_gbs", VK_ERROR_UNKNOWN, "zero copy time measured");
  return 2.0 * static_cast<double>(bytes) / best_s * 1e-9;
}

}  // namespace isoneedle::gpu
