#pragma once
// Private to isoneedle::gpu: thin RAII ownership of Vulkan objects (one unique_ptr per object)
// and the VkResult check. Only gpu/src/*.cpp include this (and thus vulkan.h).
#include <vulkan/vulkan.h>

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "isoneedle/gpu/vulkan_error.hpp"

namespace isoneedle::gpu::detail {

static_assert(sizeof(void*) == 8, "non-dispatchable Vulkan handles are owned as pointers (64-bit only)");

/// Throws VulkanError unless `result` is VK_SUCCESS: negative codes and positive statuses
/// (VK_TIMEOUT, VK_NOT_READY, VK_INCOMPLETE) alike are failures where success is required.
inline void check(VkResult result, const char* call, const std::string& detail = {}) {
  if (result != VK_SUCCESS) throw VulkanError(call, static_cast<std::int32_t>(result), detail);
}

template <class T>
using HandleObject = std::remove_pointer_t<T>;

/// Deleter of an object owned by a VkDevice: calls Destroy(device, handle, nullptr).
template <class Handle, void (*Destroy)(VkDevice, Handle, const VkAllocationCallbacks*)>
struct DeviceChildDeleter {
  VkDevice device = VK_NULL_HANDLE;
  void operator()(Handle handle) const noexcept {
    if (device != VK_NULL_HANDLE && handle != VK_NULL_HANDLE) Destroy(device, handle, nullptr);
  }
};

template <class Handle, void (*Destroy)(VkDevice, Handle, const VkAllocationCallbacks*)>
using UniqueDeviceChild = std::unique_ptr<HandleObject<Handle>, DeviceChildDeleter<Handle, Destroy>>;

struct InstanceDeleter {
  void operator()(VkInstance instance) const noexcept { vkDestroyInstance(instance, nullptr); }
};
struct DeviceDeleter {
  void operator()(VkDevice device) const noexcept { vkDestroyDevice(device, nullptr); }
};
struct DebugMessengerDeleter {
  VkInstance instance = VK_NULL_HANDLE;
  PFN_vkDestroyDebugUtilsMessengerEXT destroy = nullptr;
  void operator()(VkDebugUtilsMessengerEXT messenger) const noexcept {
    if (destroy != nullptr && messenger != VK_NULL_HANDLE) destroy(instance, messenger, nullptr);
  }
};

using UniqueInstance = std::unique_ptr<HandleObject<VkInstance>, InstanceDeleter>;
using UniqueDevice = std::unique_ptr<HandleObject<VkDevice>, DeviceDeleter>;
using UniqueDebugMessenger = std::unique_ptr<HandleObject<VkDebugUtilsMessengerEXT>, DebugMessengerDeleter>;
using UniqueBufferHandle = UniqueDeviceChild<VkBuffer, vkDestroyBuffer>;
using UniqueDeviceMemory = UniqueDeviceChild<VkDeviceMemory, vkFreeMemory>;
using UniqueShaderModule = UniqueDeviceChild<VkShaderModule, vkDestroyShaderModule>;
using UniquePipelineLayout = UniqueDeviceChild<VkPipelineLayout, vkDestroyPipelineLayout>;
using UniquePipelineHandle = UniqueDeviceChild<VkPipeline, vkDestroyPipeline>;
using UniqueDescriptorSetLayout = UniqueDeviceChild<VkDescriptorSetLayout, vkDestroyDescriptorSetLayout>;
using UniqueDescriptorPool = UniqueDeviceChild<VkDescriptorPool, vkDestroyDescriptorPool>;
using UniqueCommandPool = UniqueDeviceChild<VkCommandPool, vkDestroyCommandPool>;
using UniqueFence = UniqueDeviceChild<VkFence, vkDestroyFence>;
using UniqueQueryPool = UniqueDeviceChild<VkQueryPool, vkDestroyQueryPool>;

/// Command buffers are freed back to their pool.
struct CommandBufferDeleter {
  VkDevice device = VK_NULL_HANDLE;
  VkCommandPool pool = VK_NULL_HANDLE;
  void operator()(VkCommandBuffer cb) const noexcept {
    if (device != VK_NULL_HANDLE && cb != VK_NULL_HANDLE) vkFreeCommandBuffers(device, pool, 1, &cb);
  }
};
using UniqueCommandBuffer = std::unique_ptr<HandleObject<VkCommandBuffer>, CommandBufferDeleter>;

UniqueFence make_fence(VkDevice device);
UniqueCommandPool make_command_pool(VkDevice device, std::uint32_t queue_family);
UniqueCommandBuffer make_command_buffer(VkDevice device, VkCommandPool pool);
UniqueQueryPool make_timestamp_query_pool(VkDevice device, std::uint32_t count);

/// What a buffer's memory is for; it picks the memory type.
enum class BufferMemory {
  /// Device-local only, not mapped (`mapped()` is null; filled by vkCmdCopyBuffer or by shaders).
  device,
  /// Mapped, host-coherent, written by the host and read by the device: DEVICE_LOCAL|HOST_VISIBLE
  /// preferred (on a discrete GPU the BAR window: write-combined, fast to write, very slow to read).
  upload,
  /// Mapped, host-coherent, written by the device and read by the host: HOST_CACHED preferred
  /// (host reads of uncached, write-combined BAR memory are slow enough to dominate the step:
  /// docs/gpu.md "Buffers", docs/BENCHMARKS.md "H100").
  readback,
};

/// Memory type indices of `mem` allowed by `type_bits` whose heap is larger than `size`, in the
/// order of preference for `use` (each appears once).
std::vector<std::uint32_t> memory_type_candidates(const VkPhysicalDeviceMemoryProperties& mem,
                                                  std::uint32_t type_bits, VkDeviceSize size, BufferMemory use);

/// A storage buffer with its own memory and device address, persistently mapped unless
/// BufferMemory::device.
class DeviceBuffer {
public:
  DeviceBuffer() = default;
  /// `bytes` ≥ 1 (rounded up to 16): a size-0 buffer would be invalid usage. Memory types in order
  /// of preference per `use`; an allocation that fails with out-of-memory tries the next.
  DeviceBuffer(VkPhysicalDevice physical, VkDevice device, VkDeviceSize bytes, BufferMemory use);
  VkBuffer buffer() const { return m_buffer.get(); }
  VkDeviceAddress address() const { return m_address; }
  VkDeviceSize size() const { return m_size; }
  void* mapped() const { return m_mapped; }
  template <class T>
  T* data() const { return static_cast<T*>(m_mapped); }
  bool empty() const { return !m_buffer; }

private:
  UniqueDeviceMemory m_memory;  // destroyed after the buffer (declaration order reversed)
  UniqueBufferHandle m_buffer;
  VkDeviceAddress m_address = 0;
  VkDeviceSize m_size = 0;
  void* m_mapped = nullptr;
};

/// A compute pipeline with its shader module (kept for its lifetime) and specialization constant
/// 0 = workgroup size x, then `more` as constants 1, 2, .... Layout is shared (owned by the caller).
class ComputePipeline {
public:
  ComputePipeline() = default;
  ComputePipeline(VkDevice device, VkPipelineLayout layout, const std::uint32_t* spirv, std::size_t spirv_bytes,
                  std::uint32_t workgroup_size, std::initializer_list<std::uint32_t> more = {});
  VkPipeline get() const { return m_pipeline.get(); }
  std::uint32_t workgroup_size() const { return m_workgroup_size; }

private:
  UniqueShaderModule m_module;
  UniquePipelineHandle m_pipeline;
  std::uint32_t m_workgroup_size = 0;
};

}  // namespace isoneedle::gpu::detail
