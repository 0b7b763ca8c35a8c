#pragma once
/// A device-memory bandwidth probe, the denominator of the benchmark's floor (bytes of L / bandwidth).
#include <cstddef>

#include "isoneedle/gpu/vulkan_context.hpp"

namespace isoneedle::gpu {

/// Copy bandwidth of device-local memory in GB/s (1e9 bytes/s): vkCmdCopyBuffer of `bytes` between
/// two device-only buffers, timed by timestamp queries, best of `repeats` after one warm-up, counting
/// the bytes read plus the bytes written (2·bytes per copy). Throws VulkanError on failure, and
/// (VK_ERROR_FEATURE_NOT_PRESENT) if the queue has no timestamps.
double measure_copy_bandwidth_gbs(VulkanContext& context, std::size_t bytes = std::size_t(256) << 20, int repeats = 5);

}  // namespace isoneedle::gpu
