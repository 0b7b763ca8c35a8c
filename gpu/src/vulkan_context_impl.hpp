#pragma once
// Private to isoneedle::gpu: the Vulkan objects behind VulkanContext.
#include <atomic>
#include <mutex>
#include <string>
#include <vector>

#include "isoneedle/gpu/vulkan_context.hpp"
#include "vulkan_raii.hpp"

namespace isoneedle::gpu {

/// Counts validation messages; lives at a stable address for the messenger's user data.
struct ValidationCounter {
  std::atomic<std::size_t> errors{0};
  std::atomic<std::size_t> warnings{0};
  bool print = true;
  mutable std::mutex mutex;
  std::vector<std::string> messages;  // first errors, capped
};

struct VulkanContext::Impl {
  ContextOptions options;
  DeviceInfo info;
  bool validation = false;
  std::unique_ptr<ValidationCounter> counter = std::make_unique<ValidationCounter>();
  // Declaration order = reverse destruction order: device, then messenger, then instance.
  detail::UniqueInstance instance;
  detail::UniqueDebugMessenger messenger;
  VkPhysicalDevice physical = VK_NULL_HANDLE;
  detail::UniqueDevice device;
  std::uint32_t queue_family = 0;
  VkQueue queue = VK_NULL_HANDLE;
  /// vkQueueSubmit needs the queue externally synchronized: backends of one context may submit
  /// from several threads (e.g. the runs of a study sharing the process's context).
  std::mutex queue_mutex;
  std::uint32_t timestamp_valid_bits = 0;
  VkPhysicalDeviceLimits limits{};
  std::chrono::nanoseconds fence_timeout{std::chrono::seconds(5)};
};

}  // namespace isoneedle::gpu
