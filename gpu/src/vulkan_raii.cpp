#include "vulkan_raii.hpp"

#include <algorithm>
#include <string>
#include <vector>

namespace isoneedle::gpu::detail {

UniqueFence make_fence(VkDevice device) {
  VkFenceCreateInfo info{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
  VkFence fence = VK_NULL_HANDLE;
  check(vkCreateFence(device, &info, nullptr, &fence), "vkCreateFence");
  return UniqueFence(fence, {device});
}

UniqueCommandPool make_command_pool(VkDevice device, std::uint32_t queue_family) {
  VkCommandPoolCreateInfo info{VK_STRUCTURE_TYPE_COMMAND_POOL_CREATE_INFO};
  info.flags = VK_COMMAND_POOL_CREATE_RESET_COMMAND_BUFFER_BIT;
  info.queueFamilyIndex = queue_family;
  VkCommandPool pool = VK_NULL_HANDLE;
  check(vkCreateCommandPool(device, &info, nullptr, &pool), "vkCreateCommandPool");
  return UniqueCommandPool(pool, {device});
}

UniqueCommandBuffer make_command_buffer(VkDevice device, VkCommandPool pool) {
  VkCommandBufferAllocateInfo info{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
  info.commandPool = pool;
  info.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
  info.commandBufferCount = 1;
  VkCommandBuffer cb = VK_NULL_HANDLE;
  check(vkAllocateCommandBuffers(device, &info, &cb), "vkAllocateCommandBuffers");
  return UniqueCommandBuffer(cb, {device, pool});
}

UniqueQueryPool make_timestamp_query_pool(VkDevice device, std::uint32_t count) {
  VkQueryPoolCreateInfo info{VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO};
  info.queryType = VK_QUERY_TYPE_TIMESTAMP;
  info.queryCount = count;
  VkQueryPool pool = VK_NULL_HANDLE;
  check(vkCreateQueryPool(device, &info, nullptr, &pool), "vkCreateQueryPool");
  return UniqueQueryPool(pool, {device});
}

std::vector<std::uint32_t> memory_type_candidates(const VkPhysicalDeviceMemoryProperties& mem,
                                                  std::uint32_t type_bits, VkDeviceSize size, BufferMemory use) {
  const VkMemoryPropertyFlags host = VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT;
  // Wanted property flags, best first (a type must have all of them). A device-local host-visible
  // heap may be a small BAR window, so an upload buffer that fails there falls back to plain
  // host-visible memory. Device-only: device-local first (VRAM, not the BAR window), any type last.
  const VkMemoryPropertyFlags wanted_upload[] = {host | VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT, host};
  const VkMemoryPropertyFlags wanted_readback[] = {host | VK_MEMORY_PROPERTY_HOST_CACHED_BIT, host};
  const VkMemoryPropertyFlags wanted_device[] = {VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT, 0};
  const VkMemoryPropertyFlags* wanted = use == BufferMemory::upload     ? wanted_upload
                                        : use == BufferMemory::readback ? wanted_readback
                                                                        : wanted_device;
  std::vector<std::uint32_t> candidates;
  for (int w = 0; w < 2; ++w)
    for (std::uint32_t i = 0; i < mem.memoryTypeCount; ++i) {
      const VkMemoryType& t = mem.memoryTypes[i];
      const VkMemoryPropertyFlags flags = wanted[w];
      const bool allowed = (type_bits & (1u << i)) != 0 && (t.propertyFlags & flags) == flags;
      const bool listed = std::find(candidates.begin(), candidates.end(), i) != candidates.end();
      if (allowed && !listed && mem.memoryHeaps[t.heapIndex].size > size) candidates.push_back(i);
    }
  // Readback: of the equally wanted types, the host-local ones (not the BAR window) first.
  if (use == BufferMemory::readback)
    std::stable_partition(candidates.begin(), candidates.end(), [&](std::uint32_t i) {
      const VkMemoryPropertyFlags f = mem.memoryTypes[i].propertyFlags;
      return (f & VK_MEMORY_PROPERTY_HOST_CACHED_BIT) != 0 || (f & VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT) == 0;
    });
  return candidates;
}

DeviceBuffer::DeviceBuffer(VkPhysicalDevice physical, VkDevice device, VkDeviceSize bytes, BufferMemory use) {
  const VkDeviceSize size = ((bytes < 16 ? 16 : bytes) + 15) / 16 * 16;
  VkBufferCreateInfo info{VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO};
  info.size = size;
  info.usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT |
               VK_BUFFER_USAGE_TRANSFER_SRC_BIT | VK_BUFFER_USAGE_TRANSFER_DST_BIT;
  info.sharingMode = VK_SHARING_MODE_EXCLUSIVE;
  VkBuffer buffer = VK_NULL_HANDLE;
  check(vkCreateBuffer(device, &info, nullptr, &buffer), "vkCreateBuffer", std::to_string(size) + " bytes");
  m_buffer = UniqueBufferHandle(buffer, {device});

  VkMemoryRequirements req{};
  vkGetBufferMemoryRequirements(device, buffer, &req);
  VkPhysicalDeviceMemoryProperties mem{};
  vkGetPhysicalDeviceMemoryProperties(physical, &mem);
  const bool mapped = use != BufferMemory::device;
  const std::vector<std::uint32_t> candidates = memory_type_candidates(mem, req.memoryTypeBits, req.size, use);
  const auto count = static_cast<std::uint32_t>(candidates.size());
  if (count == 0)
    throw VulkanError("vkAllocateMemory", VK_ERROR_OUT_OF_DEVICE_MEMORY,
                      std::string(mapped ? "no host-visible coherent" : "no") + " memory type for " + std::to_string(req.size) + " bytes");

  VkMemoryAllocateFlagsInfo flags{VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO};
  flags.flags = VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT;
  VkMemoryAllocateInfo alloc{VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO};
  alloc.pNext = &flags;
  alloc.allocationSize = req.size;
  VkDeviceMemory memory = VK_NULL_HANDLE;
  VkResult result = VK_ERROR_OUT_OF_DEVICE_MEMORY;
  for (std::uint32_t c = 0; c < count; ++c) {
    alloc.memoryTypeIndex = candidates[c];
    result = vkAllocateMemory(device, &alloc, nullptr, &memory);
    if (result != VK_ERROR_OUT_OF_DEVICE_MEMORY) break;  // success, or an error no other type fixes
  }
  check(result, "vkAllocateMemory", std::to_string(req.size) + " bytes");
  m_memory = UniqueDeviceMemory(memory, {device});
  check(vkBindBufferMemory(device, buffer, memory, 0), "vkBindBufferMemory");
  if (mapped) check(vkMapMemory(device, memory, 0, VK_WHOLE_SIZE, 0, &m_mapped), "vkMapMemory");

  VkBufferDeviceAddressInfo address{VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO};
  address.buffer = buffer;
  m_address = vkGetBufferDeviceAddress(device, &address);
  m_size = size;
}

ComputePipeline::ComputePipeline(VkDevice device, VkPipelineLayout layout, const std::uint32_t* spirv,
                                 std::size_t spirv_bytes, std::uint32_t workgroup_size,
                                 std::initializer_list<std::uint32_t> more)
    : m_workgroup_size(workgroup_size) {
  VkShaderModuleCreateInfo module_info{VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO};
  module_info.codeSize = spirv_bytes;
  module_info.pCode = spirv;
  VkShaderModule module = VK_NULL_HANDLE;
  check(vkCreateShaderModule(device, &module_info, nullptr, &module), "vkCreateShaderModule");
  m_module = UniqueShaderModule(module, {device});

  std::vector<std::uint32_t> constants = {workgroup_size};
  constants.insert(constants.end(), more.begin(), more.end());
  std::vector<VkSpecializationMapEntry> entries;
  for (std::uint32_t id = 0; id < constants.size(); ++id)
    entries.push_back({id, static_cast<std::uint32_t>(id * sizeof(std::uint32_t)), sizeof(std::uint32_t)});
  VkSpecializationInfo spec{};
  spec.mapEntryCount = static_cast<std::uint32_t>(entries.size());
  spec.pMapEntries = entries.data();
  spec.dataSize = constants.size() * sizeof(std::uint32_t);
  spec.pData = constants.data();

  VkComputePipelineCreateInfo info{VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO};
  info.stage.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO;
  info.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
  info.stage.module = module;
  info.stage.pName = "main";
  info.stage.pSpecializationInfo = &spec;
  info.layout = layout;
  VkPipeline pipeline = VK_NULL_HANDLE;
  check(vkCreateComputePipelines(device, VK_NULL_HANDLE, 1, &info, nullptr, &pipeline), "vkCreateComputePipelines");
  m_pipeline = UniquePipelineHandle(pipeline, {device});
}

}  // namespace isoneedle::gpu::detail
