#pragma once
/// The typed exception of the Vulkan backend. No Vulkan header is needed to catch it.
#include <cstdint>
#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle::gpu {

/// A Vulkan call returned something other than VK_SUCCESS where success was required: a negative
/// error code (out of memory, device lost, missing feature or layer, no device) or a positive
/// status that is not success in that place (VK_TIMEOUT of a fence deadline, VK_INCOMPLETE,
/// VK_NOT_READY). `call()` names the Vulkan function (or the check) and `code()` is the VkResult
/// value; `what()` reads e.g. "vkWaitForFences: VK_TIMEOUT (2): fence deadline of 5000 ms passed".
class VulkanError : public isoneedle::Error {
public:
  VulkanError(std::string call, std::int32_t code, const std::string& detail = {});
  const std::string& call() const noexcept { return m_call; }
  std::int32_t code() const noexcept { return m_code; }
  /// True for VK_ERROR_DEVICE_LOST: the device and everything on it are gone.
  bool device_lost() const noexcept { return m_code == -4; }
  /// True for the fence-deadline path (VK_TIMEOUT).
  bool timed_out() const noexcept { return m_code == 2; }

private:
  std::string m_call;
  std::int32_t m_code;
};

/// The VkResult enumerator name of `code`, e.g. "VK_ERROR_OUT_OF_DEVICE_MEMORY", or "VkResult(<n>)".
std::string vk_result_name(std::int32_t code);

}  // namespace isoneedle::gpu
