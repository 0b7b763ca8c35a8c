#include "isoneedle/gpu/vulkan_error.hpp"

#include <vulkan/vulkan.h>

namespace isoneedle::gpu {

std::string vk_result_name(std::int32_t code) {
  switch (static_cast<VkResult>(code)) {
#define ISONEEDLE_VK_CASE(x) \
  case x:                    \
    return #x;
    ISONEEDLE_VK_CASE(VK_SUCCESS)
    ISONEEDLE_VK_CASE(VK_NOT_READY)
    ISONEEDLE_VK_CASE(VK_TIMEOUT)
    ISONEEDLE_VK_CASE(VK_EVENT_SET)
    ISONEEDLE_VK_CASE(VK_EVENT_RESET)
    ISONEEDLE_VK_CASE(VK_INCOMPLETE)
    ISONEEDLE_VK_CASE(VK_ERROR_OUT_OF_HOST_MEMORY)
    ISONEEDLE_VK_CASE(VK_ERROR_OUT_OF_DEVICE_MEMORY)
    ISONEEDLE_VK_CASE(VK_ERROR_INITIALIZATION_FAILED)
    ISONEEDLE_VK_CASE(VK_ERROR_DEVICE_LOST)
    ISONEEDLE_VK_CASE(VK_ERROR_MEMORY_MAP_FAILED)
    ISONEEDLE_VK_CASE(VK_ERROR_LAYER_NOT_PRESENT)
    ISONEEDLE_VK_CASE(VK_ERROR_EXTENSION_NOT_PRESENT)
    ISONEEDLE_VK_CASE(VK_ERROR_FEATURE_NOT_PRESENT)
    ISONEEDLE_VK_CASE(VK_ERROR_INCOMPATIBLE_DRIVER)
    ISONEEDLE_VK_CASE(VK_ERROR_TOO_MANY_OBJECTS)
    ISONEEDLE_VK_CASE(VK_ERROR_FORMAT_NOT_SUPPORTED)
    ISONEEDLE_VK_CASE(VK_ERROR_FRAGMENTED_POOL)
    ISONEEDLE_VK_CASE(VK_ERROR_UNKNOWN)
    ISONEEDLE_VK_CASE(VK_ERROR_OUT_OF_POOL_MEMORY)
    ISONEEDLE_VK_CASE(VK_ERROR_INVALID_EXTERNAL_HANDLE)
    ISONEEDLE_VK_CASE(VK_ERROR_FRAGMENTATION)
    ISONEEDLE_VK_CASE(VK_ERROR_INVALID_OPAQUE_CAPTURE_ADDRESS)
    ISONEEDLE_VK_CASE(VK_ERROR_VALIDATION_FAILED_EXT)
#undef ISONEEDLE_VK_CASE
    default:
      return "VkResult(" + std::to_string(code) + ")";
  }
}

VulkanError::VulkanError(std::string call, std::int32_t code, const std::string& detail)
    : Error(call + ": " + vk_result_name(code) + " (" + std::to_string(code) + ")" +
            (detail.empty() ? std::string{} : ": " + detail)),
      m_call(std::move(call)),
      m_code(code) {}

}  // namespace isoneedle::gpu
