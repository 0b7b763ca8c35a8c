#pragma once
// Private to isoneedle::gpu: the Vulkan objects behind VulkanContext.
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "isoneedle/gpu/vulkan_context.hpp"
#include "vulkan_raii.hpp"

namespace isoneedle::gpu {
namespace detail {
class CompliancePipelines;
}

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
  /// vkQueueSubmit calls so far (submission_count()).
  std::atomic<std::uint64_t> submissions{0};
  std::uint32_t timestamp_valid_bits = 0;
  VkPhysicalDeviceLimits limits{};
  std::chrono::nanoseconds fence_timeout{std::chrono::seconds(5)};
  /// The compliance pipelines, one set per shape (compliance_kernels.hpp: context_pipelines());
  /// declared after `device`, so destroyed before it.
  std::mutex pipelines_mutex;
  std::vector<std::shared_ptr<detail::CompliancePipelines>> pipelines;

  /// Ends `c`, submits it to the queue with `fence` (reset first) and waits for the fence with the
  /// deadline (fence_timeout). Throws VulkanError: the submit's failure ("vkQueueSubmit"), or the
  /// wait's ("vkWaitForFences", VK_TIMEOUT: "<what>: fence deadline of … ms passed"; the submission
  /// may then still run, so the caller must wait for `fence` before it touches its buffers).
  void submit_and_wait(VkCommandBuffer c, VkFence fence, const char* what);
  /// The two halves of submit_and_wait(): submit() ends `c` and submits it with `fence` (reset
  /// first); wait() waits for `fence` with the deadline. The same errors.
  void submit(VkCommandBuffer c, VkFence fence);
  void wait(VkFence fence, const char* what);
  /// The deadline of a fence wait, in ns.
  std::uint64_t timeout_ns() const;
};

}  // namespace isoneedle::gpu
