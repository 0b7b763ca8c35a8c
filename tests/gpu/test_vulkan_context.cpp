// Vulkan context: device listing and selection, typed errors, and the validation-layer messenger
// (a deliberate invalid call must be counted: proof that validation errors fail the suite).
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/gpu/vulkan_context.hpp"
#include "isoneedle/gpu/vulkan_error.hpp"

namespace isoneedle::gpu {
namespace {

bool cpu_only() {
  const char* v = std::getenv("ISONEEDLE_CPU_ONLY");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

/// No usable Vulkan device: FAIL, unless ISONEEDLE_CPU_ONLY=1 (then skip, saying so).
#define ISONEEDLE_REQUIRE_VULKAN()                                                                         \
  do {                                                                                                     \
    bool usable_device = false;                                                                            \
    for (const auto& d : ::isoneedle::gpu::list_devices()) usable_device = usable_device || d.usable;     \
    if (!usable_device) {                                                                                  \
      if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1 and no usable Vulkan device: GPU test skipped"; \
      FAIL() << "no usable Vulkan device (fp64 + bufferDeviceAddress); set ISONEEDLE_CPU_ONLY=1 to skip GPU tests"; \
    }                                                                                                      \
  } while (false)

ContextOptions validated() {
  ContextOptions o;
  o.validation = true;
  return o;
}

TEST(VulkanError, NamesCallAndCode) {
  const VulkanError e("vkWaitForFences", 2, "deadline");
  EXPECT_EQ(e.call(), "vkWaitForFences");
  EXPECT_EQ(e.code(), 2);
  EXPECT_TRUE(e.timed_out());
  EXPECT_NE(std::string(e.what()).find("VK_TIMEOUT"), std::string::npos) << e.what();
  const VulkanError lost("vkQueueSubmit", -4);
  EXPECT_TRUE(lost.device_lost());
  EXPECT_NE(std::string(lost.what()).find("VK_ERROR_DEVICE_LOST"), std::string::npos) << lost.what();
  const isoneedle::Error& base = lost;  // catchable as the library's base error
  EXPECT_NE(std::string(base.what()).find("vkQueueSubmit"), std::string::npos);
}

TEST(VulkanContext, ListsUsableDevices) {
  ISONEEDLE_REQUIRE_VULKAN();
  const auto devices = list_devices();
  ASSERT_FALSE(devices.empty());
  for (std::size_t i = 0; i < devices.size(); ++i) {
    EXPECT_EQ(devices[i].index, static_cast<int>(i));
    EXPECT_FALSE(devices[i].name.empty());
    EXPECT_EQ(devices[i].usable, devices[i].unusable_reason.empty()) << devices[i].name;
    if (devices[i].usable) {
      EXPECT_TRUE(devices[i].shader_float64);
      EXPECT_TRUE(devices[i].buffer_device_address);
      EXPECT_GT(devices[i].max_storage_buffer_range, 0u);
    }
  }
}

TEST(VulkanContext, SelectsByIndexAndByNameSubstring) {
  ISONEEDLE_REQUIRE_VULKAN();
  const auto devices = list_devices();
  int usable = -1;
  for (const auto& d : devices)
    if (d.usable && usable < 0) usable = d.index;
  ASSERT_GE(usable, 0);
  ContextOptions by_index = validated();
  by_index.device = std::to_string(usable);
  VulkanContext a(by_index);
  EXPECT_EQ(a.device_info().name, devices[usable].name);

  ContextOptions by_name = validated();
  by_name.device = devices[usable].name.substr(0, 4);  // case-insensitive substring
  for (auto& ch : by_name.device) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
  VulkanContext b(by_name);
  EXPECT_NE(b.device_info().name.find(devices[usable].name.substr(0, 4)), std::string::npos);

  ContextOptions missing = validated();
  missing.device = "no-such-device-xyz";
  EXPECT_THROW(VulkanContext{missing}, VulkanError);
  ContextOptions out_of_range = validated();
  out_of_range.device = "999";
  EXPECT_THROW(VulkanContext{out_of_range}, VulkanError);
  EXPECT_EQ(a.validation_error_count(), 0u);
  EXPECT_EQ(b.validation_error_count(), 0u);
}

TEST(VulkanContext, ValidationErrorIsDetected) {
  ISONEEDLE_REQUIRE_VULKAN();
  ContextOptions o = validated();
  o.print_validation_messages = false;  // the one error here is expected
  VulkanContext ctx(o);
  ASSERT_TRUE(ctx.validation_enabled());
  EXPECT_EQ(ctx.validation_error_count(), 0u);
  ctx.make_invalid_call_for_test();
  EXPECT_GT(ctx.validation_error_count(), 0u) << "the validation layer did not report an invalid vkCreateBuffer";
  ASSERT_FALSE(ctx.validation_error_messages().empty());
  EXPECT_NE(ctx.validation_error_messages().front().find("usage"), std::string::npos)
      << ctx.validation_error_messages().front();
}

TEST(VulkanContext, FenceTimeoutIsConfigurable) {
  ISONEEDLE_REQUIRE_VULKAN();
  // The default, 5 s, or the environment's ISONEEDLE_VK_FENCE_TIMEOUT_MS (the suite sets one).
  const char* env = std::getenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS");
  const std::string saved = env ? env : "";
  unsetenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS");
  {
    VulkanContext ctx(validated());
    EXPECT_EQ(ctx.fence_timeout(), std::chrono::seconds(5));
    ctx.set_fence_timeout(std::chrono::milliseconds(250));
    EXPECT_EQ(ctx.fence_timeout(), std::chrono::milliseconds(250));
    EXPECT_EQ(ctx.validation_error_count(), 0u);
  }
  setenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS", "1500", 1);
  EXPECT_EQ(VulkanContext(validated()).fence_timeout(), std::chrono::milliseconds(1500));
  setenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS", "soon", 1);
  try {
    VulkanContext bad(validated());
    ADD_FAILURE() << "a deadline of 'soon' was accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("ISONEEDLE_VK_FENCE_TIMEOUT_MS"), std::string::npos) << e.what();
  }
  if (env) setenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS", saved.c_str(), 1);
  else unsetenv("ISONEEDLE_VK_FENCE_TIMEOUT_MS");
}

}  // namespace
}  // namespace isoneedle::gpu
