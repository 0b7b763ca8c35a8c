// Memory type choice of the Vulkan buffers (gpu/src/vulkan_raii.hpp, memory_type_candidates), on
// the memory properties a discrete NVIDIA GPU with a resizable BAR reports (no device needed):
// the host must read W and W_O from HOST_CACHED memory, never from the write-combined BAR window
// (far too slow to read from the host: docs/BENCHMARKS.md "H100"), and write uploads into the BAR
// window.
#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

#include "../../gpu/src/vulkan_raii.hpp"

namespace isoneedle::gpu::detail {
namespace {

using Types = std::vector<std::uint32_t>;
constexpr VkMemoryPropertyFlags device_local = VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT;
constexpr VkMemoryPropertyFlags host = VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT;
constexpr VkMemoryPropertyFlags cached = VK_MEMORY_PROPERTY_HOST_CACHED_BIT;
constexpr VkDeviceSize GiB = VkDeviceSize{1} << 30;

/// Heap 0: VRAM (80 GiB, device-local), heap 1: system memory (128 GiB), heap 2: a BAR window of
/// `bar` bytes (device-local). Types: 0 none (system), 1 VRAM, 2 host (system), 3 host cached
/// (system), 4 host device-local (BAR) — the order NVIDIA's driver lists them in.
VkPhysicalDeviceMemoryProperties discrete_gpu(VkDeviceSize bar, bool with_cached = true) {
  VkPhysicalDeviceMemoryProperties p{};
  p.memoryHeapCount = 3;
  p.memoryHeaps[0] = {80 * GiB, VK_MEMORY_HEAP_DEVICE_LOCAL_BIT};
  p.memoryHeaps[1] = {128 * GiB, 0};
  p.memoryHeaps[2] = {bar, VK_MEMORY_HEAP_DEVICE_LOCAL_BIT};
  p.memoryTypeCount = 5;
  p.memoryTypes[0] = {0, 1};
  p.memoryTypes[1] = {device_local, 0};
  p.memoryTypes[2] = {host, 1};
  p.memoryTypes[3] = {with_cached ? host | cached : host, 1};
  p.memoryTypes[4] = {host | device_local, 2};
  return p;
}

constexpr std::uint32_t all_types = 0x1f;

TEST(VulkanMemoryTypes, ReadbackPrefersHostCachedMemoryOverTheBarWindow) {
  const auto p = discrete_gpu(80 * GiB);
  EXPECT_EQ(memory_type_candidates(p, all_types, 1 << 20, BufferMemory::readback), (Types{3, 2, 4}));
  // Without a cached type: plain system memory before the BAR window.
  const auto uncached = discrete_gpu(80 * GiB, false);
  EXPECT_EQ(memory_type_candidates(uncached, all_types, 1 << 20, BufferMemory::readback), (Types{2, 3, 4}));
}

TEST(VulkanMemoryTypes, UploadPrefersTheBarWindowAndFallsBackWhenItIsTooSmall) {
  const auto p = discrete_gpu(256u << 20);
  EXPECT_EQ(memory_type_candidates(p, all_types, 1 << 20, BufferMemory::upload), (Types{4, 2, 3}));
  EXPECT_EQ(memory_type_candidates(p, all_types, 1 * GiB, BufferMemory::upload), (Types{2, 3}));
}

TEST(VulkanMemoryTypes, DeviceBuffersGoToVramFirstAndRespectTheTypeBits) {
  const auto p = discrete_gpu(80 * GiB);
  EXPECT_EQ(memory_type_candidates(p, all_types, 1 << 20, BufferMemory::device), (Types{1, 4, 0, 2, 3}));
  // The buffer's memoryTypeBits exclude types 1 and 3.
  EXPECT_EQ(memory_type_candidates(p, all_types & ~0b01010u, 1 << 20, BufferMemory::device), (Types{4, 0, 2}));
  EXPECT_EQ(memory_type_candidates(p, all_types & ~0b01010u, 1 << 20, BufferMemory::readback), (Types{2, 4}));
  // Nothing fits: no candidate (the constructor then throws VK_ERROR_OUT_OF_DEVICE_MEMORY).
  EXPECT_TRUE(memory_type_candidates(p, all_types, 200 * GiB, BufferMemory::device).empty());
}

}  // namespace
}  // namespace isoneedle::gpu::detail
